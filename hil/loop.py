"""The fixed-rate bridge loop: read → update → write, once per period (DESIGN.md).

Per cycle:

1. wait for the deadline (:mod:`hil.clock`);
2. send SYNC(k); in lockstep with an in-process rig, let the rig answer (``peer.service``);
3. take the ENCODER frame answering SYNC(k), or time out; every other frame on the way
   (DRIVE_STATUS, ESTOP_*) is judged and dispatched; bad frames are counted, never raised;
4. decode, check and convert counts to SI (``drivers`` calibration);
5. estimate and control (only while the supervisor lets the controller run);
6. supervise (:mod:`hil.supervisor`), which can trip in this very cycle;
7. limit (:mod:`hil.limits`) and send CURRENT_CMD (and ESTOP_HOST on a trip);
8. hand the cycle's records to the logger (a deque append each), and ship them to the
   writer process if the logger lets the loop do that (``RunLog(shipper="caller")``).

Each phase is timed. A late cycle counts its missed periods and the clock skips ahead.
Whatever ends the run (its duration, a stop request, a signal, an exception), the loop
ends in ``finally`` with zero current and the drive disabled, and the log closed.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import queue
import statistics
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

import can

from controller.base import ControllerBase
from controller.contract import Command, Measurement
from controller.observer import TanhGains, TanhTD
from drivers.busload import frame_bits
from drivers.calibration import RigCalibration, amps_to_mA
from drivers.codec import EncoderFrame, EstopFrame
from drivers.drive import DriveAdapter
from drivers.e2e import LinkHealth
from drivers.frames import FrameReceiver, FrameTransmitter
from drivers.protocol import (
    BITRATE,
    DRIVE_STATUS_ID,
    ENCODER_ID,
    ESTOP_HOST_ID,
    DriveState,
    EncoderStatus,
)
from hil.clock import Clock, Tick
from hil.limits import CommandLimiter
from hil.runlog.records import (
    can_frame_of,
    command,
    controller_record,
    measurement,
    supervisor_log,
    supervisor_state,
    timing,
)
from hil.supervisor import Decision, Event, Observation, State, Supervisor, Trip

#: How an operator command is written to ``/supervisor/log`` (replay reads it back).
OPERATOR_PREFIX = "operator: "

#: Encoder status bits that make a sample unusable (its value is not a valid reading).
INVALID_SAMPLE = int(EncoderStatus.ANGLE_ERROR | EncoderStatus.CART_ERROR
                     | EncoderStatus.CART_NOT_REFERENCED | EncoderStatus.STALE_SAMPLE)

#: The host's receive path listens to these (DRIVE_STATUS goes to the drive adapter).
HOST_RX = ("ENCODER", "ESTOP_BUTTON", "ESTOP_DRIVE")


class BusLike(Protocol):
    """What the loop needs of a bus: python-can's ``send`` and ``recv``."""

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Send one frame."""
        ...

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """The next received frame, or None after ``timeout`` s."""
        ...


class Peer(Protocol):
    """An in-process rig stepped inline in lockstep: answer what is on its bus now."""

    def service(self) -> object:
        """Handle every frame waiting on the rig's side of the bus (never blocks)."""
        ...


class Recorder(Protocol):
    """Where cycle records go (``hil.runlog.RunLog`` has this shape). A recorder whose
    ``caller_ships`` attribute is true also has ``ship(block)``, which the loop calls
    after a cycle's command has gone out (every :data:`REALTIME_SHIP_INTERVAL_S` in real
    time, never waiting for a writer that fell behind: ``block=False``; every
    :data:`LOCKSTEP_SHIP_EVERY` cycles in lockstep, where it may wait)."""

    def put(self, topic: str, t_ns: int, record: object) -> None:
        """Hand one record over; must not block."""
        ...


#: In lockstep the loop ships the log's records every this many cycles (one pipe write
#: of ~700 records instead of one per cycle).
LOCKSTEP_SHIP_EVERY = 64
#: In real time it ships about this often, s (every 10 cycles at 1 kHz): one pickle and
#: one pipe write per cycle cost 50-80 µs a cycle on a 2-core VM (the write wakes the
#: writer process on the other CPU); a SIGKILL loses at most this much more.
REALTIME_SHIP_INTERVAL_S = 0.01


#: Returns the rig's true state and disturbance as two plain tuples for the log, or None.
TruthSource = Callable[[], tuple[tuple[float, ...], tuple[float, ...]] | None]


