"""``hil paper``: the paper's simulation study (Section 4), reproduced.

Runs scenarios 1 and 2 with HSM, HFTSM and DOSHFTSM (Table 1) plus the LQR reference,
prints our Table 2 beside the paper's, adds peak/RMS/total variation of u and settling
times, and writes figures matching the paper's Figures 2-10.
"""

from __future__ import annotations

import json
import math
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from controller import metrics
from controller.model import CartPoleParams
from controller.registry import NAMES, make_controller
from controller.scenarios import SCENARIOS
from controller.simulate import Mode, SimResult, simulate
from hil.progress import progress

#: Table 2 of the paper (scenario 1): ISE x1, ISE x3, ITAE x1, ITAE x3.
PAPER_TABLE2: dict[str, tuple[float, float, float, float]] = {
    "HSM": (0.0657, 0.4754, 0.0032, 0.0080),
    "HFTSM": (0.0611, 0.4525, 0.0029, 0.0085),
    "DOSHFTSM": (0.0406, 0.2686, 0.0022, 0.0063),
}

#: Paper figure numbers, per scenario: (states, surfaces, phase, control, DOB).
FIGURES: dict[str, dict[str, str]] = {
    "s1": {"states": "fig02", "surfaces": "fig03", "phase": "fig04", "control": "fig05",
           "dob": "fig06"},
    "s2": {"states": "fig07", "surfaces": "fig08", "phase": "fig09", "control": "fig10",
           "dob": "extra"},
}


@dataclass(frozen=True)
class StudySettings:
    """Settings of one study run (all times in s)."""

    mode: Mode = "continuous"
    dt: float = 1e-3
    duration: float = 10.0
    control_period: float = 1e-3
    velocity: str = "measured"
    observer: str = "tanh"


def _finite_or_none(v: float) -> float | None:
    return v if math.isfinite(v) else None


def summarise(r: SimResult) -> dict[str, Any]:
    """The indices of one run, as plain JSON-ready values."""
    t, x1, x3, u = r.t, r.x[:, 0], r.x[:, 2], r.u
    return {
        "ise_x1": metrics.ise(t, x1),
        "ise_x3": metrics.ise(t, x3),
        "itae_x1": metrics.itae(t, x1),
        "itae_x3": metrics.itae(t, x3),
        "peak_u": metrics.peak_abs(u),
        "rms_u": metrics.rms(t, u),
        "tv_u": metrics.total_variation(u),
        "settle_x1": _finite_or_none(metrics.settling_time(t, x1)),
        "settle_x3": _finite_or_none(metrics.settling_time(t, x3)),
        "final_x1": float(x1[-1]),
        "final_x3": float(x3[-1]),
        "singular_samples": r.singular_samples,
        "diverged_at": r.diverged_at,
    }


def run_one(scenario: str, controller: str, settings: StudySettings) -> SimResult:
    """Simulate one (scenario, controller) pair with the paper's plant."""
    plant = CartPoleParams.paper()
    period = settings.control_period if settings.mode == "sampled" else settings.dt
    ctrl = make_controller(controller, plant, period, settings.velocity,
                           observer=settings.observer)
    return simulate(
        ctrl,
        SCENARIOS[scenario],
        mode=settings.mode,
        dt=settings.dt,
        duration=settings.duration,
        control_period=settings.control_period,
    )


def _run_star(args: tuple[str, str, StudySettings]) -> SimResult:
    return run_one(*args)


def run_study(settings: StudySettings, workers: int = 2) -> dict[str, dict[str, SimResult]]:
    """All scenarios × controllers; uses ``workers`` processes (1: in this process)."""
    jobs = [(s, c, settings) for s in SCENARIOS for c in NAMES]
    if workers > 1:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            results = list(progress(pool.map(_run_star, jobs), len(jobs), "hil paper"))
    else:
        results = list(progress(map(_run_star, jobs), len(jobs), "hil paper"))
    out: dict[str, dict[str, SimResult]] = {}
    for (s, _c, _), r in zip(jobs, results, strict=True):
        out.setdefault(s, {})[r.controller] = r
    return out


