"""How close the disturbance observer's estimate is to the truth, measured from a run log.

The bridge logs the DOB's estimates n1_hat, n2_hat (5) on ``/controller`` every cycle and,
when the rig is virtual, the rig's true lumped disturbance n1, n2 on
``/truth/disturbance`` with the same log time (one cycle, one time). For each channel and
window this module gives RMS(n̂ − n), RMS(n) and their ratio (issue 13's measure: 0 is a
perfect estimate, 1 is no better than n̂ = 0; above 1, worse than none).

Windows, in loop time from the cycle that entered RUNNING (:class:`hil.report.Window`):

* ``settled``: [RUNNING + 2 s, RUNNING + 10 s), after the start-up transient;
* ``transient``: [RUNNING, RUNNING + 1 s), the first second.

Each is also cut at the end of the first RUNNING segment (a trip, the controlled stop, or
the end of the data): a window that is cut says so (``clipped``, and the end it asked for),
and one with fewer than two samples has no numbers. RMS is time-weighted
(:func:`controller.metrics.rms`, trapezoid), as the report's RMS current is.

A run without the truth channel (a physical rig) has no accuracy to give: its result says
``"no truth channel"``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from controller import metrics

if TYPE_CHECKING:  # hil.report imports this module
    from hil.report import Run

#: Window name → (start, end) in s after the cycle that entered RUNNING.
WINDOWS: dict[str, tuple[float, float]] = {"settled": (2.0, 10.0), "transient": (0.0, 1.0)}
#: The DOB's channels: estimate field of /controller, truth field of /truth/disturbance, unit.
CHANNELS = (("n1", "n1_hat", "n1", "rad/s²"), ("n2", "n2_hat", "n2", "m/s²"))
NO_TRUTH = "no truth channel"
NEVER_RUNNING = "never RUNNING"

DEFINITION = (
    "per channel: RMS(n̂ − n), RMS(n) (time-weighted, trapezoid) and RMS(n̂ − n) / RMS(n) of"
    " /controller n1_hat, n2_hat against /truth/disturbance n1, n2 at the same cycles;"
    " settled: [RUNNING + 2 s, RUNNING + 10 s), transient: [RUNNING, RUNNING + 1 s), both"
    " cut at the end of the first RUNNING segment (clipped: true). 0 is exact, 1 is no"
    " better than n̂ = 0"
)


def _paired(run: Run) -> tuple[np.ndarray, np.ndarray, dict[str, tuple[np.ndarray, np.ndarray]]]:
    """The cycles logged on both channels inside the RUNNING window: (log times ns, loop
    times s, {channel: (estimate, truth)})."""
    c, cm = run.in_window("/controller")
    tr = run.col("/truth/disturbance")
    t_ns, ic, it = np.intersect1d(c.t_ns[cm], tr.t_ns, return_indices=True)
    sel = np.nonzero(cm)[0][ic]
    pairs = {name: (c[est][sel], tr[true][it]) for name, est, true, _ in CHANNELS}
    return t_ns, (t_ns - run.t0_ns).astype(np.float64) * 1e-9, pairs


def _window(t: np.ndarray, pairs: dict[str, tuple[np.ndarray, np.ndarray]], start_s: float,
            span: tuple[float, float], running_end_s: float, period_s: float) -> dict[str, Any]:
    """One window's numbers (see the module docstring)."""
    lo, hi = start_s + span[0], start_s + span[1]
    m = (t >= lo - 1e-9) & (t < hi - 1e-9)  # half-open, robust to ns rounding
    end = float(t[m][-1]) if m.any() else None
    out: dict[str, Any] = {
        "from_s": lo, "to_s": hi, "requested_s": list(span),
        "first_sample_s": float(t[m][0]) if m.any() else None, "last_sample_s": end,
        "samples": int(m.sum()),
        # cut: the RUNNING segment's last cycle comes before the window's last period
        "clipped": running_end_s + 1.5 * period_s < hi,
        "channels": {},
    }
    for name, (est, true) in pairs.items():
        ok = m & np.isfinite(est) & np.isfinite(true)
        row: dict[str, float | None] = {"rms_error": None, "rms_true": None, "ratio": None}
        if int(ok.sum()) >= 2:
            err = metrics.rms(t[ok], est[ok] - true[ok])
            ref = metrics.rms(t[ok], true[ok])
            row = {"rms_error": err, "rms_true": ref, "ratio": err / ref if ref > 0 else None}
        out["channels"][name] = row
    return out


