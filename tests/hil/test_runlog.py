"""Run log: round trip, schemas, foxglove.Log, attachments, metadata, queue policy, close."""

from __future__ import annotations

import contextlib
import datetime as dt
import json
import logging
import math
import os
import re
import resource
import signal
import sys
import threading
import time
from enum import Enum
from pathlib import Path
from typing import Any

import can
import pytest
from mcap.reader import SeekingReader
from mcap.writer import Writer

from controller.contract import Command
from hil.runlog import (
    RunFileError,
    RunLog,
    RunLogError,
    RunLogHandler,
    RunStats,
    default_run_path,
    read_run,
    unique_path,
)
from hil.runlog.channels import CHANNELS, Kind, LogLevel, channel_table, foxglove_level

# --- a minimal structural JSON-schema check (jsonschema is not a dependency) -------------
# It covers the subset the run log uses: one ``type`` name, ``const``, ``oneOf`` of consts,
# ``properties``, ``required``, ``minimum``/``maximum``, ``pattern``. A value may be null
# only where its schema says so: a ``number`` whose description has NULL_NUMBER (the run
# log's convention for NaN/inf, since Foxglove's parser takes one type name per field,
# not ``["number", "null"]``). Nothing else may be null.

NULL_NUMBER = "null = not a finite number"

_TYPES: dict[str, tuple[type, ...]] = {
    "object": (dict,),
    "string": (str,),
    "boolean": (bool,),
    "integer": (int,),
    "number": (int, float),
}


def check_schema(schema: dict[str, Any], path: str = "$") -> None:
    """Assert that a schema is well formed and within what Foxglove's parser accepts."""
    assert isinstance(schema, dict), path
    if "oneOf" in schema:
        alts = schema["oneOf"]
        assert isinstance(alts, list) and alts, path
        for a in alts:
            assert isinstance(a.get("const"), int) and isinstance(a.get("title"), str), path
        return
    t = schema.get("type")
    assert isinstance(t, str) and t in _TYPES, f"{path}: type {t!r} (Foxglove needs one name)"
    assert "contentEncoding" not in schema, f"{path}: Foxglove accepts only base64"
    if t == "object":
        props = schema.get("properties")
        assert isinstance(props, dict) and props, f"{path}: object without properties"
        req = schema.get("required", [])
        assert isinstance(req, list) and set(req) <= set(props), f"{path}: required ⊄ props"
        for name, sub in props.items():
            check_schema(sub, f"{path}.{name}")
    if "pattern" in schema:
        re.compile(schema["pattern"])


def validate(schema: dict[str, Any], value: Any, path: str = "$") -> None:
    """Assert that ``value`` conforms to ``schema`` (the subset described above)."""
    if "const" in schema:
        assert value == schema["const"], f"{path}: {value!r} != const {schema['const']!r}"
    if "oneOf" in schema:
        matches = [a for a in schema["oneOf"] if a.get("const") == value]
        assert len(matches) == 1, f"{path}: {value!r} matches {len(matches)} of oneOf"
        return
    t = schema["type"]
    if value is None:
        assert t == "number" and NULL_NUMBER in schema.get("description", ""), (
            f"{path}: null where the schema allows none ({schema})")
        return
    ok = isinstance(value, _TYPES[t]) and not (t != "boolean" and isinstance(value, bool))
    assert ok, f"{path}: {value!r} is not {t}"
    if t == "object":
        for name in schema.get("required", []):
            assert name in value, f"{path}: missing required {name!r}"
        for name, sub in schema["properties"].items():
            if name in value:
                validate(sub, value[name], f"{path}.{name}")
        extra = set(value) - set(schema["properties"])
        assert not extra, f"{path}: keys not in the schema: {sorted(extra)}"
    if "minimum" in schema:
        assert value >= schema["minimum"], path
    if "maximum" in schema:
        assert value <= schema["maximum"], path
    if "pattern" in schema:
        assert re.fullmatch(schema["pattern"], value), f"{path}: {value!r} !~ pattern"


# --- sample records ---------------------------------------------------------------------

NAN, INF = math.nan, math.inf


class State(Enum):
    CHECKING = 1
    RUNNING = 2


CMD = Command(1.5, NAN, -0.25, INF, -INF, 0.125, 1.0, -0.5, 0.2, 0.001, -0.002,
              0.6, -0.7, 12.5, True)
CMD_JSON = {
    "u": 1.5, "s1": None, "s2": -0.25, "S_sosl1": None, "S_sosl2": None, "S": 0.125,
    "u_eq1": 1.0, "u_eq2": -0.5, "u_sw": 0.2, "n1_hat": 0.001, "n2_hat": -0.002,
    "x2": 0.6, "x4": -0.7, "denom": 12.5, "singular": True,
}
FRAME = can.Message(timestamp=12.25, arbitration_id=0x181, is_extended_id=False,
                    data=b"\x01\xab\x00\xff")
FRAME_JSON = {"timestamp": 12.25, "arbitration_id": 0x181, "is_extended_id": False, "dlc": 4,
              "data": "01ab00ff", "is_error_frame": False, "is_remote_frame": False}

# (topic, record, expected JSON without TIME fields); one or more per channel.
SAMPLES: list[tuple[str, Any, dict[str, Any]]] = [
    ("/can/rx", FRAME, {**FRAME_JSON, "direction": "rx"}),
    ("/can/tx", (0.5, 0x201, True, 2, bytearray(b"\x10\x20"), False, False),
     {"timestamp": 0.5, "arbitration_id": 0x201, "is_extended_id": True, "dlc": 2,
      "data": "1020", "is_error_frame": False, "is_remote_frame": False, "direction": "tx"}),
    ("/measurement", (0.01, NAN, -0.2, NAN, 1234, -56, 0, 7, 42, True, False, 0.5, -0.25),
     {"theta": 0.01, "theta_dot": None, "x": -0.2, "x_dot": None, "angle_counts": 1234,
      "cart_counts": -56, "status": 0, "counter": 7, "cycle": 42, "e2e_ok": True,
      "stale": False, "theta_dot_model": 0.5, "x_dot_model": -0.25}),
    ("/controller", CMD, CMD_JSON),
    ("/command", {"force_cmd": 30.0, "force": 20.0, "current_cmd": 3.0, "current": 2.0,
                  "limited": True, "force_limit": 20.0, "current_limit": 2.0},
     {"force_cmd": 30.0, "force": 20.0, "current_cmd": 3.0, "current": 2.0, "limited": True,
      "force_limit": 20.0, "current_limit": 2.0}),
    ("/supervisor/state", (State.RUNNING, State.CHECKING, "armed", 1000),
     {"state": "RUNNING", "previous": "CHECKING", "reason": "armed", "cycle": 1000}),
    ("/supervisor/log", (logging.WARNING, "θ limit near: 0.3 rad", "supervisor", "sup.py", 12),
     {"level": 3, "message": "θ limit near: 0.3 rad", "name": "supervisor", "file": "sup.py",
      "line": 12}),
    ("/timing", (5, 1000.5, 12.0, 40.0, 35.5, 20.0, False, 0),
     {"cycle": 5, "period_us": 1000.5, "jitter_us": 12.0, "read_us": 40.0, "compute_us": 35.5,
      "write_us": 20.0, "overrun": False, "missed": 0}),
    ("/truth/state", (0.011, 0.5, -0.19, 0.02, 3.5),
     {"theta": 0.011, "theta_dot": 0.5, "x": -0.19, "x_dot": 0.02, "force": 3.5}),
    ("/truth/disturbance", (0.1, NAN),
     {"n1": 0.1, "n2": None}),
]


