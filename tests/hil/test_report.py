"""``hil report``: figures and summary of real lockstep runs (numbers recomputed here from
the logged data with numpy), a SIGKILLed run and cut copies, foreign files, and the
comparison of two controllers."""

from __future__ import annotations

import io
import itertools
import json
import math
import os
import random
import re
import select
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Any

import matplotlib.image as mpimg
import numpy as np
import pytest

from hil import app, cli
from hil.config import load_config, profile_path
from hil.report import DEFINITIONS, Run, format_comparison, load, main, report_one, summarize
from hil.report_figures import COMPARE_FIGURES, RUN_FIGURES
from hil.runlog import RunAttachment, RunData, RunFileError, read_run

_channels = itertools.count()
ESTOP_HOST_ID = 0x010  # written out here, not imported: the test decodes frames itself
CART_LIMIT_REASON = 3


def _channel() -> str:
    return f"test-report-{os.getpid()}-{next(_channels)}"


def _profile(tmp: Path, name: str, **supervisor: float) -> Path:
    """The sim profile with some [supervisor] values replaced."""
    text = profile_path("sim").read_text()
    for k, v in supervisor.items():
        text, n = re.subn(rf"(?m)^{k} = .*$", f"{k} = {v}", text)
        assert n == 1, k
    p = tmp / f"{name}.toml"
    p.write_text(text)
    return p


def _sim(log: Path, profile: Path, *extra: str, duration: float = 4.0,
         expect: int = 0) -> Path:
    status = cli.main(["sim", "--lockstep", "--duration", str(duration), "--ignore-can-config",
                       "--channel", _channel(), "--profile", str(profile), "--log", str(log),
                       *extra])
    assert status == expect  # hil sim exits 1 after a trip
    assert not read_run(log).truncated
    return log


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Lockstep runs: doshftsm and hsm with a 2.5 A current limit (so that the current
    saturates while RUNNING), and a run that trips on the cart's soft limit."""
    tmp = tmp_path_factory.mktemp("runs")
    sat = _profile(tmp, "sat", current_limit=2.5)
    # (the quick stop made instant: the predictive limit would trip before x itself)
    trip = _profile(tmp, "trip", cart_soft_limit=0.3, brake_current=1e9, stop_latency=0.0)
    return {
        "doshftsm": _sim(tmp / "doshftsm.mcap", sat),
        "hsm": _sim(tmp / "hsm.mcap", sat, "--controller", "hsm"),
        "trip": _sim(tmp / "trip.mcap", trip, duration=2.0, expect=1),
    }


def _report(paths: list[Path], out: Path, as_json: bool = False) -> tuple[int, str, str]:
    so, se = io.StringIO(), io.StringIO()
    status = main(paths, out, as_json, stdout=so, stderr=se)
    return status, so.getvalue(), se.getvalue()


def _assert_png(path: Path) -> None:
    assert path.is_file() and path.stat().st_size > 0, path
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100, path
    rgb = img[..., :3]
    ink = np.any(rgb < 0.9, axis=-1).mean()  # share of pixels that are not (near) white
    q = (rgb * 255).astype(np.uint32)
    colours = len(np.unique((q[..., 0] << 16) | (q[..., 1] << 8) | q[..., 2]))
    # data are drawn in colour; axes, ticks, text and notes alone are grey or faint
    chroma = (rgb.max(axis=-1) - rgb.min(axis=-1) > 0.3).mean()
    assert ink > 0.02 and colours > 20 and chroma > 0.002, (path, ink, colours, chroma)


def test_the_blank_check_rejects_empty_axes(tmp_path: Path) -> None:
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 1)
    for ax in axes:
        ax.set_xlabel("t (s)")
        ax.set_ylabel("θ (rad)")
        ax.grid(True, alpha=0.3)
        ax.text(0.5, 0.5, "a note", transform=ax.transAxes,
                bbox={"boxstyle": "round", "fc": "lightyellow", "ec": "0.6"})
    fig.savefig(tmp_path / "empty.png", dpi=90)
    plt.close(fig)
    with pytest.raises(AssertionError):
        _assert_png(tmp_path / "empty.png")


