"""PNG figures of ``hil report`` (headless, Agg): one run, and the overlays of two.

Times are loop times in s (0 = the deadline of cycle 0); the RUNNING window of the
summary is shaded where it helps. Where a figure has nothing to show (no controller
output, no truth channels, a lockstep run's zero jitter) it says so in the axes instead
of staying empty.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes

from hil import figure_style
from hil.dob_accuracy import ratios_caption
from hil.loop import OPERATOR_PREFIX
from hil.progress import progress
from hil.report import STATES, Run

#: Files of one run's report, in the order they are written.
RUN_FIGURES = ("theta_x.png", "sliding.png", "phase.png", "command.png", "dob.png",
               "timing.png", "supervisor.png")
#: Files of a comparison (next to the two runs' folders ``a/`` and ``b/``).
COMPARE_FIGURES = ("compare_theta_x.png", "compare_force.png", "compare_sliding.png")

#: The sliding variables of /controller with their units (S is a weighted sum, (14)).
SLIDING = (("s1", "s1 (rad)"), ("s2", "s2 (m)"), ("S_sosl1", "S_sosl1 (rad/s)"),
           ("S_sosl2", "S_sosl2 (m/s)"), ("S", "S = a1·S_sosl1 + a2·S_sosl2\n(a1·rad/s + a2·m/s)"))
RUN_COLOURS = ("tab:blue", "tab:orange")
_NOTE: dict[str, Any] = {"ha": "center", "va": "center", "fontsize": 9,
         "bbox": {"boxstyle": "round", "fc": "lightyellow", "ec": "0.6"}}


_save = figure_style.save


def _note(ax: Axes, text: str, y: float = 0.5) -> None:
    ax.text(0.5, y, text, transform=ax.transAxes, **_NOTE)


def _shade_running(ax: Axes, run: Run, summary: dict[str, Any]) -> None:
    w = summary["window"]
    if w["start_s"] is not None:
        ax.axvspan(w["start_s"], w["end_s"], color="tab:green", alpha=0.07, lw=0)


def _hlines(ax: Axes, value: float | None, colour: str, label: str, ls: str = "--") -> None:
    if value is None:
        return
    ax.axhline(value, color=colour, ls=ls, lw=0.9, label=label)
    ax.axhline(-value, color=colour, ls=ls, lw=0.9)


def theta_x(run: Run, s: dict[str, Any], path: Path) -> Path:
    """θ and x over time with the balance and capture windows and the cart's soft limit."""
    meas = run.col("/measurement")
    lim = s["limits"]
    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    axes[0].plot(meas.t, meas["theta"], "tab:blue", lw=0.9, label="θ (measured)")
    _hlines(axes[0], lim["theta_balance"], "tab:red", f"±theta_balance {lim['theta_balance']} rad")
    _hlines(axes[0], lim["capture_window"], "tab:purple",
            f"±capture_window {lim['capture_window']} rad", ls=":")
    axes[1].plot(meas.t, meas["x"], "tab:blue", lw=0.9, label="x_c (measured)")
    _hlines(axes[1], lim["cart_soft_limit"], "tab:red",
            f"±cart_soft_limit {lim['cart_soft_limit']} m")
    missing = [k for k in ("theta_balance", "capture_window", "cart_soft_limit")
               if lim[k] is None]
    if missing:
        src = lim["source"] or "no TOML config attached"
        _note(axes[0], f"not drawn ({src}): {', '.join(missing)}", y=0.12)
    for ax, lab in zip(axes, ("θ (rad)", "x_c (m)"), strict=True):
        _shade_running(ax, run, s)
        ax.set_ylabel(lab)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=7)
    axes[1].set_xlabel("t (s)")
    axes[0].set_title(f"Pendulum angle and cart position, {run.label}"
                      " (green: RUNNING window)", fontsize=9)
    return _save(fig, path)


