"""A minimal host-side peer, for tests, benchmarks and smoke runs of the rig.

Not the bridge (that is ``hil``): no controller, no supervisor. It does what the host
loop does on the bus, with the same drivers code: SYNC and CURRENT_CMD out with its own
alive counter, every received frame judged by a :class:`~drivers.frames.FrameReceiver`
(so faults land in its :class:`~drivers.e2e.LinkHealth`), and the three checks the E2E
layer cannot make, which the host must make too:

* **SYNC_CYCLE**: the ENCODER answering SYNC(k) must carry k. A delayed or stray
  sample carries another cycle (``sync_mismatch``); a cycle whose answer never came
  is ``missing`` (counted when the next SYNC goes out).
* **frozen sample**: counts that do not change at all while the pendulum moves. Each
  answer with both counts equal to the previous answer's adds to ``repeats``; a run of
  ``frozen_after`` equal answers in a row counts one ``frozen`` detection. A moving
  rig at the bundled resolutions (0.63 mrad, 1 µm per count) changes its counts every
  period, so a long run means a frozen sensor (a balanced pendulum at rest is the
  one honest exception: a host should then also look at the commanded current).
* **STALE_SAMPLE**: an honest sensor that could not sample sets it (``stale``).
"""

from __future__ import annotations

import itertools
import os
import time
from typing import TYPE_CHECKING, Any

import can

from drivers.codec import DriveSessionFrame, DriveStatusFrame, EncoderFrame, EstopFrame, Frame
from drivers.frames import FrameReceiver, FrameTransmitter, make_message
from drivers.protocol import (
    ESTOP_DRIVE_ID,
    ESTOP_HOST_ID,
    SYNC_CYCLE_MODULO,
    EncoderStatus,
    EstopReason,
)
from drivers.secoc import HostAuth

if TYPE_CHECKING:
    from virtual_rig.profiles import RigProfile

_STALE = int(EncoderStatus.STALE_SAMPLE)


class HostProbe:
    """SYNC / CURRENT_CMD / ESTOP_HOST out; ENCODER, DRIVE_STATUS, ESTOP_DRIVE judged.

    Args:
        bus: the host's bus (not owned).
        frozen_after: equal answers in a row that count as a frozen sensor.
        keep: keep every received frame in :attr:`received`, with the cycle it came in.
        auth: tag CURRENT_CMD and ESTOP_HOST for the session DRIVE_SESSION announces
            (:class:`drivers.secoc.HostAuth`), or None (tags 0).

    Attributes:
        health: receive counts (the host's ``LinkHealth``).
        cycle: the last SYNC's cycle number (unwrapped; -1 before the first).
        encoder: the ENCODER answering the last SYNC, or None yet.
        status: the latest valid DRIVE_STATUS, or None.
        answered, missing, sync_mismatch, repeats, frozen, stale, drive_estops: counts
            (see the module docstring).
        tx_failed: sends the bus refused.
        received: ``(cycle, frame)`` of every received frame, if ``keep``.
        sent: every frame sent, if ``keep``.
    """

    def __init__(self, bus: can.BusABC, *, frozen_after: int = 20, keep: bool = False,
                 auth: HostAuth | None = None) -> None:
        self.bus = bus
        self.auth = auth
        self.sent: list[can.Message] | None = [] if keep else None
        self.received: list[tuple[int, can.Message]] | None = [] if keep else None
        self.frozen_after = frozen_after
        self._tx = FrameTransmitter()
        self._rx = FrameReceiver(["ENCODER", "DRIVE_STATUS", "ESTOP_DRIVE", "ESTOP_BUTTON",
                                  "DRIVE_SESSION"])
        self.health = self._rx.health
        self.cycle = -1
        self.encoder: EncoderFrame | None = None
        self._answer_cycle = -1
        self.status: DriveStatusFrame | None = None
        self.estops: list[EstopFrame] = []
        self._last_counts: tuple[int, int] | None = None
        self._run = 0
        self.answered = 0
        self.missing = 0
        self.sync_mismatch = 0
        self.repeats = 0
        self.frozen = 0
        self.stale = 0
        self.drive_estops = 0
        self.tx_failed = 0

    def _send(self, msg: can.Message) -> bool:
        if self.sent is not None:
            self.sent.append(msg)
        try:
            self.bus.send(msg)
        except can.CanError:
            self.tx_failed += 1
            return False
        return True

    def sync(self) -> int:
        """Send SYNC for the next cycle.

        Returns:
            The cycle number (unwrapped; the frame carries it modulo 256).
        """
        if self.cycle >= 0 and self.encoder_for(self.cycle) is None:
            self.missing += 1
        self.cycle += 1
        self._send(self._tx.sync(self.cycle))
        return self.cycle

    def command(
        self,
        current_mA: int = 0,
        *,
        enable: bool = False,
        quick_stop: bool = False,
        fault_reset: bool = False,
        switch_on: bool | None = None,
    ) -> None:
        """Send one CURRENT_CMD (the host's counter and CRC).

        ``switch_on`` None means "as ``enable``": ``enable=True`` is then CiA 402's enable
        operation (SWITCH_ON=1, ENABLE=1), the default the shutdown command;
        ``switch_on=True`` alone is the switch-on step.
        """
        msg, _ = self._tx.current_cmd(enable, quick_stop, fault_reset, current_mA,
                                      switch_on=enable if switch_on is None else switch_on)
        if self.auth is not None:
            msg = make_message(msg.arbitration_id, self.auth.sign_current_cmd(bytes(msg.data)))
        self._send(msg)

    def estop(self, reason: int = EstopReason.OPERATOR) -> None:
        """Send one ESTOP_HOST."""
        msg, _ = self._tx.estop(ESTOP_HOST_ID, int(reason))
        if self.auth is not None:
            msg = make_message(ESTOP_HOST_ID, self.auth.sign_estop(bytes(msg.data)))
        self._send(msg)

    def encoder_for(self, cycle: int) -> EncoderFrame | None:
        """The accepted ENCODER answering ``cycle``, if it came."""
        enc = self.encoder
        if enc is not None and self._answer_cycle == cycle:
            return enc
        return None

    def on_frame(self, msg: can.Message) -> Frame | None:
        """Judge one received frame and update the checks; returns it if accepted."""
        if self.received is not None:
            self.received.append((self.cycle, msg))
        frame = self._rx.receive(msg)
        if isinstance(frame, EncoderFrame):
            self._on_encoder(frame)
        elif isinstance(frame, DriveStatusFrame):
            self.status = frame
        elif isinstance(frame, DriveSessionFrame):
            if self.auth is not None:
                self.auth.learn(frame.nonce)
        elif isinstance(frame, EstopFrame):
            self.estops.append(frame)
            if msg.arbitration_id == ESTOP_DRIVE_ID:
                self.drive_estops += 1
        return frame

    def _on_encoder(self, frame: EncoderFrame) -> None:
        if frame.cycle != self.cycle % SYNC_CYCLE_MODULO:
            self.sync_mismatch += 1
            return
        self.encoder = frame
        self._answer_cycle = self.cycle
        self.answered += 1
        if frame.status & _STALE:
            self.stale += 1
        counts = (frame.angle_counts, frame.cart_counts)
        if counts == self._last_counts:
            self.repeats += 1
            self._run += 1
            if self._run == self.frozen_after:
                self.frozen += 1
        else:
            self._run = 0
        self._last_counts = counts

    def drain(self) -> list[Frame]:
        """Read and judge every frame waiting now (``recv(0)``); returns the accepted."""
        out: list[Frame] = []
        msg = self.bus.recv(0)
        while msg is not None:
            frame = self.on_frame(msg)
            if frame is not None:
                out.append(frame)
            msg = self.bus.recv(0)
        return out

    def wait_encoder(self, timeout: float) -> EncoderFrame | None:
        """Receive until the answer to the last SYNC arrives or ``timeout`` s pass
        (for a rig in another process or thread); other frames are judged on the way."""
        deadline = time.monotonic() + timeout
        while True:
            found = self.encoder_for(self.cycle)
            if found is not None:
                return found
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            msg = self.bus.recv(left)
            if msg is not None:
                self.on_frame(msg)