# --- independent recomputation from the logged data -------------------------------------


def _window(data: RunData) -> tuple[int, int | None, bool]:
    """(start log time, end log time or None, end inclusive) of the first RUNNING segment."""
    changes = data.channels["/supervisor/state"]
    i = next(i for i, (_, m) in enumerate(changes) if m["state"] == "RUNNING")
    if i + 1 == len(changes):
        return changes[i][0], None, True
    t_next, nxt = changes[i + 1]
    return changes[i][0], t_next, nxt["cycle"] == -1


def _in(data: RunData, topic: str) -> tuple[np.ndarray, list[dict[str, Any]]]:
    start, end, inclusive = _window(data)
    rows = [(t, m) for t, m in data.channels[topic]
            if t >= start and (end is None or (t <= end if inclusive else t < end))]
    return np.array([t for t, _ in rows], dtype=np.int64), [m for _, m in rows]


def _col(msgs: list[dict[str, Any]], key: str) -> np.ndarray:
    return np.array([np.nan if m[key] is None else float(m[key]) for m in msgs])


def _nearest_rank(v: np.ndarray, q: float) -> float:
    return float(np.percentile(v, 100 * q, method="inverted_cdf"))


def _expected(data: RunData) -> dict[str, float]:
    """The metrics recomputed from the log: those of the RUNNING window as far as it has
    samples for them (a run that tripped in its first RUNNING cycles has one or none),
    and those of the whole run's timing."""
    out = _expected_timing(data)
    if not any(c["state"] == "RUNNING" for _, c in data.channels["/supervisor/state"]):
        return out
    t_ns, meas = _in(data, "/measurement")
    t = (t_ns - t_ns[0]) * 1e-9 if len(t_ns) else np.zeros(0)
    th, x = _col(meas, "theta"), _col(meas, "x")
    if t.size >= 2:
        out.update(running_s=float(t[-1]), ise_theta=float(np.trapezoid(th**2, t)),
                   itae_theta=float(np.trapezoid(t * np.abs(th), t)),
                   ise_x=float(np.trapezoid(x**2, t)),
                   itae_x=float(np.trapezoid(t * np.abs(x), t)))
    tc_ns, cmds = _in(data, "/command")
    if not cmds:
        return out
    tc = (tc_ns - tc_ns[0]) * 1e-9
    cur, force = _col(cmds, "current"), _col(cmds, "force")
    lim = _col(cmds, "current_limit")
    limited = np.array([m["limited"] for m in cmds], dtype=bool)
    sat = limited | ((lim > 0) & (np.abs(cur) >= lim - 0.0005))
    out.update(peak_current_A=float(np.max(np.abs(cur))),
               peak_force_N=float(np.max(np.abs(force))),
               saturation_cycles=int(sat.sum()), saturation_share=float(sat.sum() / sat.size),
               chattering_total_N=float(np.sum(np.abs(np.diff(force)))))
    if tc.size >= 2 and tc[-1] > 0:
        out.update(rms_current_A=math.sqrt(float(np.trapezoid(cur**2, tc)) / float(tc[-1])),
                   chattering_N_per_s=float(np.sum(np.abs(np.diff(force)))) / float(tc[-1]))
    return out


def _expected_timing(data: RunData) -> dict[str, float]:
    """The metrics of the whole run's /timing and /measurement (no RUNNING window)."""
    tim = [m for _, m in data.channels["/timing"]]
    jit = _col(tim, "jitter_us")
    return {
        "jitter_p50_us": _nearest_rank(jit, 0.5),
        "jitter_p99_us": _nearest_rank(jit, 0.99),
        "jitter_max_us": float(np.max(jit)),
        "read_p50_us": _nearest_rank(_col(tim, "read_us"), 0.5),
        "compute_p50_us": _nearest_rank(_col(tim, "compute_us"), 0.5),
        "write_p50_us": _nearest_rank(_col(tim, "write_us"), 0.5),
        "stale_cycles": sum(bool(m["stale"]) for _, m in data.channels["/measurement"]),
    }


