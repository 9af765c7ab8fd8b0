"""Figures of the paper study, matching the paper's Figures 2-10 (headless, Agg; PNG,
PDF or SVG: :mod:`hil.figure_style`)."""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from controller.simulate import SimResult
from hil import figure_style

if TYPE_CHECKING:
    from hil.report import Run

STYLE = {"HSM": "tab:blue", "HFTSM": "tab:orange", "DOSHFTSM": "tab:green", "LQR": "tab:gray"}
SCENARIO_TITLE = {"s1": "scenario 1", "s2": "scenario 2 (different conditions)"}


_save = figure_style.save


def _states(rows: dict[str, SimResult], title: str, path: Path) -> Path:
    fig, axes = plt.subplots(4, 1, figsize=(7, 8), sharex=True)
    labels = ["x1 = θ (rad)", "x2 = θ̇ (rad/s)", "x3 = x_c (m)", "x4 = ẋ_c (m/s)"]
    for name, r in rows.items():
        for i, ax in enumerate(axes):
            ax.plot(r.t, r.x[:, i], color=STYLE.get(name), lw=1.0, label=name)
    for ax, lab in zip(axes, labels, strict=True):
        ax.set_ylabel(lab)
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("t (s)")
    axes[0].set_title(f"System states, {title}")
    return _save(fig, path)


def _surfaces(rows: dict[str, SimResult], title: str, path: Path) -> Path:
    fig, axes = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
    keys = [("S_sosl1", "first level, pendulum"), ("S_sosl2", "first level, cart"),
            ("S", "second level S")]
    for name, r in rows.items():
        if not np.all(np.isfinite(r.diag["S"])):
            continue  # LQR has no sliding surfaces
        for ax, (k, _) in zip(axes, keys, strict=True):
            ax.plot(r.t, r.diag[k], color=STYLE.get(name), lw=1.0, label=name)
    for ax, (k, lab) in zip(axes, keys, strict=True):
        ax.set_ylabel(f"{k} ({lab})", fontsize=8)
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("t (s)")
    axes[0].set_title(f"Sliding surfaces, {title} (HSM/HFTSM: s1, s2 of (35)/(36))",
                      fontsize=9)
    return _save(fig, path)


