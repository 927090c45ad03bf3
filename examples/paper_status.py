"""Where a scale's campaign stands: every run's state, reach and wall time, into docs/paper.md.

    python examples/paper_status.py [--scale paper]

Reads ``examples/_runs/<scale>/runs/*/summary.json`` (and the last frame of each
trajectory), writes the table between the ``paper-status`` markers of
docs/paper.md, the same rows to ``docs/img/<scale>/status.json``, and copies
the figure scripts' ``numbers.json`` beside the figures (committed, so the
gallery's column for this scale survives without the runs).
"""

from __future__ import annotations

import argparse
import json
import shutil

from campaign import HERE, SCALES, specs

from ase_foam.io import count_frames, read
from ase_foam.study import Study


def rows(scale: str) -> list[dict]:
    study = Study(specs(scale), HERE / "_runs" / scale, name=f"figures-{scale}")
    out = []
    for spec in study.runs:
        folder = study.folder(spec)
        summary = json.loads((folder / "summary.json").read_text()) if (folder / "summary.json").exists() else {}
        traj = folder / "run.traj"
        reached, n = None, None
        if traj.exists() and count_frames(traj) > 0:
            last = read(traj, -1)
            reached, n = float(last.info.get("time", 0.0)), len(last)
        out.append(
            {
                "run": spec.run_id,
                "protocol": spec.protocol,
                "xi": spec.params.get("xi"),
                "seed": spec.params.get("seed"),
                "integrator": spec.params.get("integrator", "euler" if spec.protocol == "ripen" else None),
                "status": summary.get("status", "not started"),
                "t_reached": reached,
                "n_bubbles": n,
                "stop": summary.get("stop"),
                "wall_s": summary.get("duration_s"),
            }
        )
    return out


def table(records: list[dict]) -> list[str]:
    lines = [
        "| run | status | t reached | bubbles left | stop | wall time of the last attempt (min) |",
        "|---|---|---|---|---|---|",
    ]
    for r in records:
        t = f"{r['t_reached']:.0f}" if r["t_reached"] is not None else "-"
        w = f"{r['wall_s'] / 60:.1f}" if r["wall_s"] else "-"
        lines.append(f"| {r['run']} | {r['status']} | {t} | {r['n_bubbles'] or '-'} | {r['stop'] or '-'} | {w} |")
    done = [r for r in records if r["status"] == "done"]
    total = sum(r["wall_s"] or 0 for r in done) / 3600
    lines += [
        "",
        f"{len(done)} of {len(records)} runs done; their last attempts took {total:.1f} h of wall time between "
        "them (runs resumed across sessions count only their last part).",
    ]
    return lines


def figures(scale: str, numbers: dict) -> list[str]:
    """Each figure made at this scale with its numbers beside the paper's."""
    from make_gallery import CAPTIONS

    lines = []
    for name, (title, caption) in CAPTIONS.items():
        png = HERE.parent / "docs" / "img" / scale / f"{name}.png"
        if not png.exists():
            continue
        lines += [f"#### {title}", "", caption, "", f"![{title}](img/{scale}/{name}.png)", ""]
        rows = numbers.get(name, {})
        if rows:
            lines += [f"| quantity | ours ({scale}) | paper |", "|---|---|---|"]
            for key, v in rows.items():
                ours = v["ours"]
                ours = f"{ours:.3g}" if isinstance(ours, float) else str(ours)
                lines.append(f"| {key} | {ours} | {v['paper']} |")
            lines.append("")
        lines += [f"Command: `python examples/{name}.py --scale {scale} --out docs/img/{scale}`", ""]
    return lines


def replace_between(text: str, marker: str, lines: list[str]) -> str:
    start, end = f"<!-- {marker}:start -->", f"<!-- {marker}:end -->"
    i, j = text.index(start) + len(start), text.index(end)
    return text[:i] + "\n" + "\n".join(lines) + "\n" + text[j:]


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scale", choices=tuple(SCALES), default="paper")
    a = p.parse_args(argv)
    records = rows(a.scale)
    img = HERE.parent / "docs" / "img" / a.scale
    img.mkdir(parents=True, exist_ok=True)
    (img / "status.json").write_text(json.dumps(records, indent=1))
    numbers = HERE / "_runs" / a.scale / "numbers.json"
    if numbers.exists():
        shutil.copyfile(numbers, img / "numbers.json")
    page = HERE.parent / "docs" / "paper.md"
    text = replace_between(page.read_text(), "paper-status", table(records))
    if "<!-- paper-figures:start -->" in text:
        made = json.loads((img / "numbers.json").read_text()) if (img / "numbers.json").exists() else {}
        text = replace_between(text, "paper-figures", figures(a.scale, made))
    page.write_text(text)
    print(f"wrote {page} and {img / 'status.json'}")


if __name__ == "__main__":
    main()