def _assert_matches_log(summary: dict[str, Any], data: RunData) -> None:
    """The summary's metrics, recomputed from the log."""
    m = summary["metrics"]
    for k, v in _expected(data).items():
        assert m[k] == pytest.approx(v, rel=1e-9, abs=1e-12), k


# --- one run --------------------------------------------------------------------------


@pytest.mark.slow
def test_report_writes_every_figure_and_a_summary_that_matches_the_log(
        runs: dict[str, Path], tmp_path: Path) -> None:
    status, out, err = _report([runs["doshftsm"]], tmp_path / "rep")
    assert status == 0, err
    for name in RUN_FIGURES:
        _assert_png(tmp_path / "rep" / name)
    s = json.loads((tmp_path / "rep" / "summary.json").read_text())
    data = read_run(runs["doshftsm"])
    _assert_matches_log(s, data)
    m = s["metrics"]
    assert s["truncated"] is False and s["end"] == "close"
    assert s["controller"] == "doshftsm" and s["clock"] == "lockstep"
    assert 0 < m["saturation_share"] < 0.5  # the 2.5 A limit bites early in RUNNING
    assert m["peak_current_A"] == pytest.approx(2.5)
    assert s["window"]["ended_by"] == "STOPPED" and s["window"]["segments"] == 1
    assert s["window"]["samples"] == len(_in(data, "/measurement")[1])
    assert m["estops"] == 0 and s["estops"] == [] and s["estop_frames"] == []
    # lockstep: the loop's own statistics agree, and jitter is zero by construction
    stats = data.metadata["stats"]
    assert m["jitter_p99_us"] == 0.0 == float(stats["jitter_p99_us"])
    assert m["overruns"] == int(stats["overruns"]) and s["overruns_source"] == "stats"
    assert s["link"]["good"] == int(stats["link.good"])
    assert s["link"]["ENCODER.good"] == int(stats["link.ENCODER.good"])
    assert s["loop_stats"]["cycles"] == s["cycles"] == len(data.channels["/timing"])
    assert s["limits"] == {"theta_balance": 1.2, "cart_soft_limit": 3.0,
                           "capture_window": 0.62, "source": "effective-config.json"}
    assert set(m) == set(DEFINITIONS)
    # the table says which window the metrics use
    assert "RUNNING" in out and "τ from its start" in out and "truncated" in out
    assert f"{m['ise_theta']:.6g}" in out


@pytest.mark.slow
def test_json_flag_prints_the_summary(runs: dict[str, Path], tmp_path: Path) -> None:
    status, out, _ = _report([runs["doshftsm"]], tmp_path / "rep", as_json=True)
    assert status == 0
    assert json.loads(out) == json.loads((tmp_path / "rep" / "summary.json").read_text())


