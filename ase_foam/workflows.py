"""End-to-end workflows shared by the CLI and the examples: ripen with progress, analyse, the demo."""

from __future__ import annotations

import json
import math
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np
from ase import Atoms

from .calculator import BubbleCalculator
from .dynamics import QuasistaticRipening, RipeningDynamics, make_ripening, resume_ripening
from .geometry import STOP_MEANING
from .io import DEFAULT_FRAME_PROPERTIES, count_frames, read


class DeferredInterrupt:
    """Turn Ctrl-C into a flag checked between chunks of work.

    A KeyboardInterrupt raised while numba code calls back into Python
    surfaces as a SystemError deep in a kernel; deferring it to the next
    frame boundary stops the run cleanly with every frame flushed.
    """

    def __init__(self):
        self.requested = False
        self._old = None

    def __enter__(self):
        import signal
        import threading

        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGINT, self._handler)
        return self

    def _handler(self, signum, frame):
        if self.requested:  # a second Ctrl-C: stop at once
            raise KeyboardInterrupt
        self.requested = True

    def __exit__(self, *exc):
        import signal

        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)
        return False


def progress_bar(total: float, desc: str, enabled: bool = True, unit: str = "t", initial: float = 0.0):
    """A tqdm bar over simulated time from ``initial`` to ``total`` (a resumed run starts where it stands)."""
    from tqdm.auto import tqdm

    return tqdm(
        total=total,
        initial=initial,
        desc=desc,
        unit=unit,
        disable=not enabled,
        dynamic_ncols=True,
        bar_format="{l_bar}{bar}| t={n:.1f}/{total:.1f} [{elapsed}<{remaining}{postfix}]",
    )


# Arguments that change how the run continues and that a resumed run can honour; they are
# recorded in every later frame's info['dynamics'].
RESUME_OVERRIDES = ("xi", "integrator", "dt", "rtol", "atol", "alpha", "b_mf", "frame_dt", "properties", "ripening")


def resolve_end(t0: float, t_end: float | None, duration: float | None, where: str = "") -> float:
    """The absolute end time of a run that starts at ``t0``, from ``t_end`` (absolute) or ``duration``.

    The clock of a run continues from its starting frame (a branch from a
    frame at t = 135 runs on from 135), so ``t_end`` is absolute simulated
    time and ``duration`` is counted from ``t0``. An end at or before the
    start is an error, not an empty run.
    """
    if t_end is not None and duration is not None:
        raise ValueError("give --t-end (absolute time) or --duration (time from the start), not both")
    if duration is not None:
        if not (math.isfinite(duration) and duration > 0):
            raise ValueError(f"--duration {duration:g}: must be finite and > 0")
        return t0 + duration
    if t_end is None:
        raise ValueError("no end time: give --t-end (absolute simulated time) or --duration (time from the start)")
    if not math.isfinite(t_end):
        raise ValueError(f"--t-end {t_end}: must be finite")
    if t_end <= t0 + 1e-12:
        raise ValueError(
            f"the run would end at t = {t_end:g}, {'before' if t_end < t0 else 'where'} it starts: "
            f"{where or 'the foam'} is at t = {t0:g}. --t-end is absolute simulated time (the clock continues "
            f"from the starting frame): use --t-end {t0 + max(t_end, 1.0):g}, or --duration {max(t_end, 1.0):g} "
            "to run for that long"
        )
    return float(t_end)