def write_samples(log: RunLog, t0: int = 1_000_000) -> list[tuple[str, int, dict[str, Any]]]:
    """Put every sample three times at distinct times; return what should come back."""
    expected = []
    for rep in range(3):
        for i, (topic, rec, exp) in enumerate(SAMPLES):
            t = t0 + rep * 1_000_000 + i
            log.put(topic, t, rec)
            expected.append((topic, log.epoch_ns(t), exp))
    return expected


# --- channel table and schemas ----------------------------------------------------------


def test_every_channel_has_a_sample_and_a_wellformed_schema() -> None:
    assert {s.topic for s in CHANNELS} == {t for t, _, _ in SAMPLES}
    for spec in CHANNELS:
        schema = json.loads(spec.schema_bytes())
        check_schema(schema)
        assert schema["title"] == spec.schema_name
        assert schema["required"] == list(schema["properties"])


def test_controller_channel_is_the_command_contract() -> None:
    spec = channel_table()["/controller"]
    assert spec.record_fields == Command._fields
    kinds = {f.name: f.kind for f in spec.fields}
    assert kinds["singular"] is Kind.BOOLEAN
    assert all(k is Kind.NUMBER for n, k in kinds.items() if n != "singular")


def test_duplicate_topics_are_refused() -> None:
    with pytest.raises(ValueError, match="declared twice"):
        channel_table(CHANNELS + CHANNELS[:1])


def test_foxglove_log_schema_shape() -> None:
    spec = channel_table()["/supervisor/log"]
    s = spec.json_schema()
    assert s["title"] == "foxglove.Log" and s["type"] == "object"
    assert list(s["properties"]) == ["timestamp", "level", "message", "name", "file", "line"]
    assert set(s["required"]) == {"timestamp", "level", "message", "name", "file", "line"}
    ts = s["properties"]["timestamp"]
    assert ts["type"] == "object"
    assert ts["properties"]["sec"]["type"] == "integer"
    assert ts["properties"]["nsec"] == {"type": "integer", "minimum": 0, "maximum": 999_999_999}
    level = s["properties"]["level"]
    assert [(a["title"], a["const"]) for a in level["oneOf"]] == [
        ("UNKNOWN", 0), ("DEBUG", 1), ("INFO", 2), ("WARNING", 3), ("ERROR", 4), ("FATAL", 5)]
    for k in ("message", "name", "file"):
        assert s["properties"][k]["type"] == "string"
    assert s["properties"]["line"]["type"] == "integer"
    assert spec.record_fields == ("level", "message", "name", "file", "line")


@pytest.mark.parametrize(("given", "level"), [
    (logging.DEBUG, 1), (logging.INFO, 2), (logging.WARNING, 3), (logging.ERROR, 4),
    (logging.CRITICAL, 5), (5, 5), (0, 0), (LogLevel.ERROR, 4), (15, 2), (45, 5), (6, 1),
    ("warning", 3), ("WARN", 3), ("critical", 5), ("Fatal", 5), ("bogus", 0),
])
def test_log_level_mapping(given: object, level: int) -> None:
    assert foxglove_level(given) == level


def test_log_level_rejects_non_levels() -> None:
    for bad in (None, 2.0, True):
        with pytest.raises(TypeError):
            foxglove_level(bad)


# --- round trip -------------------------------------------------------------------------