class LockstepSession:
    """A rig and a :class:`HostProbe` on one in-process ``virtual`` bus, in lockstep.

    The seam the host loop uses, in its smallest form: send, then ``rig.service()``,
    then read what the rig answered with ``recv(0)``.

    Args:
        profile: rig profile (name, path or :class:`RigProfile`).
        channel: virtual bus channel name (default: a fresh unique one).
        host_auth: the probe's authentication (see :class:`HostProbe`), or None.
        **rig_options: passed to :class:`~virtual_rig.rig.VirtualRig` (``faults``,
            ``seed``, ``initial``, ``scenario``, ``period``, ``auth_key``, ...).

    Attributes:
        rig: the rig (it owns its bus).
        probe: the host side.
        host_bus: the probe's bus.
    """

    _channels = itertools.count()

    def __init__(
        self, profile: RigProfile | str = "rig", *, channel: str | None = None,
        host_auth: HostAuth | None = None, **rig_options: Any
    ) -> None:
        from virtual_rig.rig import VirtualRig

        name = channel or f"virtual_rig-session-{os.getpid()}-{next(self._channels)}"
        self.host_bus = can.Bus(interface="virtual", channel=name, ignore_config=True)
        rig_bus = can.Bus(interface="virtual", channel=name, ignore_config=True)
        try:
            self.rig = VirtualRig(rig_bus, profile, own_bus=True, **rig_options)
        except BaseException:
            rig_bus.shutdown()
            self.host_bus.shutdown()
            raise
        self.channel = name
        self.probe = HostProbe(self.host_bus, auth=host_auth)

    def cycle(
        self,
        current_mA: int = 0,
        *,
        enable: bool = False,
        quick_stop: bool = False,
        fault_reset: bool = False,
        command: bool = True,
        switch_on: bool | None = None,
    ) -> EncoderFrame | None:
        """One control cycle: SYNC, the rig answers, CURRENT_CMD (unless ``command`` is
        False; flags as :meth:`HostProbe.command`), the rig takes it.

        Returns:
            The ENCODER answering this cycle's SYNC, or None if none came.
        """
        probe, rig = self.probe, self.rig
        k = probe.sync()
        rig.service()
        probe.drain()
        if command:
            probe.command(current_mA, enable=enable, quick_stop=quick_stop,
                          fault_reset=fault_reset, switch_on=switch_on)
            rig.service()
            probe.drain()
        return probe.encoder_for(k)

    def enable(self) -> None:
        """The CiA 402 enable sequence, one cycle a step: shutdown, switch on, enable
        operation (a SWITCH_ON_DISABLED drive is OPERATION_ENABLED after it)."""
        self.cycle()
        self.cycle(switch_on=True)
        self.cycle(enable=True)

    def run(self, cycles: int, current_mA: int = 0, *, enable: bool = False) -> None:
        """``cycles`` cycles with the same command."""
        for _ in range(cycles):
            self.cycle(current_mA, enable=enable)

    def close(self) -> None:
        """Shut both buses down."""
        self.rig.close()
        self.host_bus.shutdown()

    def __enter__(self) -> LockstepSession:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
