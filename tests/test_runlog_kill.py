"""A SIGKILL'd run keeps everything but its last flush window, readable without a footer.

A child process logs at 1 kHz and prints, after each cycle's hand-off, the cycle index and
the log time it used. The parent kills it with SIGKILL once it has logged for a while,
then reads what the child printed up to its death: the last printed log time ``t_last``
is (within one pipe write) the child's time at the kill, *on the log's own time scale*,
so no clock is compared across processes.

The bound, derived from the logger's parameters: a record handed over at t is taken off
the queue within ``poll_interval_s`` (10 ms) and sits in the open chunk until the next
time-triggered flush, at most ``flush_interval_s`` (50 ms) later; a flush closes the chunk
and writes it to the kernel, which keeps it across a SIGKILL. So everything logged up to
``t_last - (flush + poll)`` = 60 ms must be in the file. We allow another 140 ms for a
loaded CI machine (the writer thread may be descheduled), i.e. a 200 ms bound.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

from mcap.exceptions import EndOfFile
from mcap.reader import NonSeekingReader

from hil.runlog import read_run

FLUSH_S = 0.05
POLL_S = 0.01
SLACK_S = 0.14
BOUND_NS = int((FLUSH_S + POLL_S + SLACK_S) * 1e9)  # 200 ms
RUN_BEFORE_KILL_NS = 400_000_000

CHILD = textwrap.dedent(f"""
    import sys, time
    from controller.contract import Command
    from hil.runlog import RunLog

    log = RunLog(sys.argv[1], flush_interval_s={FLUSH_S}, poll_interval_s={POLL_S},
                 fsync_interval_s=None)
    cmd = Command(*([0.5] * 14), False)
    frame = (0.0, 0x181, False, 8, bytes(range(8)), False, False)
    out = sys.stdout
    t0 = time.perf_counter()
    k = 0
    while True:
        rest = t0 + k * 1e-3 - time.perf_counter()
        if rest > 0:
            time.sleep(rest)
        t = time.perf_counter_ns()
        log.put("/timing", t, (k, 1000.0, 0.0, 10.0, 20.0, 5.0, False, 0))
        log.put("/controller", t, cmd)
        log.put("/can/rx", t, frame)
        out.write(f"{{k}} {{log.epoch_ns(t)}}\\n")
        out.flush()
        k += 1
""")


def _parse(lines: list[str]) -> list[tuple[int, int]]:
    out = []
    for line in lines:
        parts = line.split()
        if len(parts) == 2 and all(p.isdigit() for p in parts):  # a torn last line is skipped
            out.append((int(parts[0]), int(parts[1])))
    return out


def test_sigkill_loses_at_most_the_last_flush_window(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(path)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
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
            raise AssertionError(f"child exited early: {proc.stderr.read() if proc.stderr else ''}")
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

    # Read as a stream: the file has no summary or footer.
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
            pass  # the end of the last complete record: expected for a killed run
    assert timing, "nothing of the run reached the file"
    cycles = [c for c, _ in timing]
    assert cycles == list(range(len(cycles))), "the kept part must be contiguous from cycle 0"
    k_file, t_file = timing[-1]
    assert k_file <= k_last and t_file <= t_last
    lost_ns = t_last - t_file
    assert lost_ns <= BOUND_NS, (
        f"lost the last {lost_ns / 1e6:.1f} ms of the run (bound {BOUND_NS / 1e6:.0f} ms): "
        f"file ends at cycle {k_file}, the child had handed over cycle {k_last}"
    )
    # Every cycle's records go in together; a chunk boundary can split one cycle.
    assert abs(counts["/controller"] - len(cycles)) <= 1
    assert abs(counts["/can/rx"] - len(cycles)) <= 1

    run = read_run(path)
    assert run.truncated is True
    assert [m["cycle"] for m in run.messages("/timing")] == cycles
    assert run.times("/timing") == [t for _, t in timing]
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
    assert run.truncated is False
    assert [m["cycle"] for m in run.messages("/timing")] == list(range(50))
    assert run.metadata["runlog"]["messages"] == "50"