def test_round_trip_every_channel(tmp_path: Path) -> None:
    with RunLog(tmp_path / "rt.mcap") as log:
        expected = write_samples(log)
    run = read_run(log.path)
    assert run.truncated is False
    got: dict[str, list[tuple[int, dict[str, Any]]]] = run.channels
    for spec in CHANNELS:
        want = [(t, e) for topic, t, e in expected if topic == spec.topic]
        have = got[spec.topic]
        assert len(have) == len(want), spec.topic
        for (t_have, m), (t_want, e) in zip(have, want, strict=True):
            assert t_have == t_want
            validate(run.schemas[spec.topic], m, spec.topic)
            assert run.schema_names[spec.topic] == spec.schema_name
            stamp = m.pop("timestamp") if spec.time_fields else None
            assert m == e, spec.topic
            if stamp is not None:  # foxglove.Log: the stamp is the log time
                assert stamp == {"sec": t_want // 10**9, "nsec": t_want % 10**9}


def test_log_time_is_loop_time_plus_offset(tmp_path: Path) -> None:
    ticks = iter(range(0, 10**12, 10**6))
    log = RunLog(tmp_path / "lockstep.mcap", now_ns=lambda: next(ticks),
                 epoch_offset_ns=1_700_000_000 * 10**9)
    log.put("/timing", 3 * 10**6, (3, 1000.0, 0.0, 1.0, 1.0, 1.0, False, 0))
    log.close()
    run = read_run(log.path)
    assert run.times("/timing") == [1_700_000_000 * 10**9 + 3 * 10**6]
    assert run.metadata["clock"]["epoch_offset_ns"] == str(1_700_000_000 * 10**9)


def test_bad_records_are_counted_not_fatal(tmp_path: Path) -> None:
    with RunLog(tmp_path / "bad.mcap") as log:
        log.put("/timing", 1, (1, 2.0))  # too short
        log.put("/no/such/topic", 2, (1,))
        log.put("/command", 3, {"force": 1.0})  # missing keys
        log.put("/timing", 4, (4, 1000.0, 0.0, 1.0, 1.0, 1.0, False, 0))
    st = log.close()
    assert st.encode_errors == 3
    assert st.first_encode_error is not None and "/timing" in st.first_encode_error
    assert st.messages == {"/timing": 1}
    assert read_run(log.path).messages("/timing")[0]["cycle"] == 4


def test_logging_handler_writes_foxglove_log(tmp_path: Path) -> None:
    log = RunLog(tmp_path / "h.mcap")
    logger = logging.getLogger("hil.test.supervisor")
    logger.setLevel(logging.DEBUG)
    handler = RunLogHandler(log)
    logger.addHandler(handler)
    try:
        logger.warning("x_c = %.2f m near the end stop", 0.41)
        logger.debug("detail")
    finally:
        logger.removeHandler(handler)
    log.close()
    msgs = read_run(log.path).messages("/supervisor/log")
    assert [m["level"] for m in msgs] == [3, 1]
    assert msgs[0]["message"] == "x_c = 0.41 m near the end stop"
    assert msgs[0]["name"] == "hil.test.supervisor"
    assert msgs[0]["file"].endswith("test_runlog.py") and msgs[0]["line"] > 0


# --- attachments and metadata -----------------------------------------------------------


def test_attachments_and_metadata_after_close(tmp_path: Path) -> None:
    cfg = tmp_path / "sim.toml"
    cfg.write_text('[loop]\nperiod = 0.001\nprofile = "sim"\n')
    dbc = tmp_path / "pendulum_rig.dbc"
    dbc.write_bytes(b'VERSION ""\n\nBO_ 257 ENCODER: 8 RIG\n')
    log = RunLog(tmp_path / "a.mcap", profile="sim", config=cfg, dbc=dbc,
                 parameters={"controller": "doshftsm", "dt": 0.001, "R": 25})
    log.attach("notes.txt", b"bench 3", "text/plain")
    log.add_metadata("operator", {"name": "A. N. Other"})
    write_samples(log)
    st = log.close(stats={"cycles": 3, "overruns": 0, "max_jitter_us": 41.5})
    assert st.complete and st.writer_error is None
    run = read_run(log.path)
    a = run.attachments
    assert a["sim.toml"].media_type == "application/toml"
    assert a["sim.toml"].data == cfg.read_bytes()
    assert a["sim.toml"].create_time == cfg.stat().st_mtime_ns
    assert a["pendulum_rig.dbc"].data == dbc.read_bytes()
    assert a["pendulum_rig.dbc"].media_type == "text/x-dbc"
    assert a["notes.txt"].text == "bench 3"
    md = run.metadata
    for key in ("python", "python-can", "mcap", "numpy", "pendulum-hil"):
        assert md["versions"][key], key
    assert md["versions"]["mcap"][0].isdigit()
    assert md["parameters"] == {"controller": "doshftsm", "dt": "0.001", "R": "25"}
    assert md["stats"] == {"cycles": "3", "overruns": "0", "max_jitter_us": "41.5"}
    assert md["operator"] == {"name": "A. N. Other"}
    assert md["run"]["profile"] == "sim"
    assert md["runlog"]["messages"] == str(3 * len(SAMPLES))
    assert md["runlog"]["dropped"] == "0"
    assert md["runlog"]["messages/timing"] == "3"


def test_missing_config_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(Exception, match="cannot read it to attach"):
        RunLog(tmp_path / "x.mcap", config=tmp_path / "nope.toml")
    assert not (tmp_path / "x.mcap").exists()


def test_a_file_that_cannot_be_created_is_a_clear_error(tmp_path: Path) -> None:
    (tmp_path / "a-file").write_text("x")
    with pytest.raises(RunLogError, match="cannot create the run log"):
        RunLog(tmp_path / "a-file" / "run.mcap")


def test_a_writer_that_cannot_start_is_a_clear_error(tmp_path: Path,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(sys, "executable", "/bin/false")  # exits at once, code 1
    with pytest.raises(RunLogError, match="exited with code 1 before opening the file"):
        RunLog(tmp_path / "nostart.mcap")
    assert not (tmp_path / "nostart.mcap").exists(), "the empty file is removed again"


# --- file naming ------------------------------------------------------------------------


def test_default_path_is_utc_stamp_and_profile() -> None:
    when = dt.datetime(2026, 1, 2, 4, 4, 5, tzinfo=dt.timezone(dt.timedelta(hours=1)))
    assert default_run_path("runs", "sim", when) == Path("runs/20260102T030405Z-sim.mcap")
    odd = default_run_path("r", "my profile/../x", when)
    assert odd == Path("r/20260102T030405Z-my_profile_x.mcap")
    assert default_run_path("r", "", when).name.endswith("-run.mcap")


def test_default_path_creates_the_directory(tmp_path: Path) -> None:
    log = RunLog(directory=tmp_path / "runs" / "deep", profile="sim")
    log.close()
    assert log.path.parent == tmp_path / "runs" / "deep"
    assert re.fullmatch(r"\d{8}T\d{6}Z-sim\.mcap", log.path.name)


def test_never_overwrites(tmp_path: Path) -> None:
    target = tmp_path / "run.mcap"
    first = RunLog(target)
    first.put("/timing", 1, (1, 0.0, 0.0, 0.0, 0.0, 0.0, False, 0))
    first.close()
    before = target.read_bytes()
    second = RunLog(target)
    second.close()
    third = RunLog(target)
    third.close()
    assert first.path == target
    assert second.path == tmp_path / "run-1.mcap"
    assert third.path == tmp_path / "run-2.mcap"
    assert target.read_bytes() == before
    assert unique_path(target) == tmp_path / "run-3.mcap"


# --- close ------------------------------------------------------------------------------


def test_close_is_idempotent_and_put_after_close_is_harmless(tmp_path: Path) -> None:
    log = RunLog(tmp_path / "c.mcap")
    write_samples(log)
    st1 = log.close({"cycles": 3})
    size = log.path.stat().st_size
    log.put("/timing", 99, (9, 0.0, 0.0, 0.0, 0.0, 0.0, False, 0))
    st2 = log.close({"cycles": 999})
    assert st2 is st1 and isinstance(st1, RunStats)
    assert log.closed and st1.complete
    assert log.path.stat().st_size == size
    assert read_run(log.path).metadata["stats"] == {"cycles": "3"}


def test_context_manager_closes_on_exception(tmp_path: Path) -> None:
    with pytest.raises(KeyboardInterrupt), RunLog(tmp_path / "cm.mcap") as log:
        write_samples(log)
        raise KeyboardInterrupt
    assert log.closed
    run = read_run(log.path)
    assert not run.truncated
    assert len(run.messages("/controller")) == 3


def test_close_from_a_signal_handler(tmp_path: Path) -> None:
    log = RunLog(tmp_path / "sig.mcap")
    results: list[RunStats] = []

    def handler(signum: int, frame: object) -> None:
        results.append(log.close({"stopped_by": "signal"}))

    old = signal.signal(signal.SIGUSR1, handler)
    try:
        for k in range(200):
            log.put("/timing", k, (k, 1000.0, 0.0, 1.0, 1.0, 1.0, False, 0))
            if k == 100:
                os.kill(os.getpid(), signal.SIGUSR1)
    finally:
        signal.signal(signal.SIGUSR1, old)
    assert len(results) == 1 and results[0].complete
    assert log.close() is results[0]
    run = read_run(log.path)
    assert [m["cycle"] for m in run.messages("/timing")] == list(range(101))
    assert run.metadata["stats"] == {"stopped_by": "signal"}


class _InterruptedClose(RunLog):
    """Delivers a signal to itself in the middle of close(), as Ctrl-C might."""

    def _wait_for_writer(self, timeout_s: float | None) -> str | None:
        os.kill(os.getpid(), signal.SIGUSR1)
        time.sleep(0)  # the handler runs here, re-entering close()
        return super()._wait_for_writer(timeout_s)


def test_signal_during_close_does_not_deadlock(tmp_path: Path) -> None:
    log = _InterruptedClose(tmp_path / "reenter.mcap")
    inner: list[RunStats] = []
    old = signal.signal(signal.SIGUSR1, lambda s, f: inner.append(log.close()))
    try:
        write_samples(log)
        outer = log.close()
    finally:
        signal.signal(signal.SIGUSR1, old)
    assert len(inner) == 1 and not inner[0].complete
    assert inner[0].writer_error == "close() interrupted while closing"
    assert outer.complete and log.close() is outer
    assert not read_run(log.path).truncated


def _wait_for(cond: Any, what: str, limit_s: float = 30.0) -> None:
    """Liveness wait (not a timing assertion): poll until cond() or give up."""
    end = time.monotonic() + limit_s
    while not cond():
        assert time.monotonic() < end, f"timed out waiting for {what}"
        time.sleep(0.005)


def _stopped(pid: int) -> bool:
    """Whether a process is in the stopped state (Linux /proc)."""
    stat = Path(f"/proc/{pid}/stat").read_text()
    return stat.rsplit(")", 1)[1].split()[0] in ("T", "t")


needs_proc = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")


def test_killed_writer_is_reported_and_close_does_not_hang(tmp_path: Path) -> None:
    log = RunLog(tmp_path / "killed.mcap", flush_interval_s=0.01)
    write_samples(log)
    _wait_for(lambda: log._proc.counter(1) == 3 * len(SAMPLES), "the samples to be flushed")
    assert log.writer_pid is not None
    os.kill(log.writer_pid, signal.SIGKILL)
    _wait_for(lambda: log.error is not None, "the shipper to notice the dead writer")
    for k in range(1000):  # must neither block nor raise
        log.put("/timing", k, (k, 0.0, 0.0, 0.0, 0.0, 0.0, False, 0))
    log.attach("late.txt", b"x", "text/plain")  # lost too, and counted
    log.add_metadata("late", {"a": 1})
    st = log.close({"cycles": 1})
    assert not st.complete and st.end == ""
    assert st.writer_error is not None and "died (exit code -9)" in st.writer_error
    assert "were not flushed" not in st.writer_error  # all it had was in the file
    # a dead writer is not one to raise (one starved before, on a loaded machine, was)
    assert "could not be raised" not in st.writer_priority
    assert st.dropped == {"/timing": 1000, "(attach)": 1, "(metadata)": 1}
    # What the writer had flushed is known to the parent and is what the file holds.
    assert st.messages == {t: 3 for t in {t for t, _, _ in SAMPLES}}
    assert log.close() is st
    run = read_run(log.path)
    assert run.truncated and run.end == "truncated"
    assert {t: len(v) for t, v in run.channels.items()} == st.messages


@pytest.mark.skipif(not hasattr(resource, "prlimit"), reason="needs resource.prlimit (Linux)")
def test_failed_writer_is_reported(tmp_path: Path) -> None:
    log = RunLog(tmp_path / "full.mcap", flush_interval_s=0.01)
    assert log.writer_pid is not None
    # A file size limit just above what the file holds: the next chunk cannot be written.
    size = log.path.stat().st_size
    resource.prlimit(log.writer_pid, resource.RLIMIT_FSIZE, (size + 64, size + 64))
    for k in range(2000):
        log.put("/controller", k, CMD)
    _wait_for(lambda: log.error is not None, "the writer to fail")
    log.put("/timing", 1, (1, 0.0, 0.0, 0.0, 0.0, 0.0, False, 0))
    st = log.close()
    assert not st.complete
    assert st.writer_error is not None and "File too large" in st.writer_error
    assert st.dropped.get("/timing") == 1
    assert read_run(log.path).truncated


# --- queue policy -----------------------------------------------------------------------


@needs_proc
def test_full_queue_drops_newest_and_never_blocks(tmp_path: Path) -> None:
    cap, n = 100, 5000
    log = RunLog(tmp_path / "slow.mcap", max_queue=cap)
    pid = log.writer_pid
    assert pid is not None
    os.kill(pid, signal.SIGSTOP)  # a writer that makes no progress at all
    try:
        _wait_for(lambda: _stopped(pid), "the writer to stop")
        done = threading.Event()

        def producer() -> None:
            for k in range(n):
                log.put("/timing" if k % 2 else "/measurement", k,
                        (k, 0.0, 0.0, 0.0, 0.0, 0.0, False, 0) if k % 2 else
                        (0.0, 0.0, 0.0, 0.0, k, 0, 0, 0, 0, True, False, 0.0, 0.0))
            done.set()

        th = threading.Thread(target=producer)
        th.start()
        th.join(30.0)  # liveness: a blocking put would never get here
        assert done.is_set(), "put() blocked behind a stalled writer"
        # Queued plus shipped-and-unwritten never exceeds the bound: exactly cap accepted.
        assert sum(log._dropped.values()) == n - cap
        _wait_for(lambda: log._shipper.high_water == cap, "the shipper to see the full queue")
    finally:
        os.kill(pid, signal.SIGCONT)
    st = log.close()
    assert st.total_dropped == n - cap
    assert st.total_messages == cap
    assert set(st.dropped) == {"/timing", "/measurement"}
    assert st.high_water == cap and st.capacity == cap
    run = read_run(log.path)
    # What was kept is the start of the run, contiguous: the newest records were dropped.
    cycles = [m["cycle"] for m in run.messages("/timing")]
    assert cycles == list(range(1, 2 * len(cycles), 2))
    assert run.metadata["runlog"]["queue_high_water"] == str(cap)


@needs_proc
def test_close_timeout_gives_up_on_a_stuck_writer(tmp_path: Path) -> None:
    log = RunLog(tmp_path / "stuck.mcap")
    write_samples(log)
    pid = log.writer_pid
    assert pid is not None
    _wait_for(lambda: log._proc.counter(0) == 3 * len(SAMPLES), "the samples to be consumed")
    os.kill(pid, signal.SIGSTOP)
    _wait_for(lambda: _stopped(pid), "the writer to stop")
    log.put("/timing", 7, (7, 0.0, 0.0, 0.0, 0.0, 0.0, False, 0))
    st = log.close(timeout_s=0.5)
    assert not st.complete
    assert st.writer_error is not None and "still busy after 0.5 s" in st.writer_error
    assert log._proc.popen.poll() is not None, "the stuck writer was killed"
    assert read_run(log.path).truncated


def test_writer_keeps_up_without_drops_at_loop_rates(tmp_path: Path) -> None:
    log = RunLog(tmp_path / "rate.mcap")
    for k in range(5000):
        log.put("/controller", k, CMD)
        log.put("/can/rx", k, FRAME)
    st = log.close()
    assert st.total_dropped == 0 and st.messages == {"/controller": 5000, "/can/rx": 5000}
    assert st.high_water <= 10_000
    assert st.writer_cpu_us_per_message > 0 and st.shipper_cpu_us_per_record > 0


@pytest.mark.slow
def test_close_drains_a_large_backlog(tmp_path: Path) -> None:
    # A lockstep-like burst: far more records than the writer encodes in the time it
    # takes to put them; close() waits for all of them (it gives up only on no progress).
    n = 60_000
    log = RunLog(tmp_path / "backlog.mcap")
    rec = (0.01, 0.2, -0.1, 0.05, 3.5)
    for k in range(n):
        log.put("/truth/state", k, rec)
    st = log.close()
    assert st.complete and st.messages == {"/truth/state": n} and st.total_dropped == 0
    assert len(read_run(log.path).messages("/truth/state")) == n


def test_a_blocking_ship_waits_for_a_writer_with_a_backlog_beyond_its_bound(
        tmp_path: Path) -> None:
    # A lockstep-like loop (records far faster than the writer encodes them, a blocking
    # ship every 64 cycles of 10 records): the backlog stays within max_backlog, where
    # before it grew with the run (here to ~20 000 records) until max_queue dropped.
    bound, n, every = 2_000, 20_000, 640
    log = RunLog(tmp_path / "lockstep.mcap", shipper="caller", max_backlog=bound)
    rec = (0.01, 0.2, -0.1, 0.05, 3.5)
    for k in range(n):
        log.put("/truth/state", k, rec)
        if k % every == every - 1:
            log.ship(block=True)
    st = log.close()
    assert st.complete and st.messages == {"/truth/state": n} and st.total_dropped == 0
    # the most ever waiting: what the bound leaves, plus one ship's batch
    assert st.high_water <= bound + every, st.high_water
    assert st.held_back_s > 0  # it did wait (the writer is ~10x slower than put())
    assert float(read_run(log.path).metadata["runlog"]["held_back_s"]) == pytest.approx(
        st.held_back_s, abs=1e-3)


def test_a_bad_max_backlog_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="max_backlog = 0: must be >= 1"):
        RunLog(tmp_path / "x.mcap", max_backlog=0)


# --- what the shipper converts ----------------------------------------------------------


class Mode(Enum):
    """An Enum of an importable module: pickled by reference, imported by the writer."""

    IDLE = "idle"
    BALANCING = "balancing"


class _LocalRecord:
    def __init__(self, k: int) -> None:
        self.cycle, self.period_us, self.jitter_us = k, 1000.0, 1.5
        self.read_us = self.compute_us = self.write_us = 2.0
        self.overrun, self.missed = False, 0


def test_records_of_every_form_and_odd_values(tmp_path: Path) -> None:
    import numpy as np

    class Local(Enum):  # cannot be pickled at all: converted field by field
        ARMED = 1

    with RunLog(tmp_path / "forms.mcap") as log:
        log.put("/supervisor/state", 1, (Mode.BALANCING, Mode.IDLE, "start", 1))
        log.put("/supervisor/state", 2, (Local.ARMED, State.RUNNING, "local", 2))
        log.put("/timing", 3, _LocalRecord(3))
        log.put("/truth/state", 4, {"theta": np.float64(0.5), "theta_dot": np.float32(2.0),
                                    "x": 1, "x_dot": None, "force": np.nan})
        log.put("/can/tx", 5, can.Message(arbitration_id=0x10, data=bytearray(b"\x01\x02")))
    st = log.close()
    assert st.encode_errors == 0 and st.total_messages == 5, st
    run = read_run(log.path)
    assert [(m["state"], m["previous"]) for m in run.messages("/supervisor/state")] == [
        ("BALANCING", "IDLE"), ("ARMED", "RUNNING")]
    assert run.messages("/timing")[0]["cycle"] == 3
    assert run.messages("/truth/state") == [
        {"theta": 0.5, "theta_dot": 2.0, "x": 1, "x_dot": None, "force": None}]
    assert run.messages("/can/tx")[0]["data"] == "0102"


# --- reading foreign and broken files ---------------------------------------------------


def test_read_run_rejects_foreign_files(tmp_path: Path) -> None:
    text = tmp_path / "notes.mcap"
    text.write_text("hello")
    with pytest.raises(ValueError, match=r"notes\.mcap: not an MCAP file"):
        read_run(text)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(RunFileError, match="empty"):
        read_run(empty)

    ros = tmp_path / "ros.mcap"
    with open(ros, "wb") as f:
        w = Writer(f)
        w.start()
        cid = w.register_channel("/chatter", "cdr", w.register_schema("std_msgs/String",
                                                                      "ros2msg", b"string data"))
        w.add_message(cid, 1, b"\x00\x01\x00\x00", 1)
        w.finish()  # type: ignore[no-untyped-call]
    with pytest.raises(ValueError, match=r"ros\.mcap: channel '/chatter' has message encoding"):
        read_run(ros)


def test_read_run_rejects_broken_data(tmp_path: Path) -> None:
    with RunLog(tmp_path / "ok.mcap", max_queue=10_000) as log:
        for k in range(2000):
            log.put("/controller", k, CMD)
    data = bytearray(log.path.read_bytes())
    with open(log.path, "rb") as f:
        chunks = SeekingReader(f).get_summary().chunk_indexes  # type: ignore[union-attr]
    c = chunks[len(chunks) // 2]
    mid = c.chunk_start_offset + c.chunk_length // 2  # inside a chunk's compressed records
    data[mid:mid + 64] = os.urandom(64)
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(bytes(data))
    with pytest.raises(ValueError, match=r"broken\.mcap"):
        read_run(broken)


def test_read_run_of_a_header_only_file(tmp_path: Path) -> None:
    log = RunLog(tmp_path / "h.mcap")
    size_at_open = log.path.stat().st_size
    log.close()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(log.path.read_bytes()[:size_at_open])
    run = read_run(cut)
    assert run.truncated and run.channels == {}
    assert "versions" in run.metadata


def test_attach_after_close_is_refused(tmp_path: Path) -> None:
    log = RunLog(tmp_path / "late.mcap")
    log.close()
    with pytest.raises(RuntimeError, match=r"attach\(\) after close"):
        log.attach("x.txt", b"x", "text/plain")
    with pytest.raises(RuntimeError, match=r"add_metadata\(\) after close"):
        log.add_metadata("x", {"a": 1})


def test_records_the_writer_cannot_place_are_counted_and_it_carries_on(tmp_path: Path) -> None:
    with RunLog(tmp_path / "odd.mcap", epoch_offset_ns=0) as log:
        rec = (1, 0.0, 0.0, 0.0, 0.0, 0.0, False, 0)
        log.put("/timing", 2**64, rec)  # beyond MCAP's 64-bit times
        log.put(None, 5, rec)  # type: ignore[arg-type]  # no topic
        log.put(["/timing"], 5, rec)  # type: ignore[arg-type]  # not even hashable
        log.put(7, 5, rec)  # type: ignore[arg-type]
        log.put("/timing", 10, rec)
    st = log.close()
    assert st.complete and st.writer_error is None
    assert st.messages == {"/timing": 1} and st.encode_errors == 4
    assert read_run(log.path).times("/timing") == [10]


def test_an_int_where_payload_bytes_belong_is_an_error_not_zero_bytes(tmp_path: Path) -> None:
    with RunLog(tmp_path / "int.mcap", epoch_offset_ns=0) as log:
        log.put("/can/rx", 1, (0.0, 0x181, False, 8, 8, False, False))  # 8 is not 8 bytes
        log.put("/can/rx", 2, (0.0, 0x181, False, 8, bytes(range(8)), False, False))
    st = log.close()
    assert st.messages == {"/can/rx": 1} and st.encode_errors == 1
    assert "int 8" in (st.first_encode_error or "")
    assert [m["data"] for m in read_run(log.path).messages("/can/rx")] == ["0001020304050607"]


def test_times_are_taken_as_integer_ns(tmp_path: Path) -> None:
    with RunLog(tmp_path / "t.mcap", epoch_offset_ns=0) as log:
        log.put("/timing", 1.5e9, (1, 0.0, 0.0, 0.0, 0.0, 0.0, False, 0))  # type: ignore[arg-type]
        log.put("/timing", -5, (2, 0.0, 0.0, 0.0, 0.0, 0.0, False, 0))  # before 1970: refused
    st = log.close()
    assert st.messages == {"/timing": 1} and st.encode_errors == 1
    assert read_run(log.path).times("/timing") == [1_500_000_000]


# --- caller mode: the loop ships, no thread runs while the log is open ----------------------


def _shipper_threads(log: RunLog) -> list[threading.Thread]:
    return [t for t in threading.enumerate()
            if t.name == f"runlog-shipper:{log.path.name}" and t.is_alive()]


def test_caller_mode_runs_no_thread_and_ships_on_ship(tmp_path: Path) -> None:
    log = RunLog(tmp_path / "caller.mcap", shipper="caller", flush_interval_s=0.02)
    try:
        assert log.caller_ships
        assert _shipper_threads(log) == []
        for k in range(5):
            log.put("/timing", k * 10**6, (k, 1000.0, 0.0, 1.0, 1.0, 1.0, False, 0))
        time.sleep(0.1)  # no thread: nothing leaves the loop's process without ship()
        assert log.flushed_messages.get("/timing", 0) == 0
        log.ship()
        deadline = time.monotonic() + 30.0  # liveness wait for the writer's next flush
        while log.flushed_messages.get("/timing", 0) < 5:
            assert time.monotonic() < deadline, "the shipped records never reached the file"
            time.sleep(0.01)
        assert _shipper_threads(log) == []
        # not shipped by the caller: close() drains it
        log.put("/timing", 6 * 10**6, (6, 1000.0, 0.0, 1.0, 1.0, 1.0, False, 0))
    finally:
        st = log.close()
    assert st.complete and st.messages["/timing"] == 6
    assert [m["cycle"] for m in read_run(log.path).messages("/timing")] == [0, 1, 2, 3, 4, 6]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="pipe room: Linux only")
def test_a_non_blocking_ship_never_waits_for_a_writer_that_is_behind(tmp_path: Path) -> None:
    # The writer is stopped (SIGSTOP: no CPU for it, a stuck disk): its pipe fills. A
    # real-time loop's ship(block=False) keeps the batches instead of waiting; put()
    # drops once max_queue is reached; after the writer resumes, close() sends what
    # waited, in order.
    log = RunLog(tmp_path / "behind.mcap", shipper="caller", max_queue=8_000)
    payload = "x" * 200  # ~250 B a record: ~4 MB in all, far beyond the 1 MiB pipe
    done = threading.Event()
    shipped_before: list[int] = []

    def loop() -> None:
        for k in range(16_000):
            log.put("/supervisor/log", k, (2, payload, "test", "f", k))
            if k % 100 == 99:
                log.ship(block=False)
        shipped_before.append(log.shipped)
        done.set()

    os.kill(log.writer_pid, signal.SIGSTOP)
    try:
        t = threading.Thread(target=loop, daemon=True)
        t.start()
        # liveness, not timing: a ship that waited on the stopped writer never ends
        assert done.wait(60.0), "ship(block=False) waited for the stopped writer"
    finally:
        os.kill(log.writer_pid, signal.SIGCONT)
    assert log.deferred_ships > 0 and shipped_before[0] < 16_000
    st = log.close()
    assert st.complete
    kept = [m["line"] for m in read_run(log.path).messages("/supervisor/log")]
    assert kept == list(range(len(kept)))  # in order, nothing missing before the drops
    dropped = st.dropped.get("/supervisor/log", 0)
    assert len(kept) + dropped == 16_000
    # what waited for room counted against max_queue: put() dropped, the loop never waited
    assert dropped > 0 and len(kept) <= 8_000


def test_ship_is_refused_when_a_thread_ships(tmp_path: Path) -> None:
    with RunLog(tmp_path / "thread.mcap") as log:
        assert not log.caller_ships
        with pytest.raises(RunLogError, match="shipper='caller'"):
            log.ship()


def test_unknown_shipper_mode_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"shipper = 'fork'.*'thread'.*'caller'"):
        RunLog(tmp_path / "bad.mcap", shipper="fork")