def _phase(rows: dict[str, SimResult], title: str, path: Path) -> Path:
    fig, axes = plt.subplots(1, 2, figsize=(9, 4))
    for name, r in rows.items():
        axes[0].plot(r.x[:, 0], r.x[:, 1], color=STYLE.get(name), lw=1.0, label=name)
        axes[1].plot(r.x[:, 2], r.x[:, 3], color=STYLE.get(name), lw=1.0, label=name)
    axes[0].set_xlabel("x1 (rad)")
    axes[0].set_ylabel("x2 (rad/s)")
    axes[1].set_xlabel("x3 (m)")
    axes[1].set_ylabel("x4 (m/s)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"Phase trajectories, {title}")
    return _save(fig, path)


def _control(rows: dict[str, SimResult], title: str, path: Path) -> Path:
    fig, axes = plt.subplots(2, 1, figsize=(7, 6))
    for name, r in rows.items():
        axes[0].plot(r.t, r.u, color=STYLE.get(name), lw=0.8, label=name)
        axes[1].plot(r.t, r.u, color=STYLE.get(name), lw=0.8, label=name)
    # The lower panel zooms into the steady part, where chattering shows.
    tail = [r.u[r.t >= 2.0] for r in rows.values()]
    lim = max(float(np.max(np.abs(u))) for u in tail if u.size) if tail else 1.0
    axes[1].set_xlim(2.0, max(float(r.t[-1]) for r in rows.values()))
    axes[1].set_ylim(-1.1 * lim, 1.1 * lim)
    for ax in axes:
        ax.set_ylabel("u (N)")
        ax.grid(True, alpha=0.3)
    axes[1].set_xlabel("t (s)")
    axes[0].legend(fontsize=8)
    axes[0].set_title(f"Control input, {title} (lower: t >= 2 s)")
    return _save(fig, path)


def _dob(rows: dict[str, SimResult], title: str, path: Path) -> Path:
    r = rows["DOSHFTSM"]
    fig, axes = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for i, (ax, unit) in enumerate(zip(axes, ("rad/s²", "m/s²"), strict=True)):
        ax.plot(r.t, r.n_true[:, i], "k", lw=1.2, label=f"n{i + 1} (true)")
        ax.plot(r.t, r.diag[f"n{i + 1}_hat"], "tab:green", lw=1.0, ls="--",
                label=f"n{i + 1}_hat (DOB)")
        ax.set_ylabel(f"n{i + 1} ({unit})")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    axes[-1].set_xlabel("t (s)")
    axes[0].set_title(f"Disturbance observer (5), DOSHFTSM, {title}")
    return _save(fig, path)


KINDS = {"states": _states, "surfaces": _surfaces, "phase": _phase, "control": _control,
         "dob": _dob}


def scenario_figures(scenario: str, rows: dict[str, SimResult], out: Path) -> list[Path]:
    """All figures of one scenario; file names carry the paper's figure numbers."""
    from hil.paper import FIGURES

    out.mkdir(parents=True, exist_ok=True)
    title = SCENARIO_TITLE.get(scenario, scenario)
    paths = []
    for kind, fn in KINDS.items():
        number = FIGURES[scenario][kind]
        paths.append(fn(rows, title, out / f"{number}_{scenario}_{kind}.png"))
    return paths


def write_figures(
    results: dict[str, dict[str, SimResult]], out: Path, workers: int = 2
) -> list[Path]:
    """Write every figure into ``out``; one process per scenario when ``workers`` > 1."""
    out = Path(out)
    if workers > 1:
        style = figure_style.current()  # the workers write in this process's style
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = [pool.submit(_styled_scenario_figures, style, s, rows, out)
                       for s, rows in results.items()]
            return [p for f in futures for p in f.result()]
    return [p for s, rows in results.items() for p in scenario_figures(s, rows, out)]


def _styled_scenario_figures(style: figure_style.FigureStyle, scenario: str,
                             rows: dict[str, SimResult], out: Path) -> list[Path]:
    figure_style.use(style)
    return scenario_figures(scenario, rows, out)


def bus_dob_figure(run: Run, accuracy: dict[str, Any], profile: str, path: Path) -> Path:
    """Figure 6 from a bus run: n̂ (``/controller``) against the virtual rig's true n
    (``/truth/disturbance``), both channels, on loop time, with the start of RUNNING
    marked and the accuracy ratios of :mod:`hil.dob_accuracy` in each title.

    Args:
        run: the run log (:class:`hil.report.Run`) of DOSHFTSM in scenario 1.
        accuracy: :func:`hil.dob_accuracy.dob_accuracy` of that run.
        profile: the profile's name, for the title.
        path: the PNG to write.
    """
    from hil.dob_accuracy import ratios_caption

    c, truth = run.col("/controller"), run.col("/truth/disturbance")
    fig, axes = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    start = accuracy.get("running_start_s")
    for i, (ax, unit) in enumerate(zip(axes, ("rad/s²", "m/s²"), strict=True)):
        ax.plot(truth.t, truth[f"n{i + 1}"], "k", lw=1.2, label=f"n{i + 1} (true)")
        ax.plot(c.t, c[f"n{i + 1}_hat"], "tab:green", lw=1.0, ls="--",
                label=f"n{i + 1}_hat (DOB)")
        if start is not None:
            ax.axvline(start, color="tab:blue", lw=0.8, ls=":", label="RUNNING")
        ax.set_ylabel(f"n{i + 1} ({unit})")
        ax.set_title(ratios_caption(accuracy, f"n{i + 1}"), fontsize=8, loc="left")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel("t (s, loop time of the run)")
    fig.suptitle(f"Disturbance observer (5), DOSHFTSM, scenario 1, over the bus"
                 f" (lockstep HIL, profile {profile})", fontsize=10)
    return _save(fig, path)