def _resumed(out: Path, overrides: dict, logfile, stability: str):
    """The dynamics continuing ``out``, with ``overrides`` of its stored parameters applied."""
    from .dynamics import default_dt
    from .quasistatic import ImplicitRipening

    last = read(out, -1)
    params = dict(last.info.get("dynamics") or {})
    kind = params.get("type")
    if kind not in ("ripening-dynamics", ImplicitRipening.kind):
        raise ValueError(
            f"{out}: its last frame holds no viscous-ripening parameters (type {kind!r}); 'ripen --resume' "
            "continues runs written by 'ase-foam ripen' (quasistatic runs: QuasistaticRipening.resume)"
        )
    unknown = set(overrides) - set(RESUME_OVERRIDES)
    if unknown:
        raise ValueError(f"cannot change {sorted(unknown)} when resuming; it can change {RESUME_OVERRIDES}")
    stored_integrator = params.get("integrator", "euler")
    if kind == ImplicitRipening.kind:  # backward Euler or, at order 2, BDF2
        stored_integrator = "bdf2" if int(params.get("order", 1)) == 2 else "implicit"
    integrator = overrides.get("integrator", stored_integrator)
    if integrator == "auto":
        raise ValueError("--integrator auto is not available with --resume: name the integrator to continue with")
    changed = {k: (params.get(k, stored_integrator if k == "integrator" else None), v) for k, v in overrides.items()}
    changed = {
        k: (old, new)
        for k, (old, new) in changed.items()
        if old != new and not (k == "properties" and list(old or []) == list(new))
    }
    if not changed:
        return resume_ripening(out, logfile=logfile)
    print(
        f"resuming {out} at t = {last.info.get('time', 0.0):g} with "
        + ", ".join(f"{k} {old} -> {new}" for k, (old, new) in changed.items())
        + " (recorded in every later frame's info['dynamics'])"
    )
    # A new dynamics from the last frame, appending to the same file: one path for every change, so
    # the parameters are exactly the stored ones except the overridden (and those that follow them).
    t0 = float(last.info.get("time", 0.0))
    xi = float(overrides.get("xi", params["xi"]))
    frame_dt = float(overrides.get("frame_dt", params.get("frame_dt", 1.0)))
    kw = dict(
        xi=xi,
        alpha=float(overrides.get("alpha", params.get("alpha", 0.05))),
        b_mf=float(overrides.get("b_mf", params.get("b_mf", 0.04))),
        frame_dt=frame_dt,
        properties=tuple(overrides.get("properties", params.get("properties", DEFAULT_FRAME_PROPERTIES))),
        min_bubbles=params.get("min_bubbles"),
        stop_rule=params.get("stop_rule", "contacts"),
        trajectory=out,
        append_trajectory=True,
        logfile=logfile,
    )
    implicit = ("implicit", "bdf2")
    same_family = (integrator in implicit) == (stored_integrator in implicit)
    if integrator in implicit:
        kw["order"] = 2 if integrator == "bdf2" else 1
        if "atol" in overrides or (same_family and "atol" in params):
            kw["atol"] = float(overrides.get("atol", params.get("atol")))
        if same_family and "xi" not in changed:
            kw.update(h_min=params.get("h_min"), h_max=params.get("h_max", 0.05))
        if not overrides.get("ripening", True):
            kw["alpha"] = 0.0  # no flux: pure viscous relaxation, radii fixed
        steps = round(t0 / frame_dt)  # one step per frame
    else:
        keep_dt = same_family and not ({"xi", "integrator"} & set(changed))
        dt = overrides.get("dt", params.get("dt") if keep_dt else None)
        dt = default_dt(xi) if dt is None else float(dt)
        kw.update(
            dt=dt,
            rtol=float(overrides.get("rtol", params.get("rtol", 1e-3))),
            ripening=bool(overrides.get("ripening", params.get("ripening", True))),
            stability=stability,
            max_disp=params.get("max_disp", 0.5),
            skin=params.get("skin", 0.1),
        )
        # fixed-step frames fall on steps that are multiples of frame_dt / dt: count steps as if the whole
        # run had used this step, so the frames stay frame_dt apart from the last one
        steps = round(t0 / frame_dt) * max(1, round(frame_dt / dt))
    atoms = last
    atoms.calc = BubbleCalculator(epsilon=params.get("epsilon", 1.0))
    for key in ("dynamics", "rng_state", "dt_next"):
        atoms.info.pop(key, None)
    atoms.info["step"] = int(steps)
    if integrator in implicit:
        dyn = ImplicitRipening(atoms, **{k: v for k, v in kw.items() if v is not None or k != "min_bubbles"})
    else:
        dyn = RipeningDynamics(atoms, integrator=integrator, **kw)
    if isinstance(dyn, RipeningDynamics):
        dyn._t_frame_last = dyn.get_time()  # the frame we start from is already in the file
    dyn._started = True
    return dyn


def _check_frames_ahead(t0: float, t_end: float, frame_dt: float) -> None:
    """Refuse, before any file is opened, a run that would write no frame at all."""
    k_end = math.floor(t_end / frame_dt + 1e-9)
    if k_end * frame_dt <= t0 + 1e-9 * frame_dt:
        raise ValueError(
            f"the run from t = {t0:g} to {t_end:g} reaches no frame time (frames every {frame_dt:g}): nothing "
            f"would be written. Run to t = {(math.floor(t0 / frame_dt + 1e-9) + 1) * frame_dt:g} or lower --frame-dt"
        )