@pytest.mark.slow
def test_estop_trip_and_frames_are_reported(runs: dict[str, Path], tmp_path: Path) -> None:
    status, out, err = _report([runs["trip"]], tmp_path / "rep")
    assert status == 0, err
    _assert_png(tmp_path / "rep" / "supervisor.png")
    s = json.loads((tmp_path / "rep" / "summary.json").read_text())
    data = read_run(runs["trip"])
    _assert_matches_log(s, data)
    assert s["final_state"] == "ESTOP" and s["window"]["ended_by"] == "ESTOP"
    (trip,) = s["estops"]
    assert trip["trip"] == "CART_LIMIT" and "0.3" in trip["detail"]
    # the ESTOP_HOST frames on /can/tx, decoded here by hand (REASON = byte 2)
    t0 = data.channels["/timing"][0][0]
    host = [(t, bytes.fromhex(m["data"])) for t, m in data.channels["/can/tx"]
            if m["arbitration_id"] == ESTOP_HOST_ID]
    assert host and all(d[2] == CART_LIMIT_REASON for _, d in host)
    (frames,) = [f for f in s["estop_frames"] if f["frame"] == "ESTOP_HOST"]
    assert frames["direction"] == "tx" and frames["reason"] == "CART_LIMIT"
    assert frames["count"] == len(host) and frames["bad_crc"] == 0
    assert frames["first_s"] == pytest.approx((host[0][0] - t0) * 1e-9)
    # CART_LIMIT is an SS1 trip: the first ESTOP_HOST goes when the drive has braked the
    # cart to rest (an STO trip sends it in the tripping cycle)
    over = [t for t, m in data.channels["/supervisor/log"]
            if m["message"].startswith("SS1 braking over")]
    assert len(over) == 1 and frames["first_s"] == pytest.approx((over[0] - t0) * 1e-9)
    assert trip["t_s"] < frames["first_s"] < trip["t_s"] + 0.2
    assert "CART_LIMIT" in out and "ESTOP_HOST" in out


@pytest.mark.slow
def test_a_button_estop_and_an_operator_reset_are_reported(tmp_path: Path) -> None:
    log = tmp_path / "button.mcap"
    cfg = load_config("sim", {"run": {"clock": "lockstep", "duration": 2.0},
                              "bus": {"channel": _channel(), "ignore_config": True},
                              "log": {"path": str(log)}})
    s = app.build(cfg)
    assert s.rig is not None
    rig = s.rig
    actions = [(1.2, rig.button.press), (1.4, rig.button.release),
               (1.5, lambda: s.bridge.command("reset"))]

    def hook(st: dict[str, Any]) -> None:
        while actions and st["t"] >= actions[0][0] - 1e-9:
            actions.pop(0)[1]()

    s.bridge.run(duration=2.0, on_status=hook, status_every=1)
    s.close(s.bridge.stats)
    status, out, err = _report([log], tmp_path / "rep")
    assert status == 0, err
    rep = json.loads((tmp_path / "rep" / "summary.json").read_text())
    data = read_run(log)
    _assert_matches_log(rep, data)
    assert rep["window"]["ended_by"] == "ESTOP"
    assert [e["trip"] for e in rep["estops"]] == ["ESTOP_FRAME"]
    button = [f for f in rep["estop_frames"] if f["frame"] == "ESTOP_BUTTON"]
    assert button and all(f["direction"] == "rx" and f["reason"] == "BUTTON" for f in button)
    assert sum(f["count"] for f in button) == sum(
        1 for _, m in data.channels["/can/rx"] if m["arbitration_id"] == 0x011)
    assert 1.2 <= button[0]["first_s"] <= 1.21
    assert any(m["message"] == "operator: reset" for m in data.messages("/supervisor/log"))
    _assert_png(tmp_path / "rep" / "supervisor.png")
    assert "ESTOP_BUTTON rx" in out


# --- truncated files ------------------------------------------------------------------

KILLED_RUN = textwrap.dedent("""
    import sys
    from hil import app
    from hil.config import load_config

    cfg = load_config("sim", {"run": {"duration": 0.0, "clock": sys.argv[3]},
                              "bus": {"channel": sys.argv[1], "ignore_config": True},
                              "log": {"path": sys.argv[2]}})
    s = app.build(cfg)
    print("writer", s.log.writer_pid, flush=True)
    app.run(s, on_status=lambda st: print("t", st["t"], st["state"], flush=True))
""")


def _has_running(log: Path) -> bool:
    """The live file's flushed part has a RUNNING state change and 0.5 s of records after
    it (enough for the figures to show the swing-up; a writer lagging under load has
    flushed less when the RUNNING change first appears)."""
    try:
        data = read_run(log)
    except Exception:  # not even the header and the first chunk yet
        return False
    changes = data.channels.get("/supervisor/state", [])
    running = [t for t, m in changes if m["state"] == "RUNNING"]
    timing = data.channels.get("/timing", [])
    return bool(running) and bool(timing) and timing[-1][0] > running[0] + 500_000_000


