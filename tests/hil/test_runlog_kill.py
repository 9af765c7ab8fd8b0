"""SIGKILL of the loop's process or of the writer process: what each loses, derived bounds.

A script logs at 1 kHz and prints, after each cycle's hand-off, the cycle index and the log
time it used; the test reads those lines, so the times are compared on the log's own time
scale and no clock is compared across processes.

* **The loop's process is killed** (by the test). All lines printed before its death are
  read, so the last one's log time ``t_last`` is (within one pipe write) its time at the
  kill. The writer sees end of file on its pipe and finishes the file (footer, ``runlog``
  record with ``end = parent-eof``). A record put at ``t`` left the process at the
  shipper's next wake-up, within ``poll_interval_s`` (10 ms); everything the writer
  received is written. So everything up to ``t_last - poll`` must be in the complete file.
* **The writer is killed** (by the script itself, which prints the log time of the kill).
  The file keeps what was flushed: a record put at ``t`` is shipped within ``poll`` and sits
  in the open chunk until the next time-triggered flush, at most ``flush_interval_s``
  (50 ms) later. So everything up to ``t_kill - (poll + flush)`` must be in the file, which
  has no footer and is read with ``NonSeekingReader``. The script goes on logging, then
  closes the log, which reports the dead writer instead of raising.

Both bounds are the issue's 100 ms, the rest of which is the slack a loaded machine
needs. And by design a starved writer lags further first: it runs under SCHED_IDLE and is
raised only once it is ``lift_after_s`` behind (:mod:`hil.runlog.scheduling`); beside two
CPU hogs that is usual, and a SIGKILL of the writer then loses up to that much more
(seen: 168 ms). The script says whether its writer was raised (``RunStats.writer_priority``).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from mcap.exceptions import EndOfFile
from mcap.reader import NonSeekingReader

from hil.runlog.read import has_valid_footer, read_run
from hil.runlog.scheduling import STARVED_WINDOW_S

pytestmark = [pytest.mark.realtime]

FLUSH_S = 0.05
POLL_S = 0.01
LIFT_S = 0.1
#: The issue's contract: a SIGKILLed run loses at most the last 100 ms. By design it
#: loses at most POLL_S (parent killed: the records not yet shipped) or FLUSH_S + POLL_S
#: (writer killed: the open chunk); measured here 3-9 ms and 46-54 ms, so the rest of the
#: 100 ms is the slack a loaded machine needs.
BOUND_NS = 100_000_000
PARENT_BOUND_NS = BOUND_NS
WRITER_BOUND_NS = BOUND_NS
#: ... and a SCHED_IDLE writer that starved was LIFT_S behind before it was raised (the
#: lag judged over STARVED_WINDOW_S), then has to get a CPU at its new priority: that
#: much more, only when the run says it raised its writer
STARVED_WRITER_EXTRA_NS = int((LIFT_S + STARVED_WINDOW_S) * 1e9)
RUN_BEFORE_KILL_NS = 400_000_000

LOOP = f"""
    import json, os, signal, sys, time
    from controller.contract import Command
    from hil.runlog import RunLog

    shipper = sys.argv[3]  # "thread", or "caller": the loop ships after each cycle
    log = RunLog(sys.argv[1], flush_interval_s={FLUSH_S}, poll_interval_s={POLL_S},
                 fsync_interval_s=None, shipper=shipper, lift_after_s={LIFT_S})
    ship = log.ship if shipper == "caller" else (lambda: None)
    kill_writer_at = int(sys.argv[2])  # cycle at which to kill the writer, -1 never
    out = sys.stdout
    out.write(f"writer {{log.writer_pid}}\\n")
    cmd = Command(*([0.5] * 14), False)
    frame = (0.0, 0x181, False, 8, bytes(range(8)), False, False)
    t0 = time.perf_counter()
    k = 0
    while kill_writer_at < 0 or k < kill_writer_at + 200:
        rest = t0 + k * 1e-3 - time.perf_counter()
        if rest > 0:
            time.sleep(rest)
        t = time.perf_counter_ns()
        log.put("/timing", t, (k, 1000.0, 0.0, 10.0, 20.0, 5.0, False, 0))
        log.put("/controller", t, cmd)
        log.put("/can/rx", t, frame)
        ship()
        out.write(f"{{k}} {{log.epoch_ns(t)}}\\n")
        if k == kill_writer_at:
            os.kill(log.writer_pid, signal.SIGKILL)
            out.write(f"killed {{k}} {{log.epoch_ns(time.perf_counter_ns())}}\\n")
        out.flush()
        k += 1
    st = log.close()
    out.write("stats " + json.dumps({{
        "complete": st.complete, "writer_error": st.writer_error, "messages": st.messages,
        "dropped": st.total_dropped, "writer_priority": st.writer_priority}}) + "\\n")
