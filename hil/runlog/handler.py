"""Python ``logging`` into a run log: :class:`RunLogHandler`."""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING

from hil.runlog.channels import foxglove_level
from hil.runlog.records import supervisor_log

if TYPE_CHECKING:  # for the annotation only
    from hil.runlog.handoff import RunLog


class RunLogHandler(logging.Handler):
    """A ``logging`` handler that sends records to a run log's ``foxglove.Log`` channel.

    Python levels map to ``foxglove.LogLevel`` (DEBUG 1 ... CRITICAL 5). The message is
    formatted on the calling thread (events, not per-cycle data), and timed with the
    log's time base.

    Args:
        log: the run log.
        topic: the channel, ``/supervisor/log`` by default (another must have its fields).
        name: the Log ``name``; default the logger's name.
    """

    def __init__(self, log: RunLog, topic: str = "/supervisor/log",
                 name: str | None = None, level: int = logging.NOTSET) -> None:
        super().__init__(level)
        self._runlog = log
        self._topic = topic
        self._name = name

    def emit(self, record: logging.LogRecord) -> None:
        """Hand the record to the run log (never blocks)."""
        try:
            msg = self.format(record)
            self._runlog.put(self._topic, self._runlog.now_ns(), supervisor_log(
                level=foxglove_level(record.levelno), message=msg,
                name=self._name or record.name, file=record.pathname, line=record.lineno,
            ))
        except Exception:
            self.handleError(record)