def ripen(
    atoms: Atoms | None,
    out: str | os.PathLike,
    xi: float,
    t_end: float | None = None,
    resume: bool = False,
    progress: bool = True,
    logfile: str | None = None,
    duration: float | None = None,
    overrides: dict | None = None,
    stability: str = "raise",
    **dyn_kwargs,
) -> RipeningDynamics:
    """Run viscous ripening to ``t_end`` (or for ``duration``) writing ``out``; Ctrl-C stops cleanly.

    The clock continues from the starting foam's ``info['time']``: ``t_end``
    is absolute simulated time, ``duration`` counts from the start, and an
    end at or before the start raises ValueError before anything is written.
    With ``resume=True`` and an existing ``out`` the run continues from its
    last good frame; ``overrides`` (e.g. ``{"xi": 0.5, "integrator": "rk4"}``,
    see :data:`RESUME_OVERRIDES`) change its parameters from there on, and
    each later frame records them. A resumed run already at ``t_end`` is left
    as it is.
    """
    out = Path(out)
    if resume and out.exists() and count_frames(out) > 0:
        last = read(out, -1)
        t0 = float(last.info.get("time", 0.0))
        if t_end is not None and duration is None and abs(t_end - t0) <= 1e-9 * max(1.0, abs(t0)):
            print(f"{out} already reaches t = {t0:g}: nothing to do (--t-end later, or --duration, to go on)")
            dyn = resume_ripening(out, logfile=None)
            dyn.close()
            return dyn
        t_end = resolve_end(t0, t_end, duration, where=f"the last frame of {out}")
        stored = (last.info.get("dynamics") or {}).get("frame_dt", 1.0)
        _check_frames_ahead(t0, t_end, float((overrides or {}).get("frame_dt", stored)))
        dyn = _resumed(out, dict(overrides or {}), logfile, stability)
    else:
        if atoms is None:
            raise ValueError("no starting foam: pass atoms, or resume=True with an existing trajectory")
        t0 = float(atoms.info.get("time", 0.0))
        t_end = resolve_end(t0, t_end, duration)
        _check_frames_ahead(t0, t_end, float(dyn_kwargs.get("frame_dt", 1.0)))
        if atoms.calc is None:
            atoms.calc = BubbleCalculator()
        if dyn_kwargs.get("integrator", "euler") != "implicit":
            dyn_kwargs["stability"] = stability
        dyn = make_ripening(atoms, xi=xi, trajectory=out, logfile=logfile, **dyn_kwargs)
    t0 = dyn.get_time()
    k_end = math.floor(t_end / dyn.frame_dt + 1e-9)
    if abs(t_end - k_end * dyn.frame_dt) > 1e-9 * dyn.frame_dt:
        print(
            f"note: t_end = {t_end:g} is not a frame time (frames every {dyn.frame_dt:g}); "
            f"the last frame written is t = {k_end * dyn.frame_dt:g}"
        )
    bar = progress_bar(t_end, f"ripen xi={dyn.xi:g} {dyn.integrator}", progress, initial=t0)
    wall0, steps0 = time.perf_counter(), dyn.nsteps
    try:
        with DeferredInterrupt() as interrupt:
            t = t0
            while t < t_end - 1e-12 and not dyn.terminated:
                t_next = min(t_end, (math.floor(t / dyn.frame_dt + 1e-9) + 1) * dyn.frame_dt)
                dyn.run_until(t_next)
                bar.update(dyn.get_time() - t)
                t = dyn.get_time()
                rate = (dyn.nsteps - steps0) / max(time.perf_counter() - wall0, 1e-9)
                # no redraw of its own: a redraw per frame filled a piped log with ~250 bar lines a second
                bar.set_postfix_str(f"N={len(dyn.atoms)} steps/s={rate:.3g}", refresh=False)
                if interrupt.requested:
                    raise KeyboardInterrupt
    except KeyboardInterrupt:
        bar.close()
        dyn.close()
        print(
            f"\ninterrupted at t={dyn.get_time():.4g}; {out} holds every frame written so far.\n"
            f"continue with: ase-foam ripen --resume {out} --t-end {t_end:g}"
        )
        raise
    bar.close()
    dyn.close()
    if dyn.stop_reason:
        print(
            f"run ended at t={dyn.get_time():.4g} before t_end={t_end:g}: {dyn.stop_reason} "
            f"({STOP_MEANING.get(dyn.stop_reason, '')})"
        )
    return dyn