def sliding(run: Run, s: dict[str, Any], path: Path) -> Path:
    """The sliding variables of /controller."""
    c = run.col("/controller")
    fig, axes = plt.subplots(len(SLIDING), 1, figsize=(8, 9), sharex=True)
    for ax, (key, lab) in zip(axes, SLIDING, strict=True):
        if len(c):
            ax.plot(c.t, c[key], "tab:green", lw=0.8)
            _shade_running(ax, run, s)
        ax.set_ylabel(lab, fontsize=8)
        ax.grid(True, alpha=0.3)
    if not len(c):
        _note(axes[0], "no /controller output: the run never armed")
        axes[0].set_xlim(0.0, max(run.t_end(), 1e-3))
    axes[-1].set_xlabel("t (s)")
    axes[0].set_title(f"Sliding variables (9), (10), (14), {run.label}", fontsize=9)
    return _save(fig, path)


def phase(run: Run, s: dict[str, Any], path: Path) -> Path:
    """Phase portraits (θ, θ̇) and (x, ẋ) of /measurement (rates: the loop's TD)."""
    meas = run.col("/measurement")
    _, mask = run.in_window("/measurement")
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.5))
    for ax, (p, v), (xl, yl) in zip(
            axes, (("theta", "theta_dot"), ("x", "x_dot")),
            (("θ (rad)", "θ̇ (rad/s)"), ("x_c (m)", "ẋ_c (m/s)")), strict=True):
        ax.plot(meas[p], meas[v], color="0.7", lw=0.7, label="whole run")
        if mask.any():
            ax.plot(meas[p][mask], meas[v][mask], "tab:blue", lw=0.8, label="RUNNING")
            ax.plot(meas[p][mask][:1], meas[v][mask][:1], "go", ms=5, label="start of RUNNING")
            ax.plot(meas[p][mask][-1:], meas[v][mask][-1:], "rs", ms=5, label="end")
        else:
            _note(ax, "the run never reached RUNNING\n(grey: the whole run)")
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(f"Phase portraits, {run.label} (rates: the loop's tracking differentiator)",
                 fontsize=9)
    return _save(fig, path)


def command(run: Run, s: dict[str, Any], path: Path) -> Path:
    """Force and current before and after limiting, with the limits and limited cycles."""
    c = run.col("/command")
    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    limited = c["limited"] > 0
    for ax, (req, out, lim, unit, name) in zip(axes, (
            ("force_cmd", "force", "force_limit", "N", "force"),
            ("current_cmd", "current", "current_limit", "A", "current")), strict=True):
        ax.plot(c.t, c[req], color="0.55", lw=1.4, label=f"{req} (requested)")
        ax.plot(c.t, c[out], "tab:blue", lw=0.7, label=f"{out} (after limiting)")
        ax.plot(c.t, c[lim], "tab:red", ls="--", lw=0.8, label=f"±{lim}")
        ax.plot(c.t, -c[lim], "tab:red", ls="--", lw=0.8)
        if limited.any():
            ax.plot(c.t[limited], c[out][limited], "rx", ms=3, label="limited")
        _shade_running(ax, run, s)
        ax.set_ylabel(f"{name} ({unit})")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=7)
        # the limit can be far above the command (sim: 320 N for an 82 N peak): then
        # zoom to the command and say where the limit is
        vals = np.concatenate([c[req], c[out]])
        vals = vals[np.isfinite(vals)]
        span = float(np.max(np.abs(vals))) if vals.size else 0.0
        lims = c[lim][np.isfinite(c[lim])]
        top = float(np.max(lims)) if lims.size else 0.0
        if span > 0 and top > 3 * span:
            ax.set_ylim(-1.15 * span, 1.15 * span)
            _note(ax, f"±{lim} up to {top:.4g} {unit}: beyond the axes", y=0.1)
        elif max(span, top) > 0:
            ax.set_ylim(-1.1 * max(span, top), 1.1 * max(span, top))
    share = s["metrics"]["saturation_share"]
    axes[0].set_title(f"Command before and after limiting, {run.label}; saturation share"
                      f" {share if share is None else f'{100 * share:.2f} %'} of RUNNING",
                      fontsize=9)
    axes[1].set_xlabel("t (s)")
    return _save(fig, path)


#: ``[controller] observer`` → (the DOB figure's title, the estimate's legend name)
_OBSERVER_NAMES = {
    "tanh": ("Disturbance observer (5)", "DOB"),
    "off": ("Disturbance estimate held at 0 (observer off: the ablation)", "held at 0"),
    "eso": ("Extended state observers (observer = eso, not the paper's)", "ESO"),
}


