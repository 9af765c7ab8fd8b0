"""The MCAP run log: one file per run, encoded and written by a process of its own.

The control loop hands each record over with :meth:`RunLog.put`, which appends a tuple to
a ``collections.deque`` and returns: no encoding, no I/O, no lock, no wake-up call
(~0.15 µs). The loop's process then pickles what is queued and writes it to a pipe,
either on a shipper thread or on the loop's own thread between cycles
(:mod:`hil.runlog.handoff`, :mod:`hil.runlog.shipping`). A writer process
(:mod:`hil.runlog.writer`, started and watched by :mod:`hil.runlog.process`) reads the
pipe, encodes JSON by the channel table (:mod:`hil.runlog.channels`, a generated encoder
per channel: :mod:`hil.runlog.encode`) and writes MCAP (:mod:`hil.runlog.mcap_writer`).
:func:`read_run` (:mod:`hil.runlog.read`) reads a run back, also a truncated one.

Records are plain tuples in their channel's field order, built by name with the
builders of :mod:`hil.runlog.records` (``measurement(theta=..., ...)``).

The modules:

========================  ===================================================================
``channels``              the channel table: :class:`Kind`, :class:`Field`,
                          :class:`ChannelSpec`, :data:`CHANNELS`
``records``               one keyword-only record builder per channel, from the table
``encode``                :class:`~hil.runlog.encode.ChannelCodec` and the generated encoders
``handoff``               :class:`RunLog` in the loop's process: ``put``, the queue, close
``shipping``              when and how the queue's records go onto the writer's pipe
``process``               the writer process seen from the loop's process: start, status, end
``scheduling``            the writer's CPU: SCHED_IDLE, and the lift when it starves
``wire``                  what crosses between the two processes (messages, counters, config)
``writer``                the writer process itself
``mcap_writer``           the small chunked MCAP writer it uses
``read``                  :func:`read_run`, :class:`RunData`
``files``, ``metadata``   run file names; the metadata a run log writes about itself
``stats``, ``errors``     :class:`RunStats`; :class:`RunLogError`
``handler``               :class:`RunLogHandler`, ``logging`` to ``/supervisor/log``
``bench``                 ``hil bench --only logging`` (not imported by the rest)
========================  ===================================================================

The package imports its modules when a name is first used (PEP 562): the writer process
imports ``hil.runlog.writer``, and with it this package, and must not pay for the loop
side's modules (nor the loop for the reader's).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from hil.runlog.channels import CHANNELS as CHANNELS
    from hil.runlog.channels import ChannelSpec as ChannelSpec
    from hil.runlog.channels import Field as Field
    from hil.runlog.channels import Kind as Kind
    from hil.runlog.channels import LogLevel as LogLevel
    from hil.runlog.channels import channel_table as channel_table
    from hil.runlog.channels import foxglove_level as foxglove_level
    from hil.runlog.errors import RunLogError as RunLogError
    from hil.runlog.files import default_run_path as default_run_path
    from hil.runlog.files import unique_path as unique_path
    from hil.runlog.handler import RunLogHandler as RunLogHandler
    from hil.runlog.handoff import RunLog as RunLog
    from hil.runlog.metadata import versions as versions
    from hil.runlog.read import RunAttachment as RunAttachment
    from hil.runlog.read import RunData as RunData
    from hil.runlog.read import RunFileError as RunFileError
    from hil.runlog.read import read_run as read_run
    from hil.runlog.stats import RunStats as RunStats

#: Public name → the module that defines it.
_HOME: dict[str, str] = {
    "CHANNELS": "channels",
    "ChannelSpec": "channels",
    "Field": "channels",
    "Kind": "channels",
    "LogLevel": "channels",
    "channel_table": "channels",
    "foxglove_level": "channels",
    "RunLogError": "errors",
    "default_run_path": "files",
    "unique_path": "files",
    "RunLogHandler": "handler",
    "RunLog": "handoff",
    "versions": "metadata",
    "RunAttachment": "read",
    "RunData": "read",
    "RunFileError": "read",
    "read_run": "read",
    "RunStats": "stats",
}

__all__ = sorted(_HOME)


def __getattr__(name: str) -> Any:
    """Import a public name's module on first use (then the name is a plain global)."""
    home = _HOME.get(name)
    if home is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{home}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_HOME))