def format_table(summary: dict[str, dict[str, dict[str, Any]]]) -> str:
    """Table 2 beside the paper's, then the extra indices, as fixed-width text."""
    lines: list[str] = []
    for scen, rows in summary.items():
        lines.append(f"Scenario {scen[1:]}" + (" (the paper's Table 2)" if scen == "s1" else
                                               " (the paper publishes no table)"))
        head = f"  {'controller':<10} {'ISE x1':>9} {'ISE x3':>9} {'ITAE x1':>9} {'ITAE x3':>9}"
        if scen == "s1":
            head += "   |  paper: ISE x1   ISE x3  ITAE x1  ITAE x3"
        lines.append(head)
        for name, m in rows.items():
            line = (f"  {name:<10} {m['ise_x1']:9.4f} {m['ise_x3']:9.4f} {m['itae_x1']:9.4f}"
                    f" {m['itae_x3']:9.4f}")
            if scen == "s1" and name in PAPER_TABLE2:
                p = PAPER_TABLE2[name]
                line += f"   |  {p[0]:14.4f} {p[1]:8.4f} {p[2]:8.4f} {p[3]:8.4f}"
            lines.append(line)
        lines.append(f"  {'controller':<10} {'peak|u|N':>9} {'RMS u N':>9} {'TV(u) N':>9}"
                     f" {'t2% x1 s':>9} {'t2% x3 s':>9} {'x1(end)':>10} {'x3(end)':>10}"
                     f" {'guarded':>7}")
        for name, m in rows.items():
            def ts(v: float | None) -> str:
                return f"{v:9.2f}" if v is not None else f"{'>end':>9}"
            lines.append(f"  {name:<10} {m['peak_u']:9.2f} {m['rms_u']:9.2f} {m['tv_u']:9.1f}"
                         f" {ts(m['settle_x1'])} {ts(m['settle_x3'])} {m['final_x1']:10.2e}"
                         f" {m['final_x3']:10.2e} {m['singular_samples']:7d}"
                         + (f"  DIVERGED at t = {m['diverged_at']:.3f} s (indices up to there)"
                            if m["diverged_at"] is not None else ""))
        lines.append("")
    return "\n".join(lines)


def main(
    settings: StudySettings,
    out: Path | None,
    as_json: bool,
    workers: int = 2,
    figures: bool = True,
) -> dict[str, Any]:
    """Run the study, print it, write figures; return the JSON-ready results."""
    t0 = time.perf_counter()
    results = run_study(settings, workers)
    summary = {s: {c: summarise(r) for c, r in rows.items()} for s, rows in results.items()}
    written: list[str] = []
    if figures and out is not None:
        from hil.paper_figures import write_figures  # matplotlib only when needed

        written = [str(p) for p in write_figures(results, out, workers)]
    doc: dict[str, Any] = {
        "settings": {
            "mode": settings.mode,
            "dt_s": settings.dt,
            "duration_s": settings.duration,
            "control_period_s": settings.control_period if settings.mode == "sampled" else None,
            "velocity": settings.velocity,
            "observer": settings.observer,
            "integrator": "RK4, fixed step",
            "plant": "paper (34) in disturbed form (3), m_c 1 kg, m_p 0.05 kg, L 0.5 m, g 9.8",
        },
        "results": summary,
        "paper_table2_s1": {
            k: dict(zip(("ise_x1", "ise_x3", "itae_x1", "itae_x3"), v, strict=True))
            for k, v in PAPER_TABLE2.items()
        },
        "figures": written,
        "elapsed_s": time.perf_counter() - t0,
    }
    if as_json:
        print(json.dumps(doc, indent=2))
    else:
        s = settings
        cp = f", control period {s.control_period * 1e3:g} ms" if s.mode == "sampled" else ""
        print(f"Paper study: mode {s.mode}, RK4 dt {s.dt * 1e3:g} ms{cp}, "
              f"{s.duration:g} s, " + ("rates and n̂ from the extended state observers"
                                       " (observer eso, not the paper's)" if s.observer == "eso"
                                       else f"velocities {s.velocity}, observer {s.observer}")
              + "\n")
        print(format_table(summary))
        if written:
            print(f"figures: {len(written)} files in {out}")
        print(f"elapsed: {doc['elapsed_s']:.1f} s")
    return doc