def dob(run: Run, s: dict[str, Any], path: Path) -> Path:
    """DOB estimates n1_hat, n2_hat against the virtual rig's true disturbance, each axis
    captioned with the accuracy ratios of the summary (:mod:`hil.dob_accuracy`)."""
    c = run.col("/controller")
    truth = run.col("/truth/disturbance")
    title, short = _OBSERVER_NAMES.get(run.observer, _OBSERVER_NAMES["tanh"])
    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for i, (ax, unit) in enumerate(zip(axes, ("rad/s²", "m/s²"), strict=True)):
        if len(truth):
            ax.plot(truth.t, truth[f"n{i + 1}"], "tab:red", lw=1.1, label=f"n{i + 1} (true)")
        if len(c):
            ax.plot(c.t, c[f"n{i + 1}_hat"], "tab:green", lw=0.9, ls="--",
                    label=f"n{i + 1}_hat ({short})")
            est = c[f"n{i + 1}_hat"]
            if not np.any(np.isfinite(est) & (est != 0)):
                _note(ax, f"n{i + 1}_hat is 0 throughout: {run.controller} has no"
                          " disturbance observer", y=0.75)
        _shade_running(ax, run, s)
        ax.set_ylabel(f"n{i + 1} ({unit})")
        ax.grid(True, alpha=0.3)
        acc = s.get("dob_accuracy")
        if acc is not None:
            ax.set_title(ratios_caption(acc, f"n{i + 1}"), fontsize=8, loc="left")
        if len(truth) or len(c):
            ax.legend(loc="upper right", fontsize=7)
    if not len(c):
        _note(axes[0], "no /controller output: the run never armed", y=0.3)
    if len(truth):
        _note(axes[1], "truth: the virtual rig's lumped disturbance, defined against the force"
                       " the drive actually applied", y=0.1)
    else:
        _note(axes[1], "no /truth/disturbance: a real rig (no true disturbance to compare)")
    if not len(truth) and not len(c):
        axes[0].set_xlim(0.0, max(run.t_end(), 1e-3))
    axes[-1].set_xlabel("t (s)")
    fig.suptitle(f"{title}, {run.label}", fontsize=9)
    return _save(fig, path)


