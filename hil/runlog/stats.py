"""What the run log did: :class:`RunStats`, and the loop side's share of it.

The writer process knows the messages it wrote; the loop's process knows what it dropped
and how long shipping held its GIL (:class:`ParentCounts`, sent with the close message).
The writer joins the two into the ``runlog`` metadata record and the :class:`RunStats`
that :meth:`RunLog.close <hil.runlog.RunLog.close>` returns.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path


@dataclass(frozen=True)
class RunStats:
    """What the logger did, as known at :meth:`RunLog.close <hil.runlog.RunLog.close>`.

    Attributes:
        path: the file.
        messages: topic → messages written (for a writer that died: those flushed).
        dropped: topic → records dropped because the queue was full, the writer had died,
            or the log was closing.
        high_water: the most records seen queued: waiting in the parent plus handed to the
            writer process and not yet written (sampled every shipper wake-up).
        capacity: the queue bound (``max_queue``).
        encode_errors: records that did not fit their channel (or named no channel).
        first_encode_error: the first such error, or None.
        writer_error: why the writer process died or the file could not be finished, or
            None.
        flushes: chunk flushes (time- or close-triggered).
        writer_cpu_us_per_message: the writer process's CPU time per message written, µs
            (unpickling, encoding, MCAP records, compression, flushes, idle polling).
        complete: True when the footer and summary were written.
        shipper_cpu_us_per_record: CPU time of the shipper thread in the loop's process
            per record shipped, µs (conversion, pickling, pipe writes).
        shipper_hold_p99_us, shipper_hold_max_us: how long one shipper step held the loop
            process's GIL (popping, converting and pickling one batch), p99 and maximum
            over the last 10 000 steps, µs: what logging can add to a wake-up of the loop
            thread (the OS descheduling the shipper in a step counts too).
        writer_priority: "" if the writer kept its scheduling policy while the loop ran
            (a SCHED_IDLE writer is raised for the final drain at close, not said here);
            else what happened: raised when it fell behind, or could not be.
        held_back_s: how long blocking ships (lockstep) waited for the writer to work
            off a backlog beyond ``max_backlog`` records, s (the loop going no faster than
            its log, so that neither process holds more).
        end: how the file ended: ``"close"`` (:meth:`~hil.runlog.RunLog.close`),
            ``"parent-eof"`` (the writer finished it after its parent died; the parent's
            counts, drops and high water, are then unknown and 0), or ``""`` (not
            finished).
    """

    path: Path
    messages: dict[str, int]
    dropped: dict[str, int]
    high_water: int
    capacity: int
    encode_errors: int
    first_encode_error: str | None
    writer_error: str | None
    flushes: int
    writer_cpu_us_per_message: float
    complete: bool
    shipper_cpu_us_per_record: float = 0.0
    end: str = ""
    shipper_hold_p99_us: float = 0.0
    shipper_hold_max_us: float = 0.0
    writer_priority: str = ""
    held_back_s: float = 0.0

    @property
    def total_messages(self) -> int:
        """Messages written over all topics."""
        return sum(self.messages.values())

    @property
    def total_dropped(self) -> int:
        """Records dropped over all topics."""
        return sum(self.dropped.values())

    def as_metadata(self) -> dict[str, str]:
        """A str → str map for the ``runlog`` metadata record."""
        out = {
            "end": self.end,
            "messages": str(self.total_messages),
            "dropped": str(self.total_dropped),
            "queue_high_water": str(self.high_water),
            "queue_capacity": str(self.capacity),
            "encode_errors": str(self.encode_errors),
            "flushes": str(self.flushes),
            "writer_cpu_us_per_message": f"{self.writer_cpu_us_per_message:.3f}",
            "shipper_cpu_us_per_record": f"{self.shipper_cpu_us_per_record:.3f}",
            "shipper_hold_p99_us": f"{self.shipper_hold_p99_us:.1f}",
            "shipper_hold_max_us": f"{self.shipper_hold_max_us:.1f}",
            "held_back_s": f"{self.held_back_s:.3f}",
        }
        if self.first_encode_error:
            out["first_encode_error"] = self.first_encode_error
        if self.writer_error:
            out["writer_error"] = self.writer_error
        for topic, n in sorted(self.messages.items()):
            out[f"messages{topic}"] = str(n)
        for topic, n in sorted(self.dropped.items()):
            out[f"dropped{topic}"] = str(n)
        return out


@dataclass(frozen=True)
class ParentCounts:
    """The parent's side of the statistics, sent with the close message."""

    dropped: dict[str, int] = field(default_factory=dict)
    high_water: int = 0
    capacity: int = 0
    encode_errors: int = 0
    first_encode_error: str | None = None
    shipper_cpu_us_per_record: float = 0.0
    shipper_hold_us: tuple[float, float] = (0.0, 0.0)  # p99, max
    held_back_s: float = 0.0
