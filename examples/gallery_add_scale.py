"""Add one scale's column to the tables of an existing docs/gallery.md, from its committed numbers.

    python examples/gallery_add_scale.py [--scale paper]

``make_gallery.py`` rebuilds the page from every scale's runs; this adds (or
refreshes) the column ``ours (<scale>)`` beside the paper's from
``docs/img/<scale>/numbers.json`` alone, for when the other scales' runs are
not on this machine. Rows the scale does not have get "-"; its extra rows
(e.g. QR, per-seed error bars) are appended to the table, and a link to its
figure follows the table.
"""

from __future__ import annotations

import argparse
import json
import re

from campaign import HERE


def _fmt(x) -> str:
    return f"{x:.3g}" if isinstance(x, float) else str(x)


def add_column(text: str, scale: str, numbers: dict) -> str:
    out, name, lines = [], None, text.split("\n")
    i = 0
    while i < len(lines):
        line = lines[i]
        m = re.match(r"!\[.*\]\(img/(fig_\w+)\.png\)", line)
        if m:
            name = m.group(1)
        if line.startswith("| quantity |") and name in numbers:
            head = [c.strip() for c in line.strip("|").split("|")]
            col = f"ours ({scale})"
            if col in head:  # refresh: drop the old column
                drop = head.index(col)
            else:
                drop = None
            rows = [line]
            j = i + 1
            while j < len(lines) and lines[j].startswith("|"):
                rows.append(lines[j])
                j += 1
            table = [[c.strip() for c in r.strip("|").split("|")] for r in rows]
            if drop is not None:
                table = [r[:drop] + r[drop + 1 :] for r in table]
            mine = numbers[name]
            seen = set()
            new = [table[0][:-1] + [col, table[0][-1]], table[1][:-1] + ["---", "---"]]
            for r in table[2:]:
                key = r[0]
                seen.add(key)
                new.append(r[:-1] + [_fmt(mine[key]["ours"]) if key in mine else "-", r[-1]])
            for key, v in mine.items():
                if key not in seen:
                    new.append([key] + ["-"] * (len(table[0]) - 2) + [_fmt(v["ours"]), str(v["paper"])])
            out += ["| " + " | ".join(r) + " |" for r in new]
            link = f"At the {scale} scale: [{name}.png](img/{scale}/{name}.png)."
            if (HERE.parent / "docs" / "img" / scale / f"{name}.png").exists() and link not in text:
                out += ["", link]
            i = j
            continue
        out.append(line)
        i += 1
    return "\n".join(out)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scale", default="paper")
    a = p.parse_args(argv)
    numbers = json.loads((HERE.parent / "docs" / "img" / a.scale / "numbers.json").read_text())
    page = HERE.parent / "docs" / "gallery.md"
    page.write_text(add_column(page.read_text(), a.scale, numbers))
    print(f"wrote {page}: column 'ours ({a.scale})' for {', '.join(sorted(numbers))}")


if __name__ == "__main__":
    main()