def quasistatic(atoms: Atoms, out: str | os.PathLike, t_end: float, dt: float = 0.1, progress: bool = True, **kw):
    qr = QuasistaticRipening(atoms, dt=dt, trajectory=out, **kw)
    bar = progress_bar(t_end, "quasistatic ripening", progress)
    try:
        while qr.get_time() < t_end - 1e-12 and not qr.terminated:
            t = qr.get_time()
            qr.run(1)
            bar.update(qr.get_time() - t)
    finally:
        bar.close()
        qr.close()
    return qr


def _warn(results: dict, message: str) -> None:
    """A warning on screen (one line, stderr) and in results.json: never only in the file."""
    results.setdefault("warnings", []).append(message)
    print(f"warning: {message}", file=sys.stderr)


def _fit(results: dict, msd, key: str, name: str) -> None:
    """The SI power-law fit of ``msd`` into ``results[key]``, or a warning saying why there is none."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            f = msd.fit()
        except ValueError as exc:
            _warn(results, f"no {name} exponent: {exc}")
            return
    for w in caught:
        _warn(results, str(w.message))
    results[key] = {name: f.exponent, "r2": f.r2, "range": f.xrange, "accepted": f.accepted}


def analyse(
    paths,
    outdir: str | os.PathLike,
    t_min: float | str | None = "auto",
    path_step: int = 1,
    figures: bool = True,
) -> dict:
    """Strain/stress MSDs, microrheology, path fractal dimension, energy drops and structure of one or more runs.

    Writes ``results.json`` (numbers: exponents, D_f, beta, drop statistics)
    and, with ``figures``, ``analysis.png``. ``t_min="auto"`` is the paper's
    t > 180 for runs lasting to t >= 360 and the second half of shorter runs;
    a ``t_min`` at or past the end of the runs falls back to the same. Every
    reason a number is missing (a window too short for the statistics cut,
    a fit below R^2 = 0.99) is printed on screen, kept in
    ``results['warnings']`` and written on the empty figure panels.
    """
    from .analysis import (
        Coordination,
        EnergyDrops,
        FoamTrajectory,
        PathMSD,
        StrainMSD,
        StressMSD,
        mason_modulus,
        resolve_t_min,
        rheology_exponent,
        slope_at,
    )

    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    runs = [FoamTrajectory.load(p) for p in paths]
    t_last = min(r.times[-1] for r in runs)
    results: dict = {"runs": [str(p) for p in paths], "t_end": float(t_last)}
    if t_min not in (None, "auto") and t_min >= t_last:
        _warn(results, f"--t-min {t_min:g} is at or past the end of the runs (t = {t_last:g}): using t_min = auto")
        t_min = "auto"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        t_min = resolve_t_min(t_min, runs, "analyse")
    for w in caught:
        _warn(results, str(w.message))
    results["t_min"] = t_min
    strain = StrainMSD(runs, t_min=t_min).run()
    results["strain_msd"] = {"lagtimes": strain.results.lagtimes.tolist(), "msd": strain.results.msd.tolist()}
    have_stress = all(r.stresses is not None for r in runs)
    stress = StressMSD(runs, t_min=t_min).run() if have_stress else None
    enough = len(strain.results.lagtimes) >= 3
    if enough:
        _fit(results, strain, "strain_exponent", "a")
    else:
        _warn(
            results,
            f"the window t >= {t_min:g} holds too few frames for the statistics cut (tau_max = "
            f"{strain.results.tau_max:g}, {len(strain.results.lagtimes)} lag(s)): no power-law fits; run longer, "
            "write frames more often (--frame-dt) or lower --t-min",
        )
    if not have_stress:
        _warn(results, "the frames carry no per-bubble stresses: no stress MSD (write frames with 'stresses')")
    if stress is not None:
        results["stress_msd"] = {"lagtimes": stress.results.lagtimes.tolist(), "msd": stress.results.msd.tolist()}
        if len(stress.results.lagtimes) >= 3:
            _fit(results, stress, "stress_exponent", "b")
        if "strain_exponent" in results and "stress_exponent" in results:
            results["beta"] = rheology_exponent(results["strain_exponent"]["a"], results["stress_exponent"]["b"])
        if enough:
            omega, G = mason_modulus(strain.results.lagtimes, strain.results.msd, stress.results.msd)
            results["modulus"] = {"omega": omega.tolist(), "G_abs": G.tolist()}
            if omega.min() <= 0.02 <= omega.max():
                results["G_slope_at_0.02"] = slope_at(omega, G, 0.02)
    path = PathMSD(runs, t_min=t_min).run(step=path_step)
    results["fractal_dimension"] = path.results.fractal_dimension
    results["path"] = {"ds": path.results.ds.tolist(), "dR2": path.results.dR2.tolist()}
    if path.results.fractal_dimension is None:
        _warn(results, f"no fractal dimension: fewer than two well-filled Delta s bins in t >= {t_min:g}")
    drops = EnergyDrops(runs, delta_t=1.0, t_min=t_min).run()
    results["energy_drops"] = {
        "classification": drops.results.classification,
        "excess_kurtosis": drops.results.excess_kurtosis,
        "tail_fraction": drops.results.tail_fraction,
        "max_drop": drops.results.max_drop,
    }
    coord = Coordination(runs).run()
    results["mean_z"] = float(np.mean(np.concatenate(coord.results.mean_z)))
    results["mean_energy_per_bubble"] = float(np.nanmean(np.concatenate([r.energy / r.n_bubbles for r in runs])))
    (outdir / "results.json").write_text(json.dumps(results, indent=1, default=float))
    if figures:
        report_figure(runs, strain, stress, path, drops, coord, outdir / "analysis.png", notes=results.get("warnings"))
    return results


def _note(ax, text: str) -> None:
    """Say on an empty panel why it is empty."""
    import textwrap

    ax.text(
        0.5,
        0.5,
        "\n".join(textwrap.wrap(text, 38)),
        transform=ax.transAxes,
        ha="center",
        va="center",
        fontsize=8,
        color="0.3",
    )


def report_figure(runs, strain, stress, path, drops, coord, filename, notes=None) -> None:
    """The analysis at a glance: energy, MSDs, modulus, path geometry, drops, structure, a snapshot."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .analysis import mason_modulus
    from .analysis.plotting import plain_log_ticks
    from .plotting import snapshot

    short = next((n for n in (notes or []) if "statistics cut" in n or "power-law fit needs" in n), None)
    fig, axes = plt.subplots(2, 4, figsize=(17, 8))
    ax = axes[0, 0]
    for k, r in enumerate(runs):
        ax.plot(r.times, r.energy / r.n_bubbles, lw=0.8, label=f"run {k}")
    ax.set(xlabel="time t", ylabel="U / N", yscale="log")
    ax.set_title("energy per bubble", fontsize=10)
    strain.plot(ax=axes[0, 1], color="C0")
    axes[0, 1].set_title(f"strain MSD (tau <= tau_max = {strain.results.tau_max:g})", fontsize=10)
    if short and len(strain.results.lagtimes) < 3:
        _note(axes[0, 1], short)
    if stress is not None:
        stress.plot(ax=axes[0, 2], color="C3")
        if short and len(stress.results.lagtimes) < 3:
            _note(axes[0, 2], short)
    else:
        _note(axes[0, 2], "no per-bubble stresses in the frames (write frames with 'stresses')")
    axes[0, 2].set_title("stress MSD (off-diagonal, pooled)", fontsize=10)
    ax = axes[0, 3]
    if stress is not None and len(strain.results.lagtimes) > 2 and len(stress.results.lagtimes) > 2:
        omega, G = mason_modulus(strain.results.lagtimes, strain.results.msd, stress.results.msd)
        ax.loglog(omega, G, "-", color="k")
        ax.set(xlabel=r"$\omega$", ylabel=r"$|G^*(\omega)|$")
    else:
        _note(ax, short or "no modulus: it needs both MSDs")
    ax.set_title("microrheology (Mason)", fontsize=10)
    ax = axes[1, 0]
    path.plot(ax=ax)
    df = path.results.fractal_dimension
    if df:
        ax.set_title(f"configuration path: slope {2 / df:.2f}, $D_f$ = 2/slope = {df:.2f}", fontsize=10)
    else:
        ax.set_title("configuration path", fontsize=10)
        _note(ax, "no fractal dimension: too few well-filled Delta s bins; run longer")
    ax = axes[1, 1]
    drops.plot(ax=ax)
    ax.set_title(
        f"energy drops: {drops.results.classification} (excess kurtosis {drops.results.excess_kurtosis:.1f})",
        fontsize=10,
    )
    ax = axes[1, 2]
    for k in range(len(runs)):
        ax.plot(coord.results.time[k], coord.results.z_minus_zc[k], lw=0.8, color="C2")
    ax.set(xlabel="time t", ylabel=r"$\langle z\rangle - z_c$")
    ax.set_title("coordination (green) and mean radius squared", fontsize=10)
    ax2 = ax.twinx()
    for k in range(len(runs)):
        ax2.plot(coord.results.time[k], coord.results.a2[k], lw=0.8, color="C1")
    ax2.set_ylabel(r"$\langle a\rangle^2$ (orange)")
    ax = axes[1, 3]
    last = read(runs[0].source, -1) if runs[0].source else None
    if last is not None:
        snapshot(last, ax=ax, color_by="coordination")
    for a in axes.flat:
        plain_log_ticks(a)
    fig.tight_layout()
    fig.savefig(filename, dpi=110)
    plt.close(fig)