def _has_a_second(log: Path) -> bool:
    """The live file's flushed part holds 1 s of cycles, in whatever states."""
    try:
        timing = read_run(log).channels.get("/timing", [])
    except Exception:  # not even the header and the first chunk yet
        return False
    return bool(timing) and timing[-1][0] - timing[0][0] > 1_000_000_000


def _kill_mid_run(tmp_path: Path, clock: str) -> Path:
    """``hil sim`` (``clock``: lockstep or realtime) with its log, SIGKILLed with its
    writer process: a file without a footer. In lockstep once the file holds the RUNNING
    segment; in real time once it holds 1 s (beside CPU hogs the run may trip before it
    balances, and then never shows RUNNING)."""
    script = tmp_path / "killed_run.py"
    script.write_text(KILLED_RUN)
    log = tmp_path / "killed.mcap"
    proc = subprocess.Popen([sys.executable, str(script), _channel(), str(log), clock],
                            stdout=subprocess.PIPE, text=True)
    writer: int | None = None
    give_up = time.monotonic() + 120.0  # only against a hang; nothing is timed
    try:
        assert proc.stdout is not None
        while True:
            ready, _, _ = select.select([proc.stdout], [], [], 1.0)
            assert time.monotonic() < give_up, "the run never reached t >= 1.5 s"
            if not ready:
                continue
            line = proc.stdout.readline()
            assert line, f"the run ended early (status {proc.poll()})"
            w = line.split()
            if w[0] == "writer":
                writer = int(w[1])
            elif w[0] == "t" and float(w[1]) >= 1.5:
                break
        assert writer is not None
        # The writer runs under SCHED_IDLE: with the loop spinning on one core and another
        # process busy on the other it may lag by seconds. Kill once the file holds what
        # the report is about, however long that takes.
        enough = _has_running if clock == "lockstep" else _has_a_second
        while not enough(log):
            assert time.monotonic() < give_up, f"the file never showed enough ({enough})"
            time.sleep(0.1)
        os.kill(writer, signal.SIGKILL)  # first the writer, so nobody finishes the file
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return log


def _assert_reported_as_truncated(log: Path, out_dir: Path) -> tuple[dict[str, Any], RunData]:
    """``hil report`` of a SIGKILLed run's file: it says truncated, and its numbers are
    the file's."""
    data = read_run(log)
    assert data.truncated and "stats" not in data.metadata
    status, out, err = _report([log], out_dir)
    assert status == 0, err
    assert "truncated" in out and "YES" in out
    s = json.loads((out_dir / "summary.json").read_text())
    assert s["truncated"] is True and s["end"] == "truncated"
    assert any("TRUNCATED" in n for n in s["notes"])
    assert s["link"] is None and s["overruns_source"] == "timing"
    if s["final_state"] == "RUNNING":
        assert s["window"]["ended_by"] == "end of data"
    _assert_matches_log(s, data)
    tim = [m for _, m in data.channels["/timing"]]
    assert s["metrics"]["overruns"] == sum(bool(m["overrun"]) for m in tim)
    status, out, _ = _report([log], out_dir.with_name(out_dir.name + "-json"), as_json=True)
    assert status == 0 and json.loads(out)["truncated"] is True
    return s, data


@pytest.mark.slow
def test_a_sigkilled_run_is_reported_as_truncated(tmp_path: Path) -> None:
    # (lockstep: killed while RUNNING, always; in real time beside CPU hogs the run may
    # have tripped first, and its RUNNING window is then too short to colour a figure)
    log = _kill_mid_run(tmp_path, "lockstep")
    s, _ = _assert_reported_as_truncated(log, tmp_path / "rep")
    assert s["final_state"] == "RUNNING"
    for name in RUN_FIGURES:
        _assert_png(tmp_path / "rep" / name)


