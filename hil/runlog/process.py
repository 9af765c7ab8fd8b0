"""The writer process seen from the loop's process: its start, its word, its end.

The writer (:mod:`hil.runlog.writer`) is a fresh interpreter (``subprocess``, fork+exec,
safe in a threaded process) that imports only its own module and what it needs:
``multiprocessing``'s ``spawn`` and ``forkserver`` would re-run the loop script's
``__main__`` in it, which for a HIL script without a main guard means its bus and drive
code. It starts in :class:`~hil.runlog.RunLog`'s constructor (~0.15 s), which returns
once the writer has opened the file. :class:`WriterProcess` starts it, reads its status
messages, knows its shared counters, and says why it died, if it did.

What a SIGKILL loses:

* **of the loop's process** (the parent): the writer sees end of file on its pipe,
  writes everything it had received, a ``runlog`` metadata record with
  ``end = parent-eof`` and the footer: the file is complete (``read_run(...).truncated``
  is False, :attr:`~hil.runlog.RunData.end` is ``"parent-eof"``). Lost are the records
  not yet shipped (at most the last ``poll_interval_s``, 10 ms, plus a batch being
  pickled) and the ``stats`` record (close never ran). Another process forked from the
  loop's (``os.fork``) would hold the pipe open and delay this until it exits.
* **of the writer process**: the file keeps every chunk flushed before, i.e. all but the
  last ``poll_interval_s + flush_interval_s`` (60 ms), has no footer and is read with
  ``NonSeekingReader`` (``truncated`` is True). The loop's process carries on: from then
  on :meth:`RunLog.put <hil.runlog.RunLog.put>` drops (counted), and
  :meth:`RunLog.close <hil.runlog.RunLog.close>` reports the death in
  :attr:`RunStats.writer_error <hil.runlog.RunStats.writer_error>`, with the messages
  known to be in the file.

Ctrl-C and SIGTERM to the process group do not stop the writer (it ignores both): the
loop's process closes the log, or dies and the writer finishes the file.
"""

from __future__ import annotations

import contextlib
import logging
import os
import pickle
import subprocess
import sys
import tempfile
from collections.abc import Callable
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

from hil.runlog.errors import RunLogError
from hil.runlog.stats import ParentCounts, RunStats
from hil.runlog.wire import WriterConfig, dumps, shared_counters
from hil.runlog.writer import BOOT

_log = logging.getLogger(__name__)

#: The pipe buffer the loop's side asks for (Linux).
_PIPE_BYTES = 1 << 20
#: Where this ``hil`` is imported from: the writer imports the same one.
_ROOT = str(Path(__file__).resolve().parents[2])


def _enlarge_pipe(fd: int) -> None:
    """Ask for a 1 MiB pipe buffer (Linux), so the shipper rarely waits on a write."""
    import fcntl

    setsz = getattr(fcntl, "F_SETPIPE_SZ", None)
    if setsz is not None:
        with contextlib.suppress(OSError):
            fcntl.fcntl(fd, setsz, _PIPE_BYTES)