def test_the_validator_refuses_null_where_the_schema_allows_none() -> None:
    schemas = {s.topic: json.loads(s.schema_bytes()) for s in CHANNELS}
    validate(schemas["/measurement"]["properties"]["theta_dot"], None)  # a NaN rate
    for topic, name in (("/timing", "cycle"), ("/measurement", "e2e_ok"),
                        ("/supervisor/state", "reason")):
        with pytest.raises(AssertionError, match="null where the schema allows none"):
            validate(schemas[topic]["properties"][name], None)


def test_a_bridge_run_log_validates_against_its_own_schemas(tmp_path: Path) -> None:
    """A whole lockstep run of the bridge on the virtual rig: every message of every
    channel conforms to the schema written in the file (nulls only where it says so)."""
    from hil import app
    from hil.config import load_config

    path = tmp_path / "bridge.mcap"
    cfg = load_config("sim", {"run": {"clock": "lockstep", "duration": 1.0},
                              "bus": {"channel": "test-runlog-bridge", "ignore_config": True},
                              "log": {"path": str(path)}})
    app.run(app.build(cfg))
    run = read_run(path)
    assert not run.truncated
    assert set(run.channels) == {s.topic for s in CHANNELS}
    assert set(run.channels["/truth/disturbance"][0][1]) == {"n1", "n2"}
    for topic, messages in run.channels.items():
        schema = run.schemas[topic]
        check_schema(schema)
        for _, m in messages:
            validate(schema, m, topic)