@pytest.mark.slow
@pytest.mark.realtime
def test_a_sigkilled_real_time_run_is_reported_as_truncated(tmp_path: Path) -> None:
    log = _kill_mid_run(tmp_path, "realtime")
    s, data = _assert_reported_as_truncated(log, tmp_path / "rep")  # real jitter numbers
    assert s["metrics"]["jitter_max_us"] > 0.0
    assert s["cycles"] == len(data.channels["/timing"]) > 0
    for name in RUN_FIGURES:  # drawn (in colour only as far as the run balanced: above)
        path = tmp_path / "rep" / name
        assert path.is_file() and mpimg.imread(path).shape[0] > 100, path


@pytest.mark.slow
def test_a_copy_cut_in_its_data_is_reported_up_to_its_last_chunk(
        runs: dict[str, Path], tmp_path: Path) -> None:
    whole = runs["doshftsm"].read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(whole[: int(0.6 * len(whole))])
    data = read_run(cut)
    assert data.truncated
    full_cycles = len(read_run(runs["doshftsm"]).channels["/timing"])
    assert 0 < len(data.channels["/timing"]) < full_cycles
    status, out, err = _report([cut], tmp_path / "rep")
    assert status == 0, err
    s = json.loads((tmp_path / "rep" / "summary.json").read_text())
    assert s["truncated"] is True and s["cycles"] == len(data.channels["/timing"])
    assert "YES" in out
    _assert_matches_log(s, data)
    for name in RUN_FIGURES:
        _assert_png(tmp_path / "rep" / name)


@pytest.mark.slow
def test_a_copy_cut_before_any_data_is_a_clear_error(runs: dict[str, Path],
                                                       tmp_path: Path) -> None:
    cut = tmp_path / "stub.mcap"
    cut.write_bytes(runs["doshftsm"].read_bytes()[:200])
    status, _, err = _report([cut], tmp_path / "rep")
    assert status == 2
    assert str(cut) in err and "nothing to report" in err


# --- foreign files --------------------------------------------------------------------


def _mcap_without_our_channels(path: Path) -> None:
    from mcap.writer import Writer

    with path.open("wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("other.Pose", "jsonschema", b'{"type":"object"}')
        cid = w.register_channel("/pose", "json", sid)
        for i in range(10):
            w.add_message(cid, log_time=i, publish_time=i, data=b'{"x": 1.0}')
        w.finish()


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["png", "random", "empty", "mcap-magic-then-junk",
                                  "foreign-mcap", "missing", "directory"])
def test_foreign_files_are_a_clear_error_with_status_2(runs: dict[str, Path], tmp_path: Path,
                                                        kind: str) -> None:
    p = tmp_path / f"{kind}.mcap"
    if kind == "png":
        status, _, _ = _report([runs["doshftsm"]], tmp_path / "rep")
        assert status == 0
        shutil.copy(tmp_path / "rep" / "theta_x.png", p)
        why = "not an MCAP file"
    elif kind == "random":
        p.write_bytes(random.Random(7).randbytes(50_000))
        why = "not an MCAP file"
    elif kind == "empty":
        p.write_bytes(b"")
        why = "empty"
    elif kind == "mcap-magic-then-junk":
        p.write_bytes(b"\x89MCAP0\r\n" + random.Random(8).randbytes(5_000))
        why = "nothing to report"
    elif kind == "foreign-mcap":
        _mcap_without_our_channels(p)
        why = "not a pendulum-hil run log"
    elif kind == "missing":
        why = "no such file"
    else:
        p.mkdir()
        why = "cannot read it"
    status, out, err = _report([p], tmp_path / "out")
    assert status == 2
    assert out == ""
    assert err.startswith("hil report: error: ") and str(p) in err and why in err
    assert "Traceback" not in err
    if kind not in ("missing", "directory"):
        with pytest.raises(RunFileError, match=re.escape(str(p))):
            load(p)


