"""``hil paper --over-bus``: the paper's study through the lockstep HIL stack.

Table 2's scenarios (1 and 2) with HSM, HFTSM, DOSHFTSM and LQR, plus the ablation
DOSHFTSM with n̂ held at 0 (``[controller] observer = "off"``), each run as ``hil sim
--lockstep`` runs it: the in-process virtual rig, the CAN bus, the bridge, the supervisor
and the MCAP run log, built by :func:`hil.app.build` from a shipped profile (``sim`` and
``rig-sim``) with config overrides. On the paper's plant (``sim``) a run starts where
the scenario does (:func:`scenario_start`); ``rig-sim`` keeps its bench start. Every
number comes from the run's log, read back as ``hil report`` reads it
(:func:`hil.report.summarize`): ISE and ITAE of x1 = θ and x3 = x_c over the first
RUNNING segment (:mod:`controller.metrics`, τ from RUNNING; also from the release), the
peak |current| sent (``/command.current``) and measured by the drive (DRIVE_STATUS frames of
``/can/rx``) against the profile's ``[supervisor] current_limit``, and the DOB's accuracy
(:mod:`hil.dob_accuracy`).

Beside them: the offline study (:func:`hil.paper.run_study`) sampled at the bus's period
with TANH-differentiator rates, the offline comparison closest to the bus, and the paper's
own Table 2 for scenario 1.

A run that trips, never reaches RUNNING, or cannot run at all is a row that says so (the
trip, its time, or the error), never a crash of the study. Runs are independent
processes' jobs (each on its own virtual channel, with its own log file), spread over a
pool of ``workers`` processes as :mod:`hil.paper` does.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
import time
import traceback
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from controller import metrics
from controller.model import CartPoleParams
from controller.registry import NAMES, make_controller
from controller.scenarios import SCENARIOS
from controller.simulate import simulate
from drivers.codec import decode_drive_status
from drivers.protocol import DRIVE_STATUS_ID
from hil.paper import PAPER_TABLE2, StudySettings, run_study, summarise
from hil.progress import progress

#: The profiles the study runs on (README: `sim` the paper's plant, `rig-sim` a bench).
PROFILES: tuple[str, ...] = ("sim", "rig-sim")
#: Table 2's scenarios, by the rig's number.
SCENARIO_NUMBERS: tuple[int, ...] = (1, 2)
#: The ablation row: DOSHFTSM with n̂ held at 0.
ABLATION = "DOSHFTSM n̂=0"
#: The departure row: DOSHFTSM with its rates and n̂ from the extended state observers
#: (``[controller] observer = "eso"``; not the paper's, README "The observer on the bus").
ESO_ROW = "DOSHFTSM ESO"
#: A row's label by the observer it runs with (DOSHFTSM only for the last two).
_LABELS = {"off": ABLATION, "eso": ESO_ROW}
#: The controller whose DOB accuracy and Figure 6 the study reports.
DOB_CONTROLLER = "DOSHFTSM"

COLUMNS: dict[str, str] = {
    "ise_x1": "ISE of x1 = θ over the first RUNNING segment (/measurement.theta), rad²·s",
    "ise_x3": "ISE of x3 = x_c over the first RUNNING segment (/measurement.x), m²·s",
    "itae_x1": "ITAE of x1, τ from the start of RUNNING, rad·s²",
    "itae_x3": "ITAE of x3, τ from the start of RUNNING, m·s²",
    "peak_current_A": "max |/command.current| (sent to the drive) over the whole run"
                      " (ARMING's first push included), A",
    "peak_current_measured_A": "max |current| the drive measured (its DRIVE_STATUS frames,"
                               " every 10 ms, in /can/rx) over the whole run, A",
    "peak_current_running_A": "max |/command.current| over the RUNNING window only, A",
    "from_release": "ISE/ITAE of x1, x3 from the first non-zero current (the release:"
                    " the offline study's t = 0) to the end of RUNNING; t_s: its start",
    "current_limit_A": "the profile's [supervisor] current_limit, A",
    "dob": "hil.dob_accuracy over this run (DOSHFTSM rows): settled and transient windows",
    "offline": "hil.paper.run_study, sampled at the bus period with TD rates: the same"
               " indices from t = 0 (release) to the end",
}


@dataclass(frozen=True)
class BusJob:
    """One lockstep run of the study (picklable: a pool's job).

    Attributes:
        profile: a shipped profile's name or a TOML path.
        scenario: the rig's scenario number (1 or 2).
        controller: a registry name (``doshftsm``).
        observer: ``tanh``, ``off`` (the ablation) or ``eso`` (the departure row).
        duration: the run's length in s of simulated time.
        log_path: the MCAP file this run writes.
        channel: the virtual bus channel of this run alone.
        overrides: further config overrides (section → key → value), e.g. for tests.
    """

    profile: str
    scenario: int
    controller: str
    observer: str
    duration: float
    log_path: str
    channel: str
    overrides: dict[str, dict[str, Any]] = field(default_factory=dict)

    @property
    def label(self) -> str:
        """The row's name in the table: ``HSM`` ... ``LQR``, or :data:`ABLATION`."""
        return _LABELS.get(self.observer, self.controller.upper())

    def config_overrides(self) -> dict[str, dict[str, Any]]:
        """The config overrides of this run, as ``hil sim --lockstep`` would give them."""
        o: dict[str, dict[str, Any]] = {
            "run": {"clock": "lockstep", "target": "virtual", "duration": self.duration},
            "rig": {"scenario": self.scenario},
            "controller": {"name": self.controller, "observer": self.observer},
            "bus": {"interface": "virtual", "channel": self.channel, "ignore_config": True},
            "log": {"enabled": True, "path": self.log_path},
        }
        for section, values in self.overrides.items():
            o.setdefault(section, {}).update(values)
        return o


#: Margin of the widened capture window beyond a scenario's start angle, rad.
CAPTURE_MARGIN = 0.05


def scenario_start(profile: str, scenario: int) -> dict[str, dict[str, Any]]:
    """The start overrides of a profile in a scenario.

    A profile of the paper's plant (``[rig] profile = "paper"``: ``sim``) starts where
    the scenario does (:data:`controller.scenarios.SCENARIOS` x0: -30° in 1, -45° in 2),
    as the offline study does, with its SIMULATION ONLY capture window widened to take
    the pole there (scenario 2's -45° is outside ``sim``'s 35.5°). Any other profile
    (``rig-sim``: a bench start at 5°, a 2.4 A drive) keeps its own start: only the
    scenario's disturbances are the paper's.
    """
    from hil.config import load_config

    cfg = load_config(profile)
    if cfg.rig.profile != "paper":
        return {}
    theta0 = SCENARIOS[f"s{scenario}"].x0[0]  # rad
    capture = max(cfg.supervisor.capture_window, abs(theta0) + CAPTURE_MARGIN)
    return {"rig": {"theta0_deg": math.degrees(theta0), "x0": SCENARIOS[f"s{scenario}"].x0[2]},
            "supervisor": {"capture_window": capture}}


def _merged(*layers: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for layer in layers:
        for section, values in layer.items():
            out.setdefault(section, {}).update(values)
    return out


def make_jobs(out: Path, duration: float, profiles: tuple[str, ...] = PROFILES,
              scenarios: tuple[int, ...] = SCENARIO_NUMBERS,
              overrides: dict[str, dict[str, Any]] | None = None) -> list[BusJob]:
    """Every run of the study: per profile and scenario, each controller then the
    ablation and the ESO row, from :func:`scenario_start` (then ``overrides``); logs in
    ``out`` as ``<profile>-s<k>-<controller>[-observer-off|-observer-eso].mcap``."""
    jobs: list[BusJob] = []
    tag = f"{os.getpid()}-{time.monotonic_ns()}"  # channels private to this study
    for profile in profiles:
        stem = Path(profile).stem
        for k in scenarios:
            start = _merged(scenario_start(profile, k), overrides or {})
            rows = [(name, "tanh") for name in NAMES] + [("doshftsm", o) for o in _LABELS]
            for name, observer in rows:
                suffix = f"-observer-{observer}" if observer in _LABELS else ""
                jobs.append(BusJob(
                    profile, k, name, observer, duration,
                    str(out / f"{stem}-s{k}-{name}{suffix}.mcap"),
                    f"paper-bus-{tag}-{len(jobs)}", start))
    return jobs


def current_peaks(run: Any) -> tuple[float | None, float | None]:
    """The run's peak |current|, A, over every logged cycle (ARMING's first push
    included: a drive's limit holds whenever it drives): ``(sent, measured)``, sent from
    ``/command.current``, measured from the DRIVE_STATUS frames of ``/can/rx`` (the drive
    reports every 10 ms, so it can miss a short peak); None where the log has none."""
    cur = run.col("/command")["current"]
    cur = cur[np.isfinite(cur)]
    sent = float(np.max(np.abs(cur))) if cur.size else None
    measured: float | None = None
    for _, m in run.col("/can/rx").rows:
        if m.get("arbitration_id") != DRIVE_STATUS_ID or m.get("is_extended_id"):
            continue
        try:
            f = decode_drive_status(bytes.fromhex(str(m.get("data", ""))))
        except ValueError:
            continue
        if f is not None and (measured is None or abs(f.current_mA) / 1000.0 > measured):
            measured = abs(f.current_mA) / 1000.0
    return sent, measured


def from_release(run: Any) -> dict[str, float] | None:
    """ISE/ITAE of x1 and x3 from the first non-zero current sent (the virtual operator
    lets go of the pole at the drive's first push, ``[rig] hold_until_driven``) to the end
    of the first RUNNING segment: the offline study's time origin, which RUNNING starts
    after (ARMING's ramp). None when the run never ran or never drove."""
    w = run.window
    cmd, meas = run.col("/command"), run.col("/measurement")
    pushed = np.nonzero(np.nan_to_num(cmd["current"]) != 0)[0]
    if w is None or not pushed.size:
        return None
    first = int(cmd.t_ns[pushed[0]])
    m = (meas.t_ns >= first) & replace(w, start_ns=first).mask(meas.t_ns)
    t, th, x = meas.t[m], meas["theta"][m], meas["x"][m]
    if t.size < 2:
        return None
    return {"t_s": float(t[0]), "ise_x1": metrics.ise(t, th), "ise_x3": metrics.ise(t, x),
            "itae_x1": metrics.itae(t, th), "itae_x3": metrics.itae(t, x)}


def analyse(log_path: str | Path, current_limit: float) -> dict[str, Any]:
    """A row's numbers from its run log (see :data:`COLUMNS`)."""
    from hil.report import load, summarize

    run = load(log_path)
    s = summarize(run)
    sent, measured = current_peaks(run)
    m, w = s["metrics"], s["window"]
    trips = s["estops"]
    # a trip first: one in ARMING is a trip, not merely a run that never ran
    status = "tripped" if trips else "never RUNNING" if w["start_s"] is None else "ok"
    return {
        "status": status,
        "final_state": s["final_state"],
        "states": [state for _, state, _ in run.states()],
        "trip": ({"reason": trips[0]["trip"], "detail": trips[0]["detail"],
                  "t_s": trips[0]["t_s"]} if trips else None),
        "running_start_s": w["start_s"], "running_end_s": w["end_s"],
        "running_s": m["running_s"], "ended_by": w["ended_by"],
        "ise_x1": m["ise_theta"], "ise_x3": m["ise_x"],
        "itae_x1": m["itae_theta"], "itae_x3": m["itae_x"],
        "peak_current_A": sent, "peak_current_measured_A": measured,
        "peak_current_running_A": m["peak_current_A"],
        "from_release": from_release(run),
        "current_limit_A": current_limit,
        "dob": s["dob_accuracy"],
        "notes": [n for n in s["notes"] if not n.startswith("lockstep clock")],
    }


def run_job(job: BusJob) -> dict[str, Any]:
    """Run one job through :func:`hil.app.build` and :func:`hil.app.run` and analyse its
    log; any failure is the row's ``status = "error"`` with the message, never raised."""
    from hil.app import build, run
    from hil.config import load_config

    row: dict[str, Any] = {"label": job.label, "job": asdict(job), "status": "error",
                           "error": None, "log": job.log_path, "wall_s": None}
    t0 = time.perf_counter()
    try:
        cfg = load_config(job.profile, job.config_overrides())
        row.update(current_limit_A=cfg.supervisor.current_limit,
                   start_deg=cfg.rig.theta0_deg, capture_window=cfg.supervisor.capture_window)
        session = build(cfg)
        # the file the log created: beside an existing one of the job's name, the run
        # log never overwrites, it writes <stem>-1.mcap (hil.runlog.files.create_exclusive)
        log_path = str(session.log.path) if session.log is not None else job.log_path
        row["log"] = log_path
        run(session)
        row.update(analyse(log_path, cfg.supervisor.current_limit))
    except Exception as exc:  # the study reports it and goes on with the other runs
        row["error"] = f"{type(exc).__name__}: {exc}"
        row["traceback"] = traceback.format_exc(limit=4)
    row["wall_s"] = time.perf_counter() - t0
    return row


def run_jobs(jobs: list[BusJob], workers: int = 2) -> list[dict[str, Any]]:
    """Every job's row, in the jobs' order; ``workers`` processes (1: in this process)."""
    if workers > 1 and len(jobs) > 1:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            return list(progress(pool.map(run_job, jobs), len(jobs), "bus runs"))
    return list(progress(map(run_job, jobs), len(jobs), "bus runs"))


def offline_study(settings: StudySettings, workers: int = 2) -> tuple[dict[str, Any], Any]:
    """The offline comparison: :func:`hil.paper.run_study` with ``settings`` (summaries by
    scenario and controller), the ablation (DOSHFTSM, observer off) and the ESO row under
    the same settings; also the raw results, for the offline figures."""
    results = run_study(settings, workers)
    summary = {s: {c: summarise(r) for c, r in rows.items()} for s, rows in results.items()}
    plant = CartPoleParams.paper()
    period = settings.control_period if settings.mode == "sampled" else settings.dt
    for scen in summary:
        for observer, label in _LABELS.items():
            ctrl = make_controller("doshftsm", plant, period, settings.velocity,
                                   observer=observer)
            r = simulate(ctrl, SCENARIOS[scen], mode=settings.mode, dt=settings.dt,
                         duration=settings.duration, control_period=settings.control_period)
            summary[scen][label] = summarise(r)
    return summary, results


def study(out: Path, duration: float = 10.0, workers: int = 2,
          profiles: tuple[str, ...] = PROFILES, scenarios: tuple[int, ...] = SCENARIO_NUMBERS,
          offline: StudySettings | None = None, figures: bool = True,
          overrides: dict[str, dict[str, Any]] | None = None) -> dict[str, Any]:
    """Run the study over the bus and offline; return the JSON-ready document.

    Args:
        out: the folder for the run logs and figures (created).
        duration: each run's length in s (the bus runs' clock, the offline runs' time).
        workers: processes for the runs.
        profiles, scenarios: which to run.
        offline: the offline comparison's settings (default: sampled at the bus period,
            TD rates); its duration is ``duration``.
        figures: write the offline figures and each profile's bus Figure 6 into ``out``.
        overrides: config overrides applied to every bus run (tests).
    """
    t0 = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    jobs = make_jobs(out, duration, profiles, scenarios, overrides)
    rows = run_jobs(jobs, workers)
    bus_wall = time.perf_counter() - t0
    base = offline if offline is not None else StudySettings(mode="sampled", velocity="td")
    off_settings = replace(base, duration=duration)
    off_summary, off_results = offline_study(off_settings, workers)
    doc_profiles: dict[str, Any] = {}
    for job, row in zip(jobs, rows, strict=True):
        p = doc_profiles.setdefault(job.profile, {"current_limit_A": row.get("current_limit_A"),
                                                  "scenarios": {}, "start": {}})
        p["scenarios"].setdefault(f"s{job.scenario}", {})[job.label] = row
        p["start"][f"s{job.scenario}"] = {
            "theta0_deg": row.get("start_deg"), "capture_window": row.get("capture_window"),
            "from": "scenario" if scenario_start(job.profile, job.scenario) else "profile"}
    written: list[str] = []
    if figures:
        written = _figures(doc_profiles, off_results, out, workers)
    return {
        "settings": {"duration_s": duration, "clock": "lockstep", "profiles": list(profiles),
                     "scenarios": [f"s{k}" for k in scenarios], "workers": workers,
                     "offline": {"mode": off_settings.mode, "velocity": off_settings.velocity,
                                 "dt_s": off_settings.dt,
                                 "control_period_s": off_settings.control_period}},
        "profiles": doc_profiles,
        "offline": off_summary,
        "paper_table2_s1": {k: dict(zip(("ise_x1", "ise_x3", "itae_x1", "itae_x3"), v,
                                        strict=True)) for k, v in PAPER_TABLE2.items()},
        "columns": COLUMNS,
        "figures": written,
        "bus_elapsed_s": bus_wall,
        "elapsed_s": time.perf_counter() - t0,
    }


def _figures(profiles: dict[str, Any], off_results: Any, out: Path, workers: int) -> list[str]:
    """The offline figures, then Figure 6 from each profile's DOSHFTSM scenario-1 bus run."""
    from hil.paper_figures import bus_dob_figure, write_figures
    from hil.report import load

    written = [str(p) for p in write_figures(off_results, out, workers)]
    for name, p in profiles.items():
        row = p["scenarios"].get("s1", {}).get(DOB_CONTROLLER)
        if row is None or row["status"] == "error" or not Path(row["log"]).is_file():
            continue
        path = out / f"fig06_s1_dob_bus-{Path(name).stem}.png"
        written.append(str(bus_dob_figure(load(row["log"]), row["dob"], name, path)))
    return written


# --- text output ---------------------------------------------------------------------


def _f(v: float | None, width: int = 8, spec: str = ".4f") -> str:
    if v is None or not math.isfinite(v):
        return f"{'—':>{width}}"
    return f"{v:{width}{spec}}"


def _dob_cell(row: dict[str, Any]) -> str:
    acc = row.get("dob")
    if not row["label"].startswith(DOB_CONTROLLER) or acc is None:
        return ""
    if not acc["available"]:
        return str(acc["reason"])
    w = acc["windows"]["settled"]
    ch = w["channels"]
    cut = "*" if w["clipped"] else ""
    return f"{_f(ch['n1']['ratio'], 6, '.3g')} {_f(ch['n2']['ratio'], 6, '.3g')}{cut}"


def _status_cell(row: dict[str, Any]) -> str:
    if row["status"] == "error":
        return f"ERROR {row['error']}"
    if row["trip"] is not None:
        t = row["trip"]
        return f"TRIP {t['reason']} at {t['t_s']:.3f} s: {t['detail']}"
    if row["status"] == "never RUNNING":
        return f"NEVER RUNNING ({' → '.join(row['states'])})"
    return f"{row['final_state']}, RUNNING {row['running_s']:.2f} s" if row["running_s"] else ""


def format_table(doc: dict[str, Any]) -> str:
    """Per profile and scenario: bus indices, offline and paper ones, current, DOB."""
    keys = ("ise_x1", "ise_x3", "itae_x1", "itae_x3")
    lines: list[str] = []
    for profile, p in doc["profiles"].items():
        for scen, rows in p["scenarios"].items():
            st = p["start"][scen]
            where = (f"start {_f(st['theta0_deg'], 0, '.1f')}° ({st['from']}'s; capture"
                     f" window {_f(st['capture_window'], 0, '.3g')} rad)")
            lines.append(f"Profile {profile}, scenario {scen[1:]}: lockstep over CAN,"
                         f" {doc['settings']['duration_s']:g} s, {where}; current limit"
                         f" {_f(p['current_limit_A'], 0, 'g')} A")
            head = (f"  {'controller':<13}{'ISE x1':>8} {'ISE x3':>8} {'ITAE x1':>8}"
                    f" {'ITAE x3':>8} | offline:{'ISE x1':>8} {'ISE x3':>8} {'ITAE x1':>8}"
                    f" {'ITAE x3':>8}")
            if scen == "s1":
                head += f" | paper:{'ISE x1':>7} {'ISE x3':>7} {'ITAE x1':>7} {'ITAE x3':>7}"
            lines.append(head + f" | {'peak|i| A':>9} {'meas.':>6} | {'DOB n1':>6} {'n2':>6}"
                         " | run")
            for label, row in rows.items():
                off = doc["offline"].get(scen, {}).get(label, {})
                line = (f"  {label:<13}" + " ".join(_f(row.get(k)) for k in keys)
                        + " |         " + " ".join(_f(off.get(k)) for k in keys))
                if scen == "s1":
                    pt = doc["paper_table2_s1"].get(label)
                    line += " |       " + " ".join(
                        _f(pt[k] if pt else None, 7) for k in keys)
                line += (f" | {_f(row.get('peak_current_A'), 9, '.3f')}"
                         f" {_f(row.get('peak_current_measured_A'), 6, '.3f')}"
                         f" | {_dob_cell(row):>13} | {_status_cell(row)}")
                lines.append(line)
                if off.get("diverged_at") is not None:
                    lines.append(f"  {'':<13}offline DIVERGED at t = {off['diverged_at']:.3f} s"
                                 " (its indices up to there)")
            lines.append("")
    lines.append("DOB: RMS(n̂ − n) / RMS(n) over RUNNING + 2..10 s (* cut at the end of"
                 " RUNNING); 0 is exact, 1 no better than n̂ = 0. peak|i|: sent (meas.:"
                 " measured by the drive, every 10 ms) over the whole run.")
    return "\n".join(lines)


def main(out: Path | None, as_json: bool, duration: float = 10.0, workers: int = 2,
         figures: bool = True, offline: StudySettings | None = None) -> dict[str, Any]:
    """``hil paper --over-bus``: run, print (table or JSON), return the document. Without
    ``out`` the run logs go to a temporary folder that is removed afterwards."""
    if out is not None:
        return _print(study(out, duration, workers, offline=offline, figures=figures),
                      as_json)
    with tempfile.TemporaryDirectory(prefix="hil-paper-bus-") as tmp:
        doc = study(Path(tmp), duration, workers, offline=offline, figures=False)
        doc["logs_kept"] = False
        return _print(doc, as_json)


def json_safe(obj: Any) -> Any:
    """``obj`` with every non-finite float (a diverged offline run's index) as None."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v) for v in obj]
    return obj


def _print(doc: dict[str, Any], as_json: bool) -> dict[str, Any]:
    if as_json:
        print(json.dumps(json_safe(doc), indent=2, ensure_ascii=False, allow_nan=False))
        return doc
    o = doc["settings"]["offline"]
    print(f"Paper study over the bus: lockstep HIL, profiles {', '.join(doc['profiles'])};"
          f" offline beside it: {o['mode']}, {o['control_period_s'] * 1e3:g} ms, velocities"
          f" {o['velocity']}\n")
    print(format_table(doc))
    if doc["figures"]:
        print(f"figures: {len(doc['figures'])} files beside the run logs")
    print(f"elapsed: {doc['elapsed_s']:.1f} s (bus runs {doc['bus_elapsed_s']:.1f} s)")
    return doc