class WriterProcess:
    """The writer process, started and waited for until it has opened the file.

    Args:
        cfg: its configuration (sent as the first data-pipe message).
        slots: shared counter slots (:data:`~hil.runlog.wire.SLOT_CHANNELS` + channels).
        timeout_s: how long to wait for it to open the file, s.
        path: the run's file (for messages).
        on_gone: called when it is found dead or failed (before anything else is done).

    Raises:
        RunLogError: it cannot start, or did not open the file (the message says why).
    """

    def __init__(self, cfg: WriterConfig, slots: int, timeout_s: float, path: Path,
                 on_gone: Callable[[], None]) -> None:
        self.path = path
        self._on_gone = on_gone
        #: why it stopped (it died or failed), or None while it runs
        self.dead: str | None = None
        #: its statistics, once it has closed the file
        self.final: RunStats | None = None
        #: the log gave up on it (killed): nobody waits for its close any longer
        self.abandoned = False
        self._shared: memoryview | None = None
        self._counts_at_release: list[int] = []
        self._start(cfg, slots, timeout_s)

    def _start(self, cfg: WriterConfig, slots: int, timeout_s: float) -> None:
        shm = tempfile.TemporaryFile()  # noqa: SIM115 - kept open with the mapping
        shm.truncate(8 * slots)
        data_r, data_w = os.pipe()
        status_r, status_w = os.pipe()
        _enlarge_pipe(data_w)
        args = [_ROOT, str(data_r), str(status_w), str(shm.fileno()), str(slots)]
        try:
            popen = subprocess.Popen(
                [sys.executable, "-c", BOOT, *args],
                pass_fds=(data_r, status_w, shm.fileno()), stdin=subprocess.DEVNULL,
            )
        except OSError as e:
            os.close(data_w)  # data_r and status_w are closed below
            os.close(status_r)
            shm.close()
            raise RunLogError(f"{self.path}: cannot start the run log's writer process "
                              f"({sys.executable}): {e}") from e
        finally:
            with contextlib.suppress(OSError):
                os.close(data_r)
            with contextlib.suppress(OSError):
                os.close(status_w)
        self.popen = popen
        #: the data pipe's writing end (see :mod:`hil.runlog.wire`)
        self.data = Connection(data_w, readable=False)
        self._status = Connection(status_r, writable=False)
        self._shm_file = shm
        self._shm, self._shared = shared_counters(shm.fileno(), slots)
        self._await_open(cfg, timeout_s)

    def _await_open(self, cfg: WriterConfig, timeout_s: float) -> None:
        """Send the configuration, wait for "opened"; else end the process and say why."""
        popen = self.popen
        try:
            self.data.send_bytes(pickle.dumps(cfg, protocol=pickle.HIGHEST_PROTOCOL))
            reply = self._status.recv() if self._status.poll(timeout_s) else None
        except (EOFError, OSError):
            reply = ("died",)
        except BaseException:  # e.g. Ctrl-C while waiting: no writer may be left behind
            popen.kill()
            popen.wait()
            self.release()
            raise
        if reply is not None and reply[0] == "opened":
            return
        if reply is None or reply[0] != "died":
            popen.kill()
        try:
            code = popen.wait(10.0)
        except subprocess.TimeoutExpired:
            popen.kill()
            code = popen.wait()
        self.release()
        if reply is None:
            raise RunLogError(f"{self.path}: the writer process did not open the file within "
                              f"{timeout_s} s")
        if reply[0] == "error":
            raise RunLogError(str(reply[1]))
        raise RunLogError(f"{self.path}: the run log's writer process exited with code {code} "
                          "before opening the file (see its stderr)")

    @property
    def pid(self) -> int:
        """The writer process's pid."""
        pid: int = self.popen.pid
        return pid

    def counter(self, slot: int) -> int:
        """A shared counter (:mod:`hil.runlog.wire`); after :meth:`release`, its last
        value."""
        shared = self._shared
        return int(shared[slot]) if shared is not None else self._counts_at_release[slot]

    def poll_status(self) -> None:
        """Handle every status message waiting (never blocks)."""
        st = self._status
        try:
            while st.poll(0):
                self._on_status(st.recv())
        except (EOFError, OSError):
            self.gone(None)

    def _on_status(self, msg: tuple[Any, ...]) -> None:
        kind = msg[0]
        if kind == "warning":
            _log.warning("run log %s: %s", self.path.name, msg[1])
        elif kind == "failed":
            self.gone(f"the writer process failed: {msg[1]}")
        elif kind == "closed":
            self.final = msg[1]
        else:  # pragma: no cover - the writer sends no other kind
            _log.error("run log %s: unexpected message from the writer: %r", self.path, msg)

    def gone(self, why: str | None, alive: str = "the writer process died") -> None:
        """The writer process died or failed: from now on everything is dropped. With no
        ``why``, the reason is its exit code, or ``alive`` if it has not exited within 1 s."""
        self._on_gone()
        if self.dead is not None:
            return
        if why is None:
            try:
                code = self.popen.wait(1.0)
            except subprocess.TimeoutExpired:
                code = None
            why = alive if code is None else f"the writer process died (exit code {code})"
        self.dead = why
        _log.error("run log %s: %s; nothing more is logged, the file keeps what was flushed",
                   self.path, why)

    def send_close(self, stats: dict[str, str] | None, counts: ParentCounts) -> None:
        """Send the close message: the caller's ``stats`` record and the loop side's
        counts (then :meth:`wait_closed`)."""
        try:
            self.data.send_bytes(dumps(0, ("close", stats, counts)))
        except OSError:
            self.gone(None)

    def wait_closed(self) -> None:
        """Wait for :attr:`final`, the writer's death, or :meth:`abandon`."""
        while self.dead is None and self.final is None and not self.abandoned:
            try:
                if self._status.poll(0.05):
                    self._on_status(self._status.recv())
            except (EOFError, OSError):
                self.gone(None)

    def abandon(self) -> None:
        """Give up on it: kill it (the file is left without a footer)."""
        self.abandoned = True
        self.popen.kill()

    def end(self) -> None:
        """Close the data pipe (a writer that never got the close message then finishes
        the file by itself), wait for the process to exit (10 s, then kill it), release
        the pipes and counters."""
        with contextlib.suppress(OSError):
            self.data.close()
        try:
            self.popen.wait(10.0)
        except subprocess.TimeoutExpired:
            self.popen.kill()
            self.popen.wait(10.0)
        self.release()

    def release(self) -> None:
        """Close the pipes and the shared counters (the counters are copied first)."""
        for conn in (self.data, self._status):
            with contextlib.suppress(OSError):
                conn.close()
        if self._shared is not None:
            self._counts_at_release = list(self._shared)
            self._shared.release()
            self._shared = None
            self._shm.close()
            self._shm_file.close()