@pytest.mark.slow
def test_one_or_two_files_only(runs: dict[str, Path], tmp_path: Path) -> None:
    status, _, err = _report([], tmp_path / "o")
    assert status == 2 and "one run log, or two" in err
    status, _, err = _report([runs["doshftsm"]] * 3, tmp_path / "o")
    assert status == 2 and "got 3" in err


@pytest.mark.slow
def test_a_bad_second_file_fails_the_comparison(runs: dict[str, Path], tmp_path: Path) -> None:
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not mcap at all")
    status, _, err = _report([runs["doshftsm"], junk], tmp_path / "o")
    assert status == 2 and str(junk) in err


# --- limits from the attached config, and a run that never ran -----------------------


@pytest.mark.slow
def test_limits_come_from_the_effective_config_then_the_toml(runs: dict[str, Path]) -> None:
    data = read_run(runs["trip"])
    assert Run(data).limits()[0]["cart_soft_limit"] == 0.3
    # the effective configuration wins over the file (it has the overrides)
    eff = json.loads(data.attachments["effective-config.json"].text)
    eff["supervisor"]["cart_soft_limit"] = 0.25
    data.attachments["effective-config.json"] = RunAttachment(
        "effective-config.json", "application/json", json.dumps(eff).encode(), 0, 0)
    limits, _, source = Run(data).limits()
    assert limits["cart_soft_limit"] == 0.25 and source == "effective-config.json"
    # without it, the [supervisor] section of the attached TOML file
    del data.attachments["effective-config.json"]
    s = summarize(Run(data))
    assert s["limits"] == {"theta_balance": 1.2, "cart_soft_limit": 0.3,
                           "capture_window": 0.62, "source": "trip.toml"}
    data.attachments = {"partial.toml": RunAttachment(
        "partial.toml", "application/toml", b"[supervisor]\ntheta_balance = 0.3\n", 0, 0)}
    s = summarize(Run(data))
    assert s["limits"]["theta_balance"] == 0.3 and s["limits"]["cart_soft_limit"] is None
    assert any("lacks cart_soft_limit, capture_window" in n for n in s["notes"])
    # and without any config: no lines, and a note (in the figure too)
    data.attachments = {}
    s = summarize(Run(data))
    assert s["limits"] == {"theta_balance": None, "cart_soft_limit": None,
                           "capture_window": None, "source": None}
    assert any("no config attached" in n for n in s["notes"])


@pytest.mark.slow
def test_a_run_that_never_ran_still_gets_its_figures(runs: dict[str, Path],
                                                      tmp_path: Path) -> None:
    data = read_run(runs["doshftsm"])
    t_arm = next(t for t, m in data.channels["/supervisor/state"] if m["state"] == "ARMING")
    for topic in list(data.channels):
        data.channels[topic] = [(t, m) for t, m in data.channels[topic] if t < t_arm]
    data.channels.pop("/controller", None)
    s, paths = report_one(Run(data), tmp_path / "rep")
    assert s["metrics"]["ise_theta"] is None and s["window"]["start_s"] is None
    assert any("never reached RUNNING" in n for n in s["notes"])
    for p in paths:
        if p.name in ("sliding.png", "dob.png", "phase.png"):  # a note says: nothing to draw
            assert mpimg.imread(p).ndim == 3
        elif p.suffix == ".png":
            _assert_png(p)


# --- comparison -----------------------------------------------------------------------


