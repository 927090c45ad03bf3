"""Write docs/gallery.md from the figures in docs/img and the numbers the figure scripts recorded.

python examples/make_gallery.py [--scale laptop]
"""

import argparse
import json

from campaign import HERE, SCALES

CAPTIONS = {
    "fig_avalanches": (
        "Fig. avalanches",
        "Relative energy drops, their distribution, mean energy versus xi, and U(t) beside U_IS(t).",
    ),
    "fig_msds": ("Fig. MSDs", "Strain and stress MSDs for each xi; inset |G*(w)| by Mason's method."),
    "fig_stress_msds": ("Fig. stressMSDs", "High-dimensional MSDs: Delta R^2 and Delta sigma^2 versus contour length."),
    "fig_sqrheology": (
        "Fig. sqrheology",
        "Random quench (RQ) versus quasistatic ripening (QR): path geometry, energies, coordination.",
    ),
    "fig_qsreset": (
        "Fig. QSreset",
        "A scrambled quasistatic foam: coordination, its autocorrelation, radius statistics.",
    ),
    "fig_reset": (
        "Fig. reset",
        "Viscous foams scrambled mid-run, with and without ripening, against the unscrambled runs.",
    ),
    "fig_rheology": (
        "SI Fig. rheology",
        "Creep compliance |J(w)| and modulus |G*(w)|; local exponent of G* versus De.",
    ),
    "fig_dr2a": ("SI Fig. dr2a", "Per-bubble MSD times radius against radius at tau = 1 and 10."),
    "fig_uis": ("SI Fig. UIS", "U(t) and inherent-structure energies at the largest xi."),
    "fig_a2t": ("SI Fig. a2t", "<a>^2(t) and std(a)/<a> for each xi and QR."),
    "fig_scaling": (
        "Dynamical scaling (beyond the paper's figures)",
        "<a>^2(t) against the paper's 0.49, P(a/<a>) over the window, a_max/<a>(t), U/N(t).",
    ),
    "fig_dsdt": ("SI Fig. dsdt", "Mean contour length versus lag time (slope 1)."),
    "fig_msdsai": ("SI Fig. MSDsai", "Strain and stress MSDs by radius tertile."),
}


# how each larger scale's runs ended and what they cost (measured when they were made)
STOP_NOTE = {
    "medium": "the two largest bubbles span half the box (the stricter stop rule of that time, "
    "now `stop_rule='radii'`)",
    "paper": "the paper's rule (two bubbles touching through two periodic images)",
}
COST_NOTE = {
    "medium": "about 45 minutes on 2 cores; the quasistatic runs the others need take about 1.5 hours more",
    "paper": "the runs: `python examples/campaign.py --scale paper --workers 2`, resumable; their wall times "
    "are in [The paper at its scale](paper.md)",
}


def _fmt(x) -> str:
    return f"{x:.3g}" if isinstance(x, float) else str(x)


def main():
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--scale", default="laptop", help="the scale of the committed figures")
    p.add_argument(
        "--also",
        nargs="*",
        default=["medium", "paper"],
        help="larger scales whose numbers (where recorded) join the tables as extra columns",
    )
    args = p.parse_args()
    c = SCALES[args.scale]
    numbers = json.loads((HERE / "_runs" / args.scale / "numbers.json").read_text())
    extra = {}
    for scale in args.also:
        # the numbers of a scale's runs, or the committed copy beside its figures (docs/img/<scale>/)
        for path in (HERE / "_runs" / scale / "numbers.json", HERE.parent / "docs" / "img" / scale / "numbers.json"):
            if path.exists():
                extra[scale] = json.loads(path.read_text())
                break
    lines = [
        "# Figure gallery",
        "",
        f"Every figure of the paper, redrawn by `examples/fig_*.py` at the **{args.scale}** scale "
        f"(N = {c['n']}, {len(c['seeds'])} seeds, xi = {', '.join(f'{x:g}' for x in c['xis'])}, t up to {c['t_end']:g}, "
        f"analysis window t > {c['t_min']:g}). Regenerate with "
        "`for f in examples/fig_*.py; do python $f --scale laptop; done && python examples/make_gallery.py` "
        "(about 9 minutes on 2 cores; the runs are shared, see `examples/campaign.py`). `--scale paper` is the "
        "paper's set-up (N = 1000, 4 seeds, xi = 1e-4 .. 1, t = 600 or the stop rule): see "
        "[The paper at its scale](paper.md) for what it costs and where it stands.",
        "",
        '!!! note "What the laptop scale can and cannot show"',
        "    The trends are the paper's: intermittent, near-minimum dynamics at small xi and smooth motion far above",
        "    the inherent structures at large xi; mean energy rising with xi; Delta s proportional to tau; scrambles",
        "    that leave QR statistics unchanged while viscous foams recover slowly. The *exponents* need the paper's",
        "    scale: with 110 time units of window the statistics cut stops the MSDs at tau ~ 3, still in the ballistic",
        "    regime (exponents near 2); the paper's exponents (1.36, 0.88) are those of the quasistatic and",
        "    xi = 1e-4 limit, fitted at lags up to ~10. At the paper's scale the stress exponent depends on where",
        "    it is read: see [where the stress exponent is read](paper.md#where-the-stress-exponent-is-read).",
        "",
    ]
    for scale in extra:
        e = SCALES[scale]
        made = [n for n in CAPTIONS if (HERE.parent / "docs" / "img" / scale / f"{n}.png").exists()]
        names = " ".join(n.removeprefix("fig_") for n in made)
        lines += [
            f"{len(made)} of the figures were also made at the **{scale}** scale (N = {e['n']}, "
            f"{len(e['seeds'])} seeds, xi = {', '.join(f'{x:g}' for x in e['xis'])}, t up to {e['t_end']:g} or until "
            f"{STOP_NOTE.get(scale, 'the stop rule')}; window t > {e['t_min']:g}): their numbers "
            f"are the *{scale}* column and their pictures are linked under each figure. Command: "
            f"`for f in {names}; do python examples/fig_$f.py --scale {scale} --out docs/img/{scale}; done` "
            f"({COST_NOTE.get(scale, 'see examples/campaign.py')}).",
            "",
        ]
    for name, (title, caption) in CAPTIONS.items():
        lines += [f"## {title}", "", caption, "", f"![{title}](img/{name}.png)", ""]
        rows = numbers.get(name, {})
        scales = [s for s in extra if name in extra[s]]
        if rows:
            head = " | ".join([f"ours ({args.scale})"] + [f"ours ({s})" for s in scales])
            lines += [f"| quantity | {head} | paper |", "|---" * (2 + len(scales)) + "|---|"]
            for key, v in rows.items():
                cells = [_fmt(v["ours"])] + [_fmt(extra[s][name].get(key, {}).get("ours", "-")) for s in scales]
                lines.append(f"| {key} | {' | '.join(cells)} | {v['paper']} |")
            lines.append("")
        for scale in scales:
            if (HERE.parent / "docs" / "img" / scale / f"{name}.png").exists():
                lines.append(f"At the {scale} scale: [{name}.png](img/{scale}/{name}.png).")
                lines.append("")
        lines.append(f"Command: `python examples/{name}.py --scale {args.scale}`")
        lines.append("")
    out = HERE.parent / "docs" / "gallery.md"
    out.write_text("\n".join(lines))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