def dob_accuracy(run: Run) -> dict[str, Any]:
    """The DOB's accuracy in one run (see the module docstring).

    Returns:
        ``{"available": bool, "reason": str | None, "running_start_s", "running_end_s",
        "estimate_zero": bool, "windows": {"settled": ..., "transient": ...},
        "definition": str}``; each window has ``from_s``, ``to_s``, ``samples``,
        ``clipped``, ``first_sample_s``, ``last_sample_s`` and per channel ``rms_error``,
        ``rms_true``, ``ratio`` (None when not computable). ``reason`` is
        :data:`NO_TRUTH` or :data:`NEVER_RUNNING` when ``available`` is false.
    """
    out: dict[str, Any] = {"available": False, "reason": None, "running_start_s": None,
                           "running_end_s": None, "estimate_zero": None, "windows": {},
                           "definition": DEFINITION}
    if not run.has("/truth/disturbance"):
        out["reason"] = NO_TRUTH
        return out
    if run.window is None:
        out["reason"] = NEVER_RUNNING
        return out
    _, t, pairs = _paired(run)
    if t.size < 2:
        out["reason"] = "fewer than two RUNNING cycles with both the estimate and the truth"
        return out
    start, end = run.t_of(run.window.start_ns), float(t[-1])
    out.update(available=True, running_start_s=start, running_end_s=end,
               estimate_zero=all(not np.any(np.isfinite(e) & (e != 0))
                                 for e, _ in pairs.values()))
    for name, span in WINDOWS.items():
        out["windows"][name] = _window(t, pairs, start, span, end, run.period_s)
    return out


def _ratio(v: float | None) -> str:
    return "—" if v is None else f"{v:.3g}"


def format_lines(acc: dict[str, Any]) -> list[str]:
    """The accuracy as lines of the report's summary table."""
    label = "DOB accuracy"
    if not acc["available"]:
        return [f"  {label:<28} — ({acc['reason']})"]
    lines = []
    for name, w in acc["windows"].items():
        cells = []
        for ch, unit in ((c[0], c[3]) for c in CHANNELS):
            r = w["channels"][ch]
            cells.append(f"{ch}: RMS err {_ratio(r['rms_error'])} / RMS true "
                         f"{_ratio(r['rms_true'])} {unit} = {_ratio(r['ratio'])}")
        span = f"{w['requested_s'][0]:g}-{w['requested_s'][1]:g} s"
        cut = (f", clipped at {w['last_sample_s']:.3f} s (end of RUNNING)"
               if w["clipped"] and w["last_sample_s"] is not None else "")
        lines.append(f"  {'DOB ' + name + ' (' + span + ')':<28} " + "; ".join(cells)
                     + f"  [{w['samples']} cycles{cut}]")
    if acc["estimate_zero"]:
        lines.append(f"  {'':<28} n̂ is 0 throughout (no observer, or the observer off):"
                     " the ratio is 1 by construction")
    return lines


def ratios_caption(acc: dict[str, Any], channel: str) -> str:
    """A short caption of one channel's ratios, for the DOB figure."""
    if not acc["available"]:
        return f"{channel}: {acc['reason']}"
    parts = []
    for name, w in acc["windows"].items():
        r = w["channels"][channel]["ratio"]
        cut = " (clipped)" if w["clipped"] else ""
        parts.append(f"{name} {w['requested_s'][0]:g}-{w['requested_s'][1]:g} s{cut}: "
                     f"{_ratio(r)}")
    return f"RMS(n̂{channel[1]} − {channel}) / RMS({channel}): " + ", ".join(parts)