class TxTap:
    """The bus as the drive adapter sees it: every frame it sends is also counted and
    logged by the bridge (``on_tx``) right after it went out; a frame the bus refused is
    reported to ``on_tx_failed`` instead (and the error raised on)."""

    __slots__ = ("_bus", "on_tx", "on_tx_failed", "sent_at")

    def __init__(self, bus: BusLike) -> None:
        self._bus = bus
        self.on_tx: Callable[[can.Message], None] | None = None
        self.on_tx_failed: Callable[[can.Message, BaseException], None] | None = None
        #: ``time.perf_counter()`` when the last frame had been handed to the bus
        self.sent_at = 0.0

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Send through the real bus (python-can's ``BusABC.send`` signature); the frame
        is counted and logged once it went out."""
        try:
            self._bus.send(msg, timeout)
        except BaseException as exc:
            if self.on_tx_failed is not None:
                self.on_tx_failed(msg, exc)
            raise
        self.sent_at = time.perf_counter()
        if self.on_tx is not None:
            self.on_tx(msg)


DriveFactory = Callable[[TxTap], DriveAdapter]


@dataclass
class LoopStats:
    """End-of-run statistics (times in µs unless the name says otherwise). ``enc_to_cmd``
    runs from the ENCODER frame taken (received and judged) to the cycle's command handed
    to the bus (real time only)."""

    cycles: int = 0
    duration_s: float = 0.0
    period_mean_us: float = 0.0
    period_std_us: float = 0.0
    jitter_p50_us: float = 0.0
    jitter_p99_us: float = 0.0
    jitter_max_us: float = 0.0
    enc_to_cmd_p50_us: float = 0.0
    enc_to_cmd_p99_us: float = 0.0
    enc_to_cmd_max_us: float = 0.0
    read_p50_us: float = 0.0
    compute_p50_us: float = 0.0
    write_p50_us: float = 0.0
    log_p50_us: float = 0.0
    overruns: int = 0
    missed_cycles: int = 0
    encoder_timeouts: int = 0
    bus_load: float = 0.0
    bus_bitrate: int = BITRATE
    final_state: str = ""
    trip: str = ""
    trip_detail: str = ""
    cycles_per_s: float = 0.0
    link: dict[str, int] = field(default_factory=dict)

    def as_flat(self) -> dict[str, object]:
        """One level of str → value, for MCAP metadata."""
        d = asdict(self)
        link = d.pop("link")
        d.update({f"link.{k}": v for k, v in link.items()})
        return d


#: How often the safe stop tries to send its disabled, zero-current command.
_FINAL_DISABLE_TRIES = 3

#: worst-case wire bits of a classic frame by payload length (bus load, counted per frame;
#: a longer, FD frame, which the receive path refuses, counts as 8 bytes)
_FRAME_BITS = tuple(frame_bits(n) for n in range(9))


def nearest_rank(sorted_vals: list[float], q: float) -> float:
    """The nearest-rank ``q`` quantile of sorted values (0 for none)."""
    if not sorted_vals:
        return 0.0
    return sorted_vals[min(len(sorted_vals) - 1, math.ceil(q * len(sorted_vals)) - 1)]


class Bridge:
    """The loop. Build it with its parts, then :meth:`run`.

    Args:
        bus: the python-can bus (not owned: the caller shuts it down).
        clock: real-time or lockstep clock (its period is the control period).
        controller: the controller (its ``dt`` must equal the clock period).
        calibration: counts ↔ SI and current ↔ force.
        drive_factory: builds the drive adapter on the bridge's :class:`TxTap` of ``bus``,
            so that its frames are logged too.
        supervisor: the safety supervisor.
        limiter: the command limiter.
        log: where records go, or None.
        peer: an in-process rig stepped inline (lockstep or real time), or None for a rig
            that answers by itself (a real rig, another process).
        truth: the rig's truth for the log (virtual rigs), or None.
        read_timeout: how long to wait for the ENCODER frame in real time, s (default
            half a period).
        rate_gains: TANH tracking-differentiator gains for the supervisor's rate estimates.
        health: where the host's receive path counts (default: the drive adapter's).
        bitrate: the bus's bit rate, bit/s, for the bus load (default the DBC's 1 Mbit/s).
    """

    def __init__(
        self,
        bus: BusLike,
        clock: Clock,
        controller: ControllerBase,
        calibration: RigCalibration,
        drive_factory: DriveFactory,
        supervisor: Supervisor,
        limiter: CommandLimiter,
        log: Recorder | None = None,
        peer: Peer | None = None,
        truth: TruthSource | None = None,
        read_timeout: float | None = None,
        rate_gains: TanhGains | None = None,
        health: LinkHealth | None = None,
        bitrate: int = BITRATE,
    ) -> None:
        if abs(controller.dt - clock.period) > 1e-12:
            raise ValueError(f"controller dt = {controller.dt} s differs from the clock period"
                             f" {clock.period} s")
        self.bus = bus
        self.clock = clock
        self.controller = controller
        self.cal = calibration
        self._tap = TxTap(bus)
        self._tap.on_tx = self._log_tx
        self._tap.on_tx_failed = self._tx_failed
        self._tx_failures = 0
        self.drive = drive_factory(self._tap)
        self.sup = supervisor
        self.limiter = limiter
        self.log = log
        self.peer = peer
        self.truth = truth
        self.period = clock.period
        self.read_timeout = 0.5 * clock.period if read_timeout is None else read_timeout
        self.health = health if health is not None else self.drive.health
        if not bitrate > 0:
            raise ValueError(f"bitrate = {bitrate!r} bit/s: must be > 0")
        self.bitrate = bitrate
        self.rx = FrameReceiver(HOST_RX, health=self.health)
        self.tx = FrameTransmitter()
        gains = rate_gains if rate_gains is not None else controller.td_gains
        # The supervisor's own rate estimates: they run from the first cycle (CHECKING,
        # WAIT_CAPTURE need θ̇ and ẋ before any controller runs) and do not depend on the
        # controller's internals; while it runs this repeats its two TD steps (~1.5 µs).
        self._rate_th = TanhTD(gains, self.period)
        self._rate_x = TanhTD(gains, self.period)
        self.commands: queue.SimpleQueue[str] = queue.SimpleQueue()
        self.stop_event = threading.Event()
        self.stats = LoopStats()
        self.last: dict[str, Any] = {}
        self._bits = 0
        self._drive_mode_enabled = False
        self._t_ns0 = 0
        self._t_ns_cycle = 0
        self._k_last = -1
        #: the clock's time origin of the last run, s (deadline of cycle k = t0 + k·period)
        self.t0 = 0.0

    # -- logging helpers ----------------------------------------------------------------
    def _log_tx(self, msg: can.Message) -> None:
        self._bits += _FRAME_BITS[min(len(msg.data), 8)]
        if self.log is not None:
            # logged at its cycle's time (as /can/rx), with the send time in ``timestamp``
            # on the receive timestamps' base (python-can's virtual bus stamps time.time(),
            # SocketCAN the kernel's realtime clock)
            self.log.put("/can/tx", self._t_ns_cycle, can_frame_of(msg, timestamp=time.time()))

    def _tx_failed(self, msg: can.Message, exc: BaseException) -> None:
        """A frame the bus refused: not logged as sent, not bus load; counted (the
        sender's ``tx_failed``), and the first one of a run said in the log."""
        self._tx_failures += 1
        if self._tx_failures == 1 and self.log is not None:
            self.log.put("/supervisor/log", self._now_ns(), supervisor_log(
                level=3, message=f"send failed: frame {msg.arbitration_id:#x} "
                f"({type(exc).__name__}: {exc}); further failures are only counted (link"
                " tx_failed)", name="bridge", file="hil/loop.py", line=0))

    def _now_ns(self) -> int:
        return int(self.clock.now() * 1e9)

    def _send(self, msg: can.Message) -> bool:
        try:
            self.bus.send(msg)
        except can.CanError as exc:
            self.health.tx_failed += 1
            self._tx_failed(msg, exc)
            return False
        self._log_tx(msg)
        return True

    # -- operator -------------------------------------------------------------------------
    def command(self, what: str) -> None:
        """Queue an operator command for the next cycle: ``arm``, ``stop``, ``reset``."""
        self.commands.put(what)

    def _operator(self, t_ns: int) -> None:
        if self.commands.empty():  # the usual cycle: no exception raised and caught
            return
        while True:
            try:
                what = self.commands.get_nowait()
            except queue.Empty:
                return
            if self.log is not None:  # logged, so that a replay can repeat it
                self.log.put("/supervisor/log", t_ns, supervisor_log(
                    level=2, message=f"{OPERATOR_PREFIX}{what}", name="operator",
                    file="hil/loop.py", line=0))
            if what == "arm":
                self.sup.request_arm()
            elif what == "stop":
                self.sup.request_stop()
            elif what == "reset":
                self.sup.request_reset()

    # -- the run --------------------------------------------------------------------------
    def run(self, duration: float = 0.0,
            on_status: Callable[[dict[str, Any]], None] | None = None,
            status_every: int = 100,
            on_event: Callable[[Event], None] | None = None) -> LoopStats:
        """Run until ``duration`` s have passed (0: until stopped), ``stop_event`` is set,
        or an exception; always end safe. Returns the statistics.

        Raises:
            Whatever ended the run abnormally, after the safe stop.
        """
        clock = self.clock
        period = self.period
        realtime = clock.realtime
        n_cycles = round(duration / period) if duration > 0 else None
        sup = self.sup
        log = self.log
        cal = self.cal
        angle_cal, cart_cal, drive_cal = cal.angle, cal.cart, cal.drive
        controller = self.controller
        limiter = self.limiter
        bus = self.bus
        drive = self.drive
        rx = self.rx
        tap = self._tap
        health = self.health
        peer = self.peer
        truth = self.truth
        perf = time.perf_counter
        ship: Callable[[bool], None] | None = (
            log.ship if log is not None and getattr(log, "caller_ships", False)  # type: ignore[attr-defined]
            else None)
        ship_every = (max(1, round(REALTIME_SHIP_INTERVAL_S / period)) if realtime
                      else LOCKSTEP_SHIP_EVERY)
        logs: list[float] = []
        jitter: list[float] = []
        wakes: list[float] = []
        enc_cmd: list[float] = []
        reads: list[float] = []
        computes: list[float] = []
        writes: list[float] = []
        prev_state = sup.state
        prev = Decision(sup.state, False, False, 0.0, None, False, False)
        theta = x = 0.0
        angle_counts = cart_counts = status = counter = 0
        have_meas = False
        cmd: Command | None = None
        u_force = 0.0
        overruns = missed_total = timeouts = 0
        last_overrun = False
        cycles = 0
        t_run0 = perf()
        error: BaseException | None = None
        if ship is not None:  # what was queued before the loop (metadata, attachments)
            ship(True)  # goes now, not in the first cycle
        clock.start()
        t_clock0 = clock.time_of(0)
        self.t0 = t_clock0
        self._tx_failures = 0
        self._t_ns0 = int(t_clock0 * 1e9)
        # The last cycle's /timing record waits for its overrun flag: a cycle overran if
        # all its work (logging included) ended after the next deadline, which is known
        # when the loop comes back to wait (the supervisor hears it in the next cycle).
        pending: tuple[Any, ...] | None = None
        pending_tick: Tick | None = None
        pending_t_ns = 0

        def end_cycle(tick: Tick, rec: tuple[Any, ...] | None, t_ns: int,
                      clock: Clock = clock, log: Recorder | None = log) -> bool:
            """The cycle of ``tick`` is done: did it overrun? Logs its /timing record.
            (Arguments, not a closure: the loop's own locals stay fast locals.)"""
            late = clock.overran(tick)
            if log is not None and rec is not None:
                cycle, period_us, jitter_us, read_us, compute_us, write_us = rec
                log.put("/timing", t_ns, timing(
                    cycle=cycle, period_us=period_us, jitter_us=jitter_us, read_us=read_us,
                    compute_us=compute_us, write_us=write_us, overrun=late,
                    missed=tick.missed))
            return late

        try:
            while not self.stop_event.is_set():
                if pending_tick is not None:
                    last_overrun = end_cycle(pending_tick, pending, pending_t_ns)
                    overruns += last_overrun
                    pending_tick = None
                if n_cycles is not None and cycles >= n_cycles:
                    break
                tick = clock.wait()
                t_wake = perf()
                k = tick.k
                t = tick.deadline - t_clock0
                t_ns = int(tick.deadline * 1e9)
                self._t_ns_cycle = t_ns
                self._operator(t_ns)
                # ---- read ------------------------------------------------------------
                cyc = k & 0xFF
                self._send(self.tx.sync(cyc))
                if peer is not None:
                    peer.service()
                enc: EncoderFrame | None = None
                estop_reason: int | None = None
                t_enc = t_wake
                end = t_wake + self.read_timeout
                while True:
                    # Wait for the answer only while it is missing and in real time: a
                    # bus peer blocks in recv; an inline rig is polled (its reply latency
                    # is real time too). Then drain what is already there.
                    timeout = 0.0
                    if realtime and enc is None and peer is None:
                        timeout = max(0.0, end - perf())
                    msg = bus.recv(timeout)
                    if msg is None:
                        if peer is not None and realtime and enc is None and perf() < end:
                            time.sleep(0)  # let other threads have the GIL, then poll
                            peer.service()
                            continue
                        break
                    self._bits += _FRAME_BITS[min(len(msg.data), 8)]
                    if log is not None:
                        log.put("/can/rx", t_ns, can_frame_of(msg))
                    if msg.arbitration_id == DRIVE_STATUS_ID:
                        drive.on_frame(msg)
                        continue
                    f = rx.receive(msg)
                    if f is None:
                        continue
                    if msg.arbitration_id == ENCODER_ID:
                        assert isinstance(f, EncoderFrame)
                        if f.cycle == cyc:
                            enc = f
                            t_enc = perf()
                            # what comes after it is read next cycle (at most one period
                            # later): the answer is what this cycle waits for
                            break
                        # an answer to an older SYNC is late: ignore it
                    elif isinstance(f, EstopFrame):
                        estop_reason = f.reason
                # ---- convert -----------------------------------------------------------
                # a frame whose status flags its sample is no sample: the last good values
                # hold (as for a missing frame) and it counts towards the staleness trip
                frame_status = 0
                frame_ok = enc is not None  # an answer arrived and passed the E2E checks
                if enc is not None:
                    status = frame_status = enc.status
                    counter = enc.counter
                    if frame_status & INVALID_SAMPLE:
                        enc = None
                encoder_ok = enc is not None
                if enc is not None:
                    theta = angle_cal.to_rad(enc.angle_counts)
                    x = cart_cal.to_m(enc.cart_counts)
                    angle_counts, cart_counts = enc.angle_counts, enc.cart_counts
                    if not have_meas:
                        self._rate_th.reset(theta)
                        self._rate_x.reset(x)
                        have_meas = True
                    theta_dot = self._rate_th.update(theta)[1]
                    x_dot = self._rate_x.update(x)[1]
                else:
                    timeouts += not frame_ok
                    theta_dot, x_dot = self._rate_th.x2, self._rate_x.x2
                t_read = perf()
                # ---- estimate and control --------------------------------------------
                m = Measurement(theta, x)
                finite = True
                ran = False  # the controller computed a command this cycle
                if prev.use_controller and encoder_ok:
                    cmd = controller.update(m)
                    finite = math.isfinite(cmd.u)
                    ran = True
                # else: a missing sample holds the last command (ZOH) until the
                # supervisor's staleness limit trips.
                st = drive.status()
                obs = Observation(
                    t, encoder_ok, frame_status, theta, x, theta_dot, x_dot,
                    health.rejected,  # all refused frames (unknown ids, bad types too)
                    last_overrun,
                    st.fresh and st.reports > 0, st.state == DriveState.OPERATION_ENABLED,
                    st.faulted, estop_reason, finite,
                )
                d = sup.step(obs)
                if d.reset_controller:
                    controller.reset(m)
                    cmd = controller.update(m)
                    ran = True
                    if not math.isfinite(cmd.u):
                        d = sup.trip_now(Trip.NON_FINITE_OUTPUT,
                                         "controller output is not finite", t)
                # ---- limit -----------------------------------------------------------
                if d.use_controller and cmd is not None:
                    i_req = drive_cal.current_for_force(cmd.u)
                    i_out, limited = limiter.apply(i_req, d.current_limit)
                    # the wire carries whole mA: report the force of what is really sent
                    i_out = amps_to_mA(i_out)[0] / 1000.0
                    u_force = drive_cal.force_for_current(i_out)
                    f_req = cmd.u
                else:
                    i_out = limiter.stop()
                    u_force = 0.0
                    if ran and cmd is not None:
                        # this cycle's output, not used (a trip or a stop): the log keeps
                        # what the controller asked; the supervisor's 0 A limited it
                        f_req = cmd.u
                        i_req = drive_cal.current_for_force(f_req)
                        limited = f_req != 0.0
                    else:
                        i_req = f_req = 0.0
                        limited = False
                t_compute = perf()
                # ---- write -----------------------------------------------------------
                if d.estop is not None:
                    self._send(self.tx.estop(ESTOP_HOST_ID, int(d.estop))[0])
                    drive.disable()
                    self._drive_mode_enabled = False
                elif d.fault_reset:
                    drive.fault_reset()
                    self._drive_mode_enabled = False
                elif d.enable and not self._drive_mode_enabled:
                    drive.enable()
                    self._drive_mode_enabled = True
                elif not d.enable and self._drive_mode_enabled:
                    drive.disable()
                    self._drive_mode_enabled = False
                else:
                    drive.command_current(i_out)
                t_write = perf()
                if d.use_controller and cmd is not None:  # once the command is out
                    controller.report_applied(u_force)  # for its next step (the DOB)
                if peer is not None and realtime:
                    peer.service()  # the rig takes the command when it arrives
                # ---- log -------------------------------------------------------------
                t_log = perf()
                pending_tick, pending_t_ns = tick, t_ns
                if log is not None:
                    jit_us = (t_wake - tick.deadline) * 1e6 if realtime else 0.0
                    per_us = (t_wake - wakes[-1]) * 1e6 if (realtime and wakes) else period * 1e6
                    pending = (k, per_us, jit_us, (t_read - t_wake) * 1e6,
                               (t_compute - t_read) * 1e6, (t_write - t_compute) * 1e6)
                    log.put("/measurement", t_ns, measurement(
                        theta=theta, theta_dot=theta_dot, x=x, x_dot=x_dot,
                        angle_counts=angle_counts, cart_counts=cart_counts, status=status,
                        counter=counter, cycle=cyc, e2e_ok=frame_ok, stale=not encoder_ok))
                    if ran and cmd is not None:
                        log.put("/controller", t_ns, controller_record(cmd))
                    limit_a = d.current_limit
                    log.put("/command", t_ns, command(
                        force_cmd=f_req, force=u_force, current_cmd=i_req, current=i_out,
                        limited=limited,
                        force_limit=abs(drive_cal.force_for_current(limit_a)),
                        current_limit=limit_a))
                    if truth is not None:
                        tr = truth()
                        if tr is not None:
                            log.put("/truth/state", t_ns, tr[0])
                            log.put("/truth/disturbance", t_ns, tr[1])
                if d.state is not prev_state:
                    if log is not None:
                        reason = sup.events[-1].message if sup.events else ""
                        log.put("/supervisor/state", t_ns, supervisor_state(
                            state=d.state.value, previous=prev_state.value, reason=reason,
                            cycle=k))
                    prev_state = d.state
                if sup.events:
                    for ev in sup.events:
                        if log is not None:
                            log.put("/supervisor/log", int((ev.t + t_clock0) * 1e9),
                                    supervisor_log(level=ev.level, message=ev.message,
                                                   name="supervisor",
                                                   file="hil/supervisor.py", line=0))
                        if on_event is not None:
                            on_event(ev)
                    sup.events.clear()
                if ship is not None and cycles % ship_every == 0:
                    ship(not realtime)  # the command is out: hand the records over now
                logs.append(perf() - t_log)
                # ---- timing bookkeeping -------------------------------------------------
                if realtime:
                    jitter.append(t_wake - tick.deadline)
                    if encoder_ok:  # to the instant the command had left (not its log)
                        enc_cmd.append((tap.sent_at if tap.sent_at > t_enc else t_write)
                                       - t_enc)
                wakes.append(t_wake)
                reads.append(t_read - t_wake)
                computes.append(t_compute - t_read)
                writes.append(t_write - t_compute)
                missed_total += tick.missed
                prev = d
                cycles += 1
                self._k_last = k
                if on_status is not None and cycles % status_every == 0:
                    on_status({"state": d.state.value, "theta": theta, "x": x, "current": i_out,
                               "jitter_us": jitter[-1] * 1e6 if jitter else 0.0,
                               "overruns": overruns, "t": t})
        except BaseException as exc:
            error = exc
            raise
        finally:
            if pending_tick is not None:  # the last cycle's work is done
                overruns += end_cycle(pending_tick, pending, pending_t_ns)
            self._safe_stop(error, on_event)
            elapsed = perf() - t_run0
            self.stats = self._finish_stats(cycles, elapsed, jitter, wakes, enc_cmd, reads,
                                            computes, writes, logs, overruns, missed_total,
                                            timeouts)
        return self.stats

    def _safe_stop(self, error: BaseException | None,
                   on_event: Callable[[Event], None] | None = None) -> None:
        """Zero current and the drive disabled, whatever happened; never raises."""
        t = self.clock.now() - self.clock.time_of(0)
        before = self.sup.state
        try:
            if error is not None and self.sup.state is not State.ESTOP:
                self.sup.trip_now(Trip.OPERATOR, f"loop ended by {type(error).__name__}: {error}",
                                  t)
                self._send(self.tx.estop(ESTOP_HOST_ID, int(Trip.OPERATOR.value))[0])
            elif self.sup.state not in (State.ESTOP, State.STOPPED):
                self.sup.request_stop()
                self.sup.step(Observation(t, False, 0, 0.0, 0.0, 0.0, 0.0, 0, False, False,
                                          False, False, None, True))
        except Exception:  # the drive must still be disabled below
            pass
        sent = False
        try:
            self.limiter.stop()
            for _ in range(_FINAL_DISABLE_TRIES):
                sent = self.drive.disable()
                if sent:
                    break
            self._drive_mode_enabled = False
            if self.peer is not None:
                self.peer.service()
        except Exception:
            pass
        if self.log is not None and self.sup.state is not before:
            reason = self.sup.events[-1].message if self.sup.events else ""
            self.log.put("/supervisor/state", self._now_ns(), supervisor_state(
                state=self.sup.state.value, previous=before.value, reason=reason, cycle=-1))
        if not sent:  # after the state change's reason was taken from the events
            self.sup.events.append(Event(
                t, 4, self.sup.state, "the final disabled, zero-current command could not be"
                f" sent ({_FINAL_DISABLE_TRIES} tries): the drive's own watchdog must zero"
                " the force"))
        for ev in self.sup.events:
            if self.log is not None:
                self.log.put("/supervisor/log", self._now_ns(), supervisor_log(
                    level=ev.level, message=ev.message, name="supervisor",
                    file="hil/supervisor.py", line=0))
            if on_event is not None:
                with contextlib.suppress(Exception):
                    on_event(ev)
        self.sup.events.clear()

    def _finish_stats(self, cycles: int, elapsed: float, jitter: list[float],
                      wakes: list[float], enc_cmd: list[float], reads: list[float],
                      computes: list[float], writes: list[float], logs: list[float],
                      overruns: int, missed: int, timeouts: int) -> LoopStats:
        us = 1e6
        periods = [b - a for a, b in itertools.pairwise(wakes)] if self.clock.realtime \
            else []
        js = sorted(jitter)
        ec = sorted(enc_cmd)
        sim_s = cycles * self.period
        span = (wakes[-1] - wakes[0]) if (self.clock.realtime and len(wakes) > 1) else sim_s
        s = LoopStats(
            cycles=cycles,
            duration_s=elapsed,
            period_mean_us=statistics.fmean(periods) * us if periods else self.period * us,
            period_std_us=statistics.pstdev(periods) * us if len(periods) > 1 else 0.0,
            jitter_p50_us=nearest_rank(js, 0.5) * us,
            jitter_p99_us=nearest_rank(js, 0.99) * us,
            jitter_max_us=(js[-1] * us) if js else 0.0,
            enc_to_cmd_p50_us=nearest_rank(ec, 0.5) * us,
            enc_to_cmd_p99_us=nearest_rank(ec, 0.99) * us,
            enc_to_cmd_max_us=(ec[-1] * us) if ec else 0.0,
            read_p50_us=statistics.median(reads) * us if reads else 0.0,
            compute_p50_us=statistics.median(computes) * us if computes else 0.0,
            write_p50_us=statistics.median(writes) * us if writes else 0.0,
            log_p50_us=statistics.median(logs) * us if logs else 0.0,
            overruns=overruns,
            missed_cycles=missed,
            encoder_timeouts=timeouts,
            bus_load=self._bits / (span * self.bitrate) if span > 0 else 0.0,
            bus_bitrate=self.bitrate,
            final_state=self.sup.state.value,
            trip=self.sup.trip.name if self.sup.trip else "",
            trip_detail=self.sup.trip_detail,
            cycles_per_s=cycles / elapsed if elapsed > 0 else 0.0,
            link=self.health.as_dict(),
        )
        return s