def test_close_from_a_signal_handler_inside_ship_is_a_clear_error(tmp_path: Path) -> None:
    log = RunLog(tmp_path / "sig.mcap", shipper="caller")
    errors: list[str] = []
    send = log._feed.send_items  # the write inside ship(), where a signal can land

    def interrupted(part: Any) -> float:
        try:
            log.close()  # what a signal handler calling close() would do here
        except RunLogError as e:
            errors.append(str(e))
        return send(part)

    log._feed.send_items = interrupted  # type: ignore[method-assign]
    log.put("/timing", 1, (1, 0.0, 0.0, 0.0, 0.0, 0.0, False, 0))
    log.ship()
    assert errors and "interrupted ship() on the same thread" in errors[0]
    st = log.close()  # the loop's finally: a whole, good file
    assert st.complete and st.messages == {"/timing": 1}


def test_close_from_another_thread_waits_for_a_ship_in_progress(tmp_path: Path) -> None:
    log = RunLog(tmp_path / "thr.mcap", shipper="caller")
    in_ship = threading.Event()
    go_on = threading.Event()
    send = log._feed.send_items

    def slow(part: Any) -> float:
        in_ship.set()
        assert go_on.wait(30.0)
        return send(part)

    log._feed.send_items = slow  # type: ignore[method-assign]
    for k in range(100):
        log.put("/timing", k, (k, 0.0, 0.0, 0.0, 0.0, 0.0, False, 0))
    shipper = threading.Thread(target=log.ship)
    shipper.start()
    assert in_ship.wait(30.0)
    result: list[Any] = []
    closer = threading.Thread(target=lambda: result.append(log.close()))
    closer.start()
    closer.join(0.2)
    assert closer.is_alive()  # waiting for the ship, not writing beside it
    go_on.set()
    shipper.join(30.0)
    closer.join(60.0)
    st = result[0]
    assert st.complete and st.messages == {"/timing": 100}
    assert [m["cycle"] for m in read_run(log.path).messages("/timing")] == list(range(100))