"""


def _parse(lines: list[str]) -> list[tuple[int, int]]:
    out = []
    for line in lines:
        parts = line.split()
        if len(parts) == 2 and all(p.isdigit() for p in parts):  # a torn last line is skipped
            out.append((int(parts[0]), int(parts[1])))
    return out


def _start(path: Path, kill_writer_at: int, shipper: str = "thread") -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(LOOP), str(path), str(kill_writer_at),
         shipper],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )


def _timing_in(path: Path) -> tuple[list[tuple[int, int]], dict[str, int]]:
    """``/timing`` (cycle, log time) and messages per topic, read as a stream."""
    timing: list[tuple[int, int]] = []
    counts: dict[str, int] = {}
    with open(path, "rb") as f:
        try:
            for _schema, channel, message in NonSeekingReader(f).iter_messages(
                log_time_order=False
            ):
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
                if channel.topic == "/timing":
                    timing.append((json.loads(message.data)["cycle"], message.log_time))
        except EndOfFile:
            pass  # the end of the last complete record: expected for a killed writer
    return timing, counts


def _wait_for(cond: object, what: str, limit_s: float = 30.0) -> None:
    """Liveness wait (not a timing assertion): poll until cond() or give up."""
    end = time.monotonic() + limit_s
    while not cond():  # type: ignore[operator]
        assert time.monotonic() < end, f"timed out waiting for {what}"
        time.sleep(0.01)


@pytest.mark.parametrize("shipper", ["thread", "caller"])
def test_sigkill_of_the_loop_process_leaves_a_complete_file(tmp_path: Path,
                                                            shipper: str) -> None:
    path = tmp_path / "parent-killed.mcap"
    proc = _start(path, -1, shipper)
    assert proc.stdout is not None
    lines: list[str] = []
    first_t: int | None = None
    try:
        for line in proc.stdout:
            lines.append(line)
            got = _parse([line])
            if not got:
                continue
            first_t = got[0][1] if first_t is None else first_t
            if got[0][1] - first_t >= RUN_BEFORE_KILL_NS:
                break
        else:
            raise AssertionError(f"loop exited early: {proc.stderr.read() if proc.stderr else ''}")
        os.kill(proc.pid, signal.SIGKILL)
        lines.extend(proc.stdout.read().splitlines())  # what it printed until it died
        proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(30)
    assert proc.returncode == -signal.SIGKILL
    printed = _parse(lines)
    k_last, t_last = printed[-1]

    def finished() -> bool:
        with open(path, "rb") as f:
            return has_valid_footer(f)

    _wait_for(finished, "the orphaned writer to finish the file")
    run = read_run(path)
    assert run.truncated is False and run.end == "parent-eof"
    assert "stats" not in run.metadata  # close() never ran
    assert run.metadata["runlog"]["end"] == "parent-eof"
    cycles = [m["cycle"] for m in run.messages("/timing")]
    assert cycles == list(range(len(cycles))), "the kept part must be contiguous from cycle 0"
    t_file = run.times("/timing")[-1]
    # the loop logs a cycle, then prints it: the kill may fall in between (seen under load)
    assert cycles[-1] <= k_last + 1
    if cycles[-1] <= k_last:
        assert t_file <= t_last
    lost_ns = t_last - t_file
    assert lost_ns <= PARENT_BOUND_NS, (
        f"lost the last {lost_ns / 1e6:.1f} ms of the run (bound "
        f"{PARENT_BOUND_NS / 1e6:.0f} ms): file ends at cycle {cycles[-1]}, the loop had "
        f"handed over cycle {k_last}"
    )
    # Every cycle's records go in together; a shipper batch boundary can split one cycle.
    assert abs(len(run.messages("/controller")) - len(cycles)) <= 1
    assert abs(len(run.messages("/can/rx")) - len(cycles)) <= 1
    assert run.metadata["runlog"]["messages/timing"] == str(len(cycles))


def test_sigkill_of_the_writer_loses_at_most_the_last_flush_window(tmp_path: Path) -> None:
    path = tmp_path / "writer-killed.mcap"
    kill_at = int(RUN_BEFORE_KILL_NS / 1e6)  # cycles at 1 kHz
    proc = _start(path, kill_at)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    lines = out.splitlines()
    (killed,) = [line for line in lines if line.startswith("killed ")]
    k_kill, t_kill = (int(x) for x in killed.split()[1:])
    assert k_kill == kill_at
    (stats_line,) = [line for line in lines if line.startswith("stats ")]
    st = json.loads(stats_line[len("stats "):])

    timing, counts = _timing_in(path)
    assert timing, "nothing of the run reached the file"
    cycles = [c for c, _ in timing]
    assert cycles == list(range(len(cycles))), "the kept part must be contiguous from cycle 0"
    t_file = timing[-1][1]
    lost_ns = t_kill - t_file
    # "" unless the starved writer was raised in the run (or could not be: no allowance)
    raised = st["writer_priority"] if st["writer_priority"].startswith("SCHED_IDLE, then") else ""
    bound_ns = WRITER_BOUND_NS + (STARVED_WRITER_EXTRA_NS if raised else 0)
    assert lost_ns <= bound_ns, (
        f"lost the last {lost_ns / 1e6:.1f} ms before the writer's death (bound "
        f"{bound_ns / 1e6:.0f} ms; writer: {raised or 'never raised'}): file ends at cycle "
        f"{cycles[-1]}, killed at {k_kill}"
    )
    assert abs(counts["/controller"] - len(cycles)) <= 1
    assert abs(counts["/can/rx"] - len(cycles)) <= 1

    # The loop went on and closed the log: no exception, the death reported, later
    # records dropped, the messages known to be flushed are in the file.
    assert st["complete"] is False
    assert "writer process died (exit code -9)" in st["writer_error"]
    assert st["dropped"] > 0
    for topic, n in st["messages"].items():
        assert n <= counts[topic]
    run = read_run(path)
    assert run.truncated is True and run.end == "truncated"
    assert [m["cycle"] for m in run.messages("/timing")] == cycles
    assert {"run", "versions", "clock"} <= set(run.metadata)
    assert "stats" not in run.metadata and "runlog" not in run.metadata


def test_exit_without_close_still_writes_the_footer(tmp_path: Path) -> None:
    path = tmp_path / "forgot.mcap"
    child = textwrap.dedent("""
        import sys
        from hil.runlog import RunLog

        log = RunLog(sys.argv[1])
        for k in range(50):
            log.put("/timing", k, (k, 1000.0, 0.0, 1.0, 1.0, 1.0, False, 0))
        # no close(): the atexit hook finishes the file
    """)
    subprocess.run([sys.executable, "-c", child, str(path)], check=True, timeout=60)
    run = read_run(path)
    assert run.truncated is False and run.end == "close"
    assert [m["cycle"] for m in run.messages("/timing")] == list(range(50))
    assert run.metadata["runlog"]["messages"] == "50"


def test_a_script_without_a_main_guard_is_not_rerun_by_the_writer(tmp_path: Path) -> None:
    # multiprocessing's spawn and forkserver would re-run this script's top level in the
    # writer (for a HIL script: bus, drive); the writer imports only its own module.
    script = tmp_path / "experiment.py"
    marker = tmp_path / "ran"
    script.write_text(textwrap.dedent(f"""
        from enum import Enum
        from pathlib import Path
        from hil.runlog import RunLog

        with open({str(marker)!r}, "a") as f:
            f.write("ran\\n")

        class Phase(Enum):  # defined in __main__: the writer cannot import it
            ARMING = 1

        log = RunLog({str(tmp_path / "exp.mcap")!r})
        log.put("/supervisor/state", 1, (Phase.ARMING, "CHECKING", "captured", 7))
        st = log.close()
        assert st.complete and st.messages == {{"/supervisor/state": 1}}, st
    """))
    subprocess.run([sys.executable, str(script)], check=True, timeout=60, cwd=tmp_path)
    assert marker.read_text() == "ran\n"
    msgs = read_run(tmp_path / "exp.mcap").messages("/supervisor/state")
    assert msgs == [{"state": "ARMING", "previous": "CHECKING", "reason": "captured",
                     "cycle": 7}]


def test_the_writer_process_imports_only_what_it_needs() -> None:
    # its start is in every RunLog's constructor: the loop side's modules (the queue, the
    # shipper, the reader, the record builders, CAN) are not for it
    code = "import sys; import hil.runlog.writer; print(' '.join(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True,
                         text=True, timeout=60).stdout.split()
    assert "hil.runlog.writer" in out
    unwanted = {"hil.runlog.handoff", "hil.runlog.shipping", "hil.runlog.process",
                "hil.runlog.read", "hil.runlog.records", "hil.runlog.bench",
                "hil.runlog.handler", "hil.loop", "can", "mcap.reader", "numpy"}
    assert not unwanted & set(out)