def timing(run: Run, s: dict[str, Any], path: Path) -> Path:
    """Loop period, jitter histogram, and the read / compute / write phase times."""
    tim = run.col("/timing")
    fig, axes = plt.subplots(2, 2, figsize=(10, 7))
    ax = axes[0, 0]
    ax.plot(tim.t, tim["period_us"], "tab:blue", lw=0.6)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("period (µs)")
    ax.set_title("loop period (time since the previous wake)", fontsize=9)
    if run.lockstep:
        _note(ax, "lockstep clock: the period is the nominal one", y=0.8)
    ax = axes[0, 1]
    jit = tim["jitter_us"]
    jit = jit[np.isfinite(jit)]
    if run.lockstep or not jit.size or not np.any(jit != 0):
        ax.set_xlim(0.0, 1.0)
        ax.set_ylim(0.0, 1.0)
        why = "lockstep clock: no wall-clock deadlines" if run.lockstep else "no lateness logged"
        _note(ax, f"{why}\nwake jitter is 0 µs in every cycle ({len(tim)} cycles)\n"
                  "(no histogram to draw)")
        ax.set_xticks([])
        ax.set_yticks([])
    else:
        ax.hist(jit, bins=min(100, max(10, jit.size // 50)), color="tab:blue")
        ax.set_yscale("log")
        m = s["metrics"]
        for key, col in (("jitter_p50_us", "tab:green"), ("jitter_p99_us", "tab:orange"),
                         ("jitter_max_us", "tab:red")):
            if m[key] is not None:
                ax.axvline(m[key], color=col, lw=0.9, ls="--",
                           label=f"{key[7:10]} {m[key]:.1f} µs")
        ax.legend(fontsize=7)
    ax.set_xlabel("wake jitter (µs)")
    ax.set_ylabel("cycles")
    ax.set_title("wake lateness after the deadline", fontsize=9)
    ax = axes[1, 0]
    for key, col in (("read_us", "tab:blue"), ("compute_us", "tab:orange"),
                     ("write_us", "tab:green")):
        ax.plot(tim.t, tim[key], color=col, lw=0.5, label=key[:-3])
    ax.set_xlabel("t (s)")
    ax.set_ylabel("phase time (µs)")
    ax.set_yscale("log")
    ax.legend(fontsize=7)
    ax.set_title("read, compute and write phases", fontsize=9)
    ax = axes[1, 1]
    data = [v[np.isfinite(v) & (v > 0)] for v in (tim["read_us"], tim["compute_us"],
                                                   tim["write_us"])]
    if all(d.size for d in data):
        ax.boxplot(data, showfliers=False)
        ax.set_xticks([1, 2, 3], ["read", "compute", "write"])
        ax.set_yscale("log")
    else:
        _note(ax, "no phase times logged")
    ax.set_xlabel("phase")
    ax.set_ylabel("phase time (µs)")
    ax.set_title("phase time distribution (box: quartiles, whiskers: 1.5 IQR)", fontsize=9)
    for a in axes.flat:
        a.grid(True, alpha=0.3)
    fig.suptitle(f"Loop timing, {run.label}", fontsize=10)
    return _save(fig, path)


def supervisor(run: Run, s: dict[str, Any], path: Path) -> Path:
    """The supervisor's state over time, with trips and other nodes' e-stop frames."""
    fig, ax = plt.subplots(figsize=(9, 4.5))
    changes = run.states()
    t_end = run.t_end()
    ys = {name: i for i, name in enumerate(STATES)}
    if changes:
        ts = [t for t, _, _ in changes] + [t_end]
        ys_ = [ys.get(st, -1) for _, st, _ in changes]
        ax.step(ts, [*ys_, ys_[-1]], where="post", color="tab:blue", lw=1.5)
    else:
        _note(ax, "no /supervisor/state messages")
    x_lo = min(0.0, changes[0][0]) if changes else 0.0
    x_hi = max(t_end, 1e-3) * 1.02
    for e in s["estops"]:
        ax.axvline(e["t_s"], color="tab:red", ls="--", lw=1.0)
        trip_label(ax, e["t_s"], ys["ESTOP"], f"trip {e['trip']}: {e['detail']}", x_lo, x_hi)
    for f in s["estop_frames"]:
        if f["direction"] == "rx":
            ax.plot([f["first_s"]], [ys["ESTOP"] + 0.25], "v", color="darkred", ms=7)
            ax.annotate(f"{f['frame']} rx: {f['reason']}", (f["first_s"], ys["ESTOP"] + 0.25),
                        xytext=(6, 2), textcoords="offset points", fontsize=7, color="darkred")
    warned = operated = False
    for t_ns, m in run.data.channels.get("/supervisor/log", []):
        t = run.t_of(t_ns)
        msg = str(m.get("message", ""))
        if m.get("level") == 3:  # foxglove WARNING
            ax.plot([t], [-0.6], "|", color="tab:orange", ms=10,
                    label=None if warned else "warning")
            warned = True
        elif msg.startswith(OPERATOR_PREFIX):
            ax.plot([t], [-0.6], "^", color="tab:purple", ms=6,
                    label=None if operated else "operator command")
            ax.annotate(msg[len(OPERATOR_PREFIX):], (t, -0.6), xytext=(4, 4),
                        textcoords="offset points", fontsize=7, color="tab:purple")
            operated = True
    if warned or operated:
        ax.legend(loc="lower right", fontsize=7)
    ax.set_yticks(range(len(STATES)), STATES)
    ax.set_ylim(-1.0, len(STATES) - 0.3)
    ax.set_xlim(x_lo, x_hi)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("supervisor state (name)")
    ax.grid(True, alpha=0.3)
    n = len(s["estops"])
    ax.set_title(f"Supervisor state timeline, {run.label}"
                 + (f"; {n} trip{'s' if n != 1 else ''} (red)" if n else "; no trips"),
                 fontsize=9)
    return _save(fig, path)


def trip_label(ax: Axes, t: float, y: float, text: str, x_lo: float, x_hi: float) -> None:
    """A trip's label beside its line, on the side with room (right of an early trip,
    left of a late one), wrapped, so that it stays inside the axes and clear of the
    tick labels."""
    import textwrap

    early = t - x_lo < 0.5 * (x_hi - x_lo)
    wrapped = "\n".join(textwrap.wrap(text, 48)[:4])
    ax.annotate(wrapped, (t, y), xytext=(6 if early else -6, -8), textcoords="offset points",
                ha="left" if early else "right", va="top", fontsize=7, color="tab:red")


_RUN_KINDS = (theta_x, sliding, phase, command, dob, timing, supervisor)


def run_figures(run: Run, summary: dict[str, Any], out: Path) -> list[Path]:
    """Write every figure of one run into ``out`` (:data:`RUN_FIGURES`)."""
    kinds = zip(_RUN_KINDS, RUN_FIGURES, strict=True)
    return [fn(run, summary, out / name)
            for fn, name in progress(kinds, len(RUN_FIGURES), f"figures of {run.label}",
                                     unit="figure")]


def _legend_labels(a: Run, b: Run) -> tuple[str, str]:
    return f"A: {a.label}", f"B: {b.label}"


def _compare_pair(a: Run, b: Run, topic: str, fields: tuple[str, str],
                  ylabels: tuple[str, str], lw: float, title: str, path: Path) -> Path:
    """Two stacked panels, one channel field each, both runs overlaid."""
    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for run, lab, col in zip((a, b), _legend_labels(a, b), RUN_COLOURS, strict=True):
        data = run.col(topic)
        for ax, name in zip(axes, fields, strict=True):
            ax.plot(data.t, data[name], color=col, lw=lw, label=lab)
    for ax, lab in zip(axes, ylabels, strict=True):
        ax.set_ylabel(lab)
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=7)
    axes[1].set_xlabel("t (s)")
    axes[0].set_title(title, fontsize=9)
    return _save(fig, path)


def compare_theta_x(a: Run, b: Run, path: Path) -> Path:
    """θ and x of both runs."""
    return _compare_pair(a, b, "/measurement", ("theta", "x"), ("θ (rad)", "x_c (m)"), 0.9,
                         "Pendulum angle and cart position, A and B", path)


def compare_force(a: Run, b: Run, path: Path) -> Path:
    """The force after limiting of both runs (lower: the requested force)."""
    return _compare_pair(a, b, "/command", ("force", "force_cmd"),
                         ("force after limiting (N)", "force requested (N)"), 0.7,
                         "Force on the cart, A and B", path)


def compare_sliding(a: Run, b: Run, path: Path) -> Path:
    """The sliding variables of both runs."""
    fig, axes = plt.subplots(len(SLIDING), 1, figsize=(8, 9), sharex=True)
    for run, lab, col in zip((a, b), _legend_labels(a, b), RUN_COLOURS, strict=True):
        c = run.col("/controller")
        if not len(c):
            _note(axes[0], f"{lab}: no /controller output (never armed)",
                  y=0.8 if run is a else 0.2)
            continue
        for ax, (key, _) in zip(axes, SLIDING, strict=True):
            ax.plot(c.t, c[key], color=col, lw=0.8, label=lab)
    for ax, (_, ylab) in zip(axes, SLIDING, strict=True):
        ax.set_ylabel(ylab, fontsize=8)
        ax.grid(True, alpha=0.3)
    if axes[0].get_legend_handles_labels()[0]:
        axes[0].legend(loc="upper right", fontsize=7)
    axes[-1].set_xlabel("t (s)")
    axes[0].set_title("Sliding variables, A and B (HSM/HFTSM: s1, s2 of (35)/(36))", fontsize=9)
    return _save(fig, path)


def compare_figures(a: Run, b: Run, out: Path) -> list[Path]:
    """Write the overlay figures of two runs into ``out`` (:data:`COMPARE_FIGURES`)."""
    out.mkdir(parents=True, exist_ok=True)
    kinds = (compare_theta_x, compare_force, compare_sliding)
    return [fn(a, b, out / name) for fn, name in zip(kinds, COMPARE_FIGURES, strict=True)]