# The paper's exponents hold in the low-viscosity and quasistatic limit (main text, Fig. MSDs); at larger
# xi the MSDs are ballistic over a growing range of short lags, so a short run measures something else.
PAPER_LOW_XI = 1e-3
PAPER_VALUES = {"a": 1.36, "b": 0.88, "D_f": 1.46}


def paper_comparison(name: str, value: float, xi: float) -> str:
    """One line: our value, and the paper's only where the paper reports one for this xi."""
    ref = PAPER_VALUES[name]
    if xi <= PAPER_LOW_XI:
        return f"{name} = {value:.3f} (paper, low xi / quasistatic: {ref})"
    return (
        f"{name} = {value:.3f} at xi = {xi:g} (the paper's {ref} holds for xi <= {PAPER_LOW_XI:g} and the "
        "quasistatic limit; no paper value applies at this xi)"
    )


def demo(
    outdir: str | os.PathLike = "ase_foam_demo",
    n: int = 400,
    xi: float = 0.01,
    t_end: float = 300.0,
    seed: int = 1,
    progress: bool = True,
    frame_dt: float = 0.25,
    t_min: float = 100.0,
) -> dict:
    """The main job: build and relax a foam, ripen it, analyse it, draw the figures (minutes on a laptop)."""
    from .protocols import relaxed_foam

    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    run = outdir / "run.traj"
    if run.exists() and count_frames(run) > 0:
        dyn_resume = True
        atoms = None
        print(f"resuming {run}")
    else:
        dyn_resume = False
        print(f"building and relaxing a foam of {n} bubbles (phi = 0.75, Weibull radii, seed {seed}) ...")
        atoms, res = relaxed_foam(n, seed=seed)
        print(
            f"  relaxed in {res.steps} FIRE steps ({res.wall_s:.1f} s): U/N = {res.energy_per_bubble:.3e}, <z> = {res.mean_z:.2f}"
        )
    dyn = ripen(atoms, run, xi=xi, t_end=t_end, resume=dyn_resume, progress=progress, frame_dt=frame_dt)
    print("analysing ...")
    # a laptop-sized run reaches dynamical scaling earlier than the paper's t > 180 for N = 1000, and it
    # ends (two bubbles touching through two periodic images) before t_end: analyse at least its second half
    t_last = dyn.get_time()
    results = analyse(run, outdir, t_min=min(t_min, 0.5 * t_last))
    print(
        json.dumps(
            {k: results[k] for k in ("fractal_dimension", "energy_drops", "mean_z") if k in results}, default=float
        )
    )
    if "strain_exponent" in results:
        print("strain MSD exponent " + paper_comparison("a", results["strain_exponent"]["a"], xi))
    if "stress_exponent" in results:
        print("stress MSD exponent " + paper_comparison("b", results["stress_exponent"]["b"], xi))
    if results.get("fractal_dimension"):
        print("path fractal dimension " + paper_comparison("D_f", results["fractal_dimension"], xi))
    print(f"figures and numbers in {outdir}/ (analysis.png, results.json)")
    return results