@pytest.mark.slow
def test_comparison_overlays_and_deltas_equal_b_minus_a(runs: dict[str, Path],
                                                        tmp_path: Path) -> None:
    a, b = runs["doshftsm"], runs["hsm"]
    status, out, err = _report([a, b], tmp_path / "cmp", as_json=True)
    assert status == 0, err
    for name in COMPARE_FIGURES:
        _assert_png(tmp_path / "cmp" / name)
    for sub in ("a", "b"):
        for name in RUN_FIGURES:
            _assert_png(tmp_path / "cmp" / sub / name)
    c = json.loads((tmp_path / "cmp" / "comparison.json").read_text())
    assert json.loads(out) == c
    # the single summaries, as `hil report A.mcap` writes them (same function, no figures)
    sa = json.loads(json.dumps(summarize(load(a))))
    sb = json.loads(json.dumps(summarize(load(b))))
    assert sa["controller"] == "doshftsm" and sb["controller"] == "hsm"
    assert c["a"] == sa == json.loads((tmp_path / "cmp" / "a" / "summary.json").read_text())
    assert c["b"] == sb == json.loads((tmp_path / "cmp" / "b" / "summary.json").read_text())
    na = dict(sa["metrics"], **{f"link.{k}": v for k, v in sa["link"].items()})
    nb = dict(sb["metrics"], **{f"link.{k}": v for k, v in sb["link"].items()})
    assert set(c["delta"]) == set(na) == set(nb)
    for k, d in c["delta"].items():
        # lockstep runs have no wall-clock timing to compare
        if na[k] is None or nb[k] is None or k.startswith(("jitter", "period")):
            assert d is None and c["ratio"][k] is None, k
            continue
        assert d == nb[k] - na[k], k
        assert c["ratio"][k] == (None if na[k] == 0 else nb[k] / na[k]), k
    # the controllers really differ on the same profile
    assert c["delta"]["ise_theta"] != 0
    table = format_comparison(c)
    assert "B − A" in table and f"{c['delta']['ise_theta']:.6g}" in table


@pytest.mark.slow
def test_a_comparison_says_when_the_running_windows_differ(runs: dict[str, Path]) -> None:
    from hil.report import compare

    c = compare(summarize(load(runs["doshftsm"])), summarize(load(runs["trip"])))
    assert any("RUNNING windows differ" in n and "ESTOP" in n for n in c["notes"]), c["notes"]
    assert "note: the RUNNING windows differ" in format_comparison(c)
    same = compare(summarize(load(runs["doshftsm"])), summarize(load(runs["hsm"])))
    assert not any("RUNNING windows" in n for n in same["notes"]), same["notes"]


@pytest.mark.slow
def test_python_m_hil_report_runs(runs: dict[str, Path], tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "hil.report", str(runs["trip"]), "--out",
                           str(tmp_path / "rep"), "--json"], capture_output=True, text=True,
                          check=False)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["estops"][0]["trip"] == "CART_LIMIT"
    proc = subprocess.run([sys.executable, "-m", "hil.report", str(tmp_path / "nope.mcap")],
                          capture_output=True, text=True, check=False)
    assert proc.returncode == 2 and "no such file" in proc.stderr


@pytest.mark.slow
def test_a_link_error_trip_is_named_and_its_problems_counted_once(tmp_path: Path) -> None:
    from hil.report import format_summary

    faults = tmp_path / "dup.toml"  # every ENCODER twice from 1 s: the copies are refused
    faults.write_text('[[fault]]\nfault = "duplicate"\nmessage = "ENCODER"\nstart_s = 1.0\n')
    log = tmp_path / "e2e.mcap"
    s = app.build(load_config("sim", {
        "run": {"clock": "lockstep", "duration": 2.0},
        "bus": {"channel": _channel(), "ignore_config": True},
        "log": {"path": str(log)}, "rig": {"faults": str(faults)}}))
    stats = app.run(s)
    assert stats.trip == "E2E_ERRORS"
    summary = summarize(load(log))
    assert [e["trip"] for e in summary["estops"]] == ["E2E_ERRORS"]  # a digit in the name
    text = format_summary(summary)
    problems = int(re.search(r"link health +good \d+, problems (\d+)", text)[1])  # type: ignore[index]
    assert problems == stats.link["rejected"] + stats.link["tx_failed"] > 0
    assert "ignored" not in text.split("link health")[1].split("\n")[0]