def test_close_drains_on_its_own_thread_when_no_thread_can_start(tmp_path: Path) -> None:
    # Python 3.12+ starts no new thread at interpreter exit, where atexit closes a log
    log = RunLog(tmp_path / "exit.mcap", shipper="caller")
    for k in range(50):
        log.put("/timing", k, (k, 0.0, 0.0, 0.0, 0.0, 0.0, False, 0))

    def refuse() -> None:
        raise RuntimeError("can't create new thread at interpreter shutdown")

    log._shipper.thread.start = refuse  # type: ignore[method-assign]
    st = log.close({"cycles": 50})
    assert st.complete and st.messages == {"/timing": 50}
    run = read_run(log.path)
    assert not run.truncated and run.metadata["stats"]["cycles"] == "50"


def _may_leave_sched_idle() -> bool:
    """Linux lets a process leave SCHED_IDLE with CAP_SYS_NICE (root here) or a high
    enough RLIMIT_NICE for its nice value."""
    if os.geteuid() == 0:
        return True
    limit = resource.getrlimit(resource.RLIMIT_NICE)[0]
    return limit == resource.RLIM_INFINITY or limit >= 20 - os.getpriority(os.PRIO_PROCESS, 0)


@pytest.mark.skipif(not hasattr(os, "SCHED_IDLE"), reason="SCHED_IDLE is Linux only")
def test_the_idle_writer_drains_at_normal_priority_once_the_loop_is_done(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    log = RunLog(tmp_path / "idle.mcap")  # writer_idle by default
    pid = log.writer_pid
    assert pid is not None
    assert os.sched_getscheduler(pid) == os.SCHED_IDLE  # while the loop runs
    seen: list[int] = []
    wait = log._wait_for_writer

    def record_then_wait(timeout_s: float | None) -> str | None:
        seen.append(os.sched_getscheduler(pid))  # the writer's policy for its final drain
        return wait(timeout_s)

    monkeypatch.setattr(log, "_wait_for_writer", record_then_wait)
    log.put("/supervisor/log", 0, (2, "hello", "test", "test.py", 0))
    result = log.close()
    assert result.writer_error is None
    if not _may_leave_sched_idle():
        pytest.skip("this process may not lift a SCHED_IDLE process (no CAP_SYS_NICE, "
                    "RLIMIT_NICE too low): the writer drains idle, as before")
    assert seen == [os.SCHED_OTHER]


def test_a_writer_not_idle_keeps_its_policy_at_close(tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    log = RunLog(tmp_path / "nice.mcap", writer_idle=False, writer_nice=3)
    pid = log.writer_pid
    assert pid is not None
    calls: list[object] = []
    monkeypatch.setattr(os, "sched_setscheduler", lambda *a: calls.append(a))
    log.close()
    assert calls == []  # nothing to lift: it ran at nice +3 under SCHED_OTHER throughout


def _stalled_writer_log(tmp_path: Path, name: str, starved: bool = True,
                        ) -> tuple[RunLog, int]:
    """A log whose SCHED_IDLE writer consumes nothing (stopped), as if CPU hogs left it no
    idle time (``starved``: /proc says it is runnable and gets no CPU time, as it does
    then) or as if it were busy (runnable, and running all along)."""
    log = RunLog(tmp_path / name, lift_after_s=0.05)
    pid = log.writer_pid
    assert pid is not None and os.sched_getscheduler(pid) == os.SCHED_IDLE
    os.kill(pid, signal.SIGSTOP)
    _wait_for(lambda: _stopped(pid), "the writer to stop")
    t0 = time.perf_counter_ns()

    def times() -> tuple[int, bool]:
        return (0 if starved else time.perf_counter_ns() - t0), True

    log._watch.sched_times = times  # type: ignore[method-assign]
    return log, pid


def _put_for(log: RunLog, seconds: float) -> None:
    end = time.monotonic() + seconds
    k = 0
    while time.monotonic() < end:
        log.put("/timing", k, (k, 1000.0, 0.0, 1.0, 1.0, 1.0, False, 0))
        k += 1
        time.sleep(0.001)


@pytest.mark.skipif(not hasattr(os, "SCHED_IDLE"), reason="SCHED_IDLE is Linux only")
def test_a_starved_idle_writer_is_raised_once_it_falls_behind(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    if not _may_leave_sched_idle():
        pytest.skip("this process may not lift a SCHED_IDLE process (no CAP_SYS_NICE, "
                    "RLIMIT_NICE too low); the refusal has its own test")
    caplog.set_level(logging.INFO, logger="hil.runlog.scheduling")
    log, pid = _stalled_writer_log(tmp_path, "starved.mcap")
    nice0 = os.getpriority(os.PRIO_PROCESS, pid)
    try:
        _put_for(log, 0.3)  # the shipper sees the oldest records wait > 50 ms
        _wait_for(lambda: os.sched_getscheduler(pid) == os.SCHED_OTHER, "the lift")
        assert os.getpriority(os.PRIO_PROCESS, pid) == nice0 + 5  # writer_nice
    finally:
        os.kill(pid, signal.SIGCONT)
    st = log.close()
    assert st.complete and st.total_dropped == 0
    assert re.fullmatch(r"SCHED_IDLE, then SCHED_OTHER nice \+5 \(\d+ ms behind at [\d.]+ s\)",
                        st.writer_priority), st.writer_priority
    # said at info level only (issue 15: not noise in every run), since nothing was lost
    lifts = [r for r in caplog.records if "raised to SCHED_OTHER" in r.getMessage()]
    assert lifts and all(r.levelno == logging.INFO for r in lifts)


@pytest.mark.skipif(not hasattr(os, "SCHED_IDLE"), reason="SCHED_IDLE is Linux only")
def test_a_writer_behind_but_busy_is_left_idle(tmp_path: Path) -> None:
    """Behind because it works (its cold start, a burst): raising it would not help."""
    log, pid = _stalled_writer_log(tmp_path, "busy.mcap", starved=False)
    try:
        _put_for(log, 0.4)
        assert log._watch._marks and time.perf_counter() - log._watch._marks[0][0] > 0.2
        assert os.sched_getscheduler(pid) == os.SCHED_IDLE
    finally:
        os.kill(pid, signal.SIGCONT)
    st = log.close()
    assert st.complete and st.writer_priority == ""


def test_the_writer_s_scheduler_times_are_read_where_linux_has_them(tmp_path: Path) -> None:
    log = RunLog(tmp_path / "times.mcap")
    times = log._watch.sched_times()
    log.close()
    if not Path("/proc/self/schedstat").exists():
        assert times is None
    else:
        assert times is not None and times[0] > 0  # it ran: it opened the file
        assert isinstance(times[1], bool)  # runnable or not (it may be either just now)


@pytest.mark.skipif(not hasattr(os, "SCHED_IDLE"), reason="SCHED_IDLE is Linux only")
def test_a_writer_that_cannot_be_raised_is_said_and_the_run_goes_on(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        caplog: pytest.LogCaptureFixture) -> None:
    log, pid = _stalled_writer_log(tmp_path, "refused.mcap")

    def refuse(*args: object) -> None:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    try:
        _put_for(log, 0.3)
        _wait_for(lambda: bool(log._watch.priority), "the attempt")
        assert os.sched_getscheduler(pid) == os.SCHED_IDLE
    finally:
        os.kill(pid, signal.SIGCONT)
    st = log.close()
    assert st.complete and st.total_dropped == 0  # slower, nothing lost
    assert st.writer_priority.startswith("SCHED_IDLE; ") and "could not be raised" in \
        st.writer_priority, st.writer_priority
    warned = [r.getMessage() for r in caplog.records if "stays SCHED_IDLE" in r.getMessage()]
    assert len(warned) == 1 and "CAP_SYS_NICE" in warned[0]


@pytest.mark.slow
def test_a_writer_that_keeps_up_is_never_judged_behind(tmp_path: Path) -> None:
    """A wrong reckoning of what the writer consumed would lift any writer once
    lift_after_s passed. Here the scheduler times always say "starved", so the lag
    reckoning alone decides; and the writer gets a fair share of the CPU (SCHED_OTHER,
    where this process may set it), so that it keeps up even on a loaded machine."""
    log = RunLog(tmp_path / "keeps-up.mcap", lift_after_s=0.3)
    pid = log.writer_pid
    assert pid is not None
    lifts: list[str] = []
    log._watch.lift = lambda why, during_run: lifts.append(why)  # type: ignore[method-assign]
    log._watch.sched_times = lambda: (0, True)  # type: ignore[method-assign]
    with contextlib.suppress(OSError, AttributeError):
        os.sched_setscheduler(pid, os.SCHED_OTHER, os.sched_param(0))
    _put_for(log, 1.5)
    _wait_for(lambda: log._proc.counter(1) > 0, "the first flush")
    st = log.close()
    assert st.complete and st.total_dropped == 0
    assert lifts in ([], ["closing"]), lifts  # (close lifts an idle writer for its drain)


def test_lift_after_must_be_a_positive_time(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="lift_after_s = 0"):
        RunLog(tmp_path / "x.mcap", lift_after_s=0)
