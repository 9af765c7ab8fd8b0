"""The fixed-rate bridge loop: read → update → write, once per period (DESIGN.md).

One cycle is a row of named phases, each a method of :class:`Bridge`:

1. **wait** for the deadline (:mod:`hil.clock`); queued operator commands reach the
   supervisor;
2. **read**: the drive adapter sends SYNC(k) (in lockstep with an in-process rig, the rig
   answers at once: ``peer.service``); every received frame is offered to the adapter
   (``on_frame``) until this cycle's sample is in, or the read times out; bad frames are
   counted there, never raised;
3. **convert**: counts to SI (``drivers`` calibration), and the supervisor's own rate
   estimates (tracking differentiators) and its force-fed model observer (fed with the
   force of the current really sent);
4. **update**: the controller (only while the supervisor lets it run);
5. **supervise** (:mod:`hil.supervisor`), which can trip in this very cycle;
6. **limit** (:mod:`hil.limits`);
7. **write**: the adapter executes the decision: e-stop, fault reset, enable or disable
   edge, or the current (quantised by the protocol);
8. **log**: the cycle's records are handed to the logger (a deque append each), and
   shipped to the writer process if the logger lets the loop do that
   (``RunLog(shipper="caller")``).

The loop knows no frame identifier, layout or status bit: those are the drive adapter's
(:mod:`drivers.drive`). Read, compute (update, supervise, limit), write and log are timed.
A late cycle counts its missed periods and the clock skips ahead. Whatever ends the run
(its duration, a stop request, a signal, an exception), the loop ends in ``finally`` with
zero current and the drive disabled (the adapter's ``deactivate``), and the log closed.
"""

from __future__ import annotations

import contextlib
import math
import queue
import threading
import time
from collections.abc import Callable
from typing import Any, Protocol

import can

from controller.base import ControllerBase
from controller.contract import Command, Measurement
from controller.model_observer import ModelObserver
from controller.observer import TanhGains, TanhTD
from drivers.busload import frame_bits
from drivers.calibration import RigCalibration
from drivers.drive import DEACTIVATE_TRIES, DriveAdapter
from drivers.e2e import LinkHealth
from drivers.protocol import BITRATE
from hil.clock import Clock, Tick
from hil.limits import CommandLimiter
from hil.loop_stats import CycleTimings, LoopStats
from hil.plausibility import SamplePlausibility
from hil.runlog.records import (
    can_frame_of,
    command,
    controller_record,
    measurement,
    supervisor_log,
    supervisor_state,
    timing,
)
from hil.supervisor import (
    Decision,
    Event,
    State,
    Supervisor,
    SupervisorConfig,
    Trip,
    make_model_observer,
    observation,
    observation_from,
    observation_head,
)

_new_tuple = tuple.__new__
_NAN = math.nan
_perf = time.perf_counter

#: How an operator command is written to ``/supervisor/log`` (replay reads it back).
OPERATOR_PREFIX = "operator: "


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
        self.sent_at = _perf()
        if self.on_tx is not None:
            self.on_tx(msg)


#: Builds the drive adapter on the bridge's :class:`TxTap` of the bus.
DriveFactory = Callable[[TxTap], DriveAdapter]


#: worst-case wire bits of a classic frame by payload length (bus load, counted per frame;
#: a longer, FD frame, which the receive path refuses, counts as 8 bytes)
_FRAME_BITS = tuple(frame_bits(n) for n in range(9))


class _Cycle:
    """The values one cycle hands from phase to phase: one instance per run, overwritten
    cycle by cycle (no allocation), so that what a cycle without a sample holds (the last
    good reading, the last command: a zero-order hold) is simply what is there."""

    __slots__ = ("angle_counts", "cart_counts", "cmd", "counter", "cycle", "d", "f_req",
                 "finite", "frame_ok", "have_meas", "i_out", "i_req", "jitter_us", "k",
                 "late", "limit_A", "limited", "m", "pending", "period_us", "ran", "sample_ok",
                 "status", "t", "t_compute", "t_enc", "t_log", "t_logged", "t_ns",
                 "t_prev_wake", "t_read", "t_wake", "t_write", "theta", "theta_dot", "tick",
                 "u_force", "use_controller", "x", "x_dot")

    def __init__(self, decision: Decision) -> None:
        self.tick: Tick | None = None
        self.pending = False  # the cycle's work is done; its /timing waits for its end
        self.k = 0
        self.t = 0.0  # loop time since the start, s
        self.t_ns = 0  # the cycle's deadline, ns on the clock's base (the log's time)
        self.t_wake = self.t_enc = self.t_read = self.t_compute = self.t_write = 0.0
        self.t_log = self.t_logged = 0.0
        self.t_prev_wake: float | None = None  # the previous cycle's wake (real time)
        self.period_us = self.jitter_us = 0.0  # for the cycle's /timing record
        self.late = 0.0  # how late the wait returned past the deadline, s (0 in lockstep)
        self.frame_ok = False  # a sample arrived and passed the link checks
        self.sample_ok = False  # ... and its status flags no invalid reading
        self.have_meas = False  # a valid sample arrived since the start
        self.theta = self.x = self.theta_dot = self.x_dot = 0.0
        self.angle_counts = self.cart_counts = self.status = self.counter = self.cycle = 0
        self.m = Measurement(0.0, 0.0)
        self.cmd: Command | None = None
        self.ran = False  # the controller computed a command this cycle
        self.finite = True
        self.take(decision)
        self.i_req = self.i_out = self.f_req = self.u_force = 0.0
        self.limited = False

    def take(self, decision: Decision) -> None:
        """The supervisor's decision (a new one: it returns the same object while nothing
        changes), with the two fields the phases read every cycle kept beside it (a
        NamedTuple's field read is a generic attribute lookup, these slots are not)."""
        self.d = decision
        self.use_controller = decision.use_controller
        self.limit_A = decision.current_limit


def _plausibility(sc: SupervisorConfig, cal: RigCalibration, period: float,
                  received_times: bool) -> SamplePlausibility:
    """The check of every valid sample before it is used (refused ones hold, like lost
    ones): the supervisor's bounds, with the encoders' quanta."""
    return SamplePlausibility(
        period=period, time_error=sc.sensor_time_error if received_times else 0.0,
        theta_rate_max=sc.sensor_theta_rate_max, theta_accel_max=sc.sensor_theta_accel_max,
        x_rate_max=sc.sensor_x_rate_max, x_accel_max=sc.sensor_x_accel_max,
        stale_periods=sc.stale_periods,
        theta_error=sc.sensor_count_error * cal.angle.rad_per_count,
        x_error=sc.sensor_count_error / cal.cart.counts_per_metre)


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
        read_timeout: how long to wait for the encoder sample in real time, s (default
            half a period).
        rate_gains: TANH tracking-differentiator gains for the supervisor's rate estimates
            (default: Table 1's, whatever the controller's TDs).
        bitrate: the bus's bit rate, bit/s, for the bus load (default the DBC's 1 Mbit/s).
        received_times: judge a sample's plausibility with its frame's receive timestamp
            beside its cycle's deadline (True; real time, where a late cycle samples late)
            or at its deadline alone (False; lockstep, where the rig samples exactly
            then); default by the clock. A replay passes the recorded run's.
        model_observer: the force-fed observer of the nominal model whose estimates and
            bounds the model monitors judge (default: from the supervisor's configuration,
            the calibration and the controller's plant, :func:`make_model_observer`).
    """

    #: the last run's per-cycle timings (bounded: a sample of at most
    #: :data:`~hil.loop_stats.SAMPLE_CYCLES` cycles, and a few exact numbers)
    timings: CycleTimings | None = None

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
        bitrate: int = BITRATE,
        received_times: bool | None = None,
        model_observer: ModelObserver | None = None,
    ) -> None:
        if abs(controller.dt - clock.period) > 1e-12:
            raise ValueError(f"controller dt = {controller.dt} s differs from the clock period"
                             f" {clock.period} s")
        if not bitrate > 0:
            raise ValueError(f"bitrate = {bitrate!r} bit/s: must be > 0")
        self.bus = bus
        self.clock = clock
        self.controller = controller
        self.cal = calibration
        self._tap = TxTap(bus)
        self._tap.on_tx, self._tap.on_tx_failed = self._log_tx, self._tx_failed
        self._tx_failures = 0
        self.drive = drive_factory(self._tap)
        self._health = self.drive.health  # (the same object for the run)
        self.sup = supervisor
        self.limiter = limiter
        self.log, self.peer, self.truth = log, peer, truth
        self.period = clock.period
        self.read_timeout = 0.5 * clock.period if read_timeout is None else read_timeout
        self.bitrate = bitrate
        # Table 1's gains, whatever the controller's TDs: the supervisor's checks
        # (check_rate, capture_rate) were set against these estimates
        self._estimators(rate_gains if rate_gains is not None else TanhGains.table1(),
                         model_observer)
        rt = self._received_times = clock.realtime if received_times is None else received_times
        self.plausibility = _plausibility(supervisor.config, calibration, self.period, rt)
        # bound once: used every cycle
        self._to_rad, self._to_m = calibration.angle.to_rad, calibration.cart.to_m
        self._current_for_force = calibration.drive.current_for_force
        self._force_for_current = calibration.drive.force_for_current
        self.commands: queue.SimpleQueue[str] = queue.SimpleQueue()
        self.stop_event = threading.Event()
        self.stats = LoopStats()
        self._bits = self._t_ns_cycle = 0
        self._t_clock0 = 0.0
        self._ship: Callable[[bool], None] | None = None
        self._ship_every = 1
        self._prev_state = supervisor.state
        #: the clock's time origin of the last run, s (deadline of cycle k = t0 + k·period)
        self.t0 = 0.0

    def _estimators(self, gains: TanhGains, model_observer: ModelObserver | None) -> None:
        """The supervisor's own rate estimates: they run from the first cycle (CHECKING,
        WAIT_CAPTURE need θ̇ and ẋ before any controller runs) and do not depend on the
        controller's internals; while it runs this repeats its two TD steps (~1.5 µs).
        And the model observer: it knows the force, so a hard acceleration does not make
        it lag (CART_SPEED, the stopping distance, the model consistency)."""
        self._rate_th = TanhTD(gains, self.period)
        self._rate_x = TanhTD(gains, self.period)
        self._model = (model_observer if model_observer is not None else make_model_observer(
            self.sup.config, self.cal, self.controller.plant, self.clock.realtime))
        self._k_model = 0  # the cycle of the observer's last step
        self._k_ctrl = 0  # the cycle of the controller's last sample
        self._overran = False  # the last cycle ended after the next deadline

    @property
    def health(self) -> LinkHealth:
        """The link's counts (the drive adapter's: it judges every received frame)."""
        return self.drive.health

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
                level=3, message=f"send failed: frame {msg.arbitration_id:#x}"
                f" ({type(exc).__name__}: {exc}); further failures are only counted (link"
                " tx_failed)", name="bridge", file="hil/loop.py", line=0))

    def _now_ns(self) -> int:
        return int(self.clock.now() * 1e9)

    # -- operator -------------------------------------------------------------------------
    def command(self, what: str) -> None:
        """Queue an operator command for the next cycle: ``arm``, ``stop``, ``reset``."""
        self.commands.put(what)

    def _operator(self, t_ns: int) -> None:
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
        """Run until ``duration`` s of the run's clock have passed (0: until stopped),
        ``stop_event`` is set, or an exception; always end safe. Returns the statistics.

        In lockstep (a clock that does not pass time by itself, a replay's too) that is
        simulated time, ``duration / period`` cycles; in real time the clock's time since
        the start: the run ends at the first deadline at or past ``t0 + duration``, however
        many cycles ran (skipped periods are missed: cycles + missed = duration / period).

        Raises:
            Whatever ended the run abnormally, after the safe stop.
        """
        n = round(duration / self.period) if duration > 0 else None
        n_cycles, end_k = (None, n) if self.clock.realtime else (n, None)
        c = _Cycle(Decision(state=self.sup.state, enable=False, use_controller=False,
                            current_limit=0.0, estop=None, fault_reset=False,
                            reset_controller=False, quick_stop=False))
        tm = self.timings = CycleTimings(self.clock.realtime, self.period)
        cycles = overruns = missed = timeouts = 0
        overran = False
        error: BaseException | None = None
        t_run0 = time.perf_counter()
        self._begin()
        try:
            while not self.stop_event.is_set():
                if c.pending:  # the last cycle's work is done: did it overrun?
                    overran = self._end_cycle(c)
                    overruns += overran
                if n_cycles is not None and cycles >= n_cycles:
                    break
                skipped = self._wait(c, end_k)
                if skipped is not None:  # real time: the clock reached the run's end
                    missed += skipped
                    break
                self._read(c)
                timeouts += self._convert(c)
                self._update(c)
                self._supervise(c, overran, on_event)
                self._limit(c)
                self._write(c)
                self._log(c, cycles, on_event)
                self._account(c, tm, cycles)
                missed += c.tick.missed  # type: ignore[union-attr]
                c.pending = True
                cycles += 1
                if on_status is not None and cycles % status_every == 0:
                    on_status(self._status(c, overruns))
        except BaseException as exc:
            error = exc
            raise
        finally:
            if c.pending:
                overruns += self._end_cycle(c)
            self._safe_stop(error, on_event)
            self.stats = self._finish_stats(cycles, time.perf_counter() - t_run0, c,
                                            overruns, missed, timeouts)
        return self.stats

    def _begin(self) -> None:
        """Before the first cycle: the adapter configured and active, what was logged
        before the loop shipped, the clock started."""
        log = self.log
        self._ship = (log.ship if log is not None  # type: ignore[attr-defined]
                      and getattr(log, "caller_ships", False) else None)
        self._ship_every = (max(1, round(REALTIME_SHIP_INTERVAL_S / self.period))
                            if self.clock.realtime else LOCKSTEP_SHIP_EVERY)
        self._prev_state = self.sup.state
        self.drive.configure()
        self.drive.activate()
        if self._ship is not None:  # what was queued before the loop (metadata, attachments)
            self._ship(True)  # goes now, not in the first cycle
        self.clock.start()
        self.t0 = self._t_clock0 = self.clock.time_of(0)
        self._tx_failures = 0

    # -- the phases of one cycle ----------------------------------------------------------
    def _wait(self, c: _Cycle, end_k: int | None) -> int | None:
        """Wait for the deadline; then the operator's commands reach the supervisor.
        Returns None, or, for a tick at or past ``end_k`` (real time: the clock's time
        since the start reached the duration), which is no cycle and of which nothing is
        done, the periods before the end that were skipped to reach it."""
        tick = self.clock.wait()
        if end_k is not None and tick.k >= end_k:
            return end_k - (tick.k - tick.missed)
        c.tick = tick
        c.t_wake = _perf()
        c.late = tick.woke - tick.deadline
        c.k = tick.k
        c.t = tick.deadline - self._t_clock0
        c.t_ns = self._t_ns_cycle = int(tick.deadline * 1e9)
        if not self.commands.empty():  # the usual cycle has none: no call
            self._operator(c.t_ns)
        return None

    def _read(self, c: _Cycle) -> None:
        """SYNC, then every received frame to the adapter until this cycle's sample is in.

        In real time the loop waits for the sample up to ``read_timeout``: a bus peer
        blocks in ``recv``; an inline rig is polled (its reply latency is real time too).
        In lockstep it drains what is there. Frames after the sample are read next cycle
        (at most a period later): the sample is what this cycle waits for.
        """
        drive, bus, peer, log = self.drive, self.bus, self.peer, self.log
        realtime = self.clock.realtime
        perf = _perf
        drive.sync(c.k)
        if peer is not None:
            peer.service()
        c.t_enc = c.t_wake
        end = c.t_wake + self.read_timeout
        while True:
            timeout = 0.0
            if realtime and peer is None and drive.sample is None:
                timeout = max(0.0, end - perf())
            msg = bus.recv(timeout)
            if msg is None:
                if peer is not None and realtime and drive.sample is None and perf() < end:
                    time.sleep(0)  # let other threads have the GIL, then poll
                    peer.service()
                    continue
                return
            self._bits += _FRAME_BITS[min(len(msg.data), 8)]
            if log is not None:
                log.put("/can/rx", c.t_ns, can_frame_of(msg))
            if drive.on_frame(msg) and drive.sample is not None:
                c.t_enc = perf()
                return

    def _convert(self, c: _Cycle) -> int:
        """Counts to SI, the sample's plausibility, and the supervisor's rate estimates.
        A sample whose status flags it is no sample: the last good values hold (as for a
        missing one) and it counts towards the staleness trip. So is a sample that moved
        further than the plant can (:mod:`hil.plausibility`); it is also refused like a
        bad frame (the adapter counts it) and never reaches the controller. Returns 1 if
        no usable frame arrived (a timeout, or a refused sample)."""
        drive = self.drive
        sample = drive.sample
        c.frame_ok = sample is not None
        ok = sample is not None and drive.sample_valid
        c.cycle = drive.sync_cycle
        if sample is not None:
            c.status = sample.status
            c.counter = sample.counter
        if ok:
            assert sample is not None
            theta = self._to_rad(sample.angle_counts)
            x = self._to_m(sample.cart_counts)
            if self._received_times:
                accepted = self.plausibility.accept(c.k, c.t, drive.sample_time, theta, x)
            else:  # sampled at its deadline (lockstep): no lateness to keep
                accepted = self.plausibility.accept_at_deadline(c.k, c.t, theta, x)
            if not accepted:
                drive.reject_sample()
                ok = c.frame_ok = False
        else:
            self.plausibility.missed()
        c.sample_ok = ok
        if ok:
            assert sample is not None
            c.angle_counts = sample.angle_counts
            c.cart_counts = sample.cart_counts
            c.theta, c.x = theta, x
            if not c.have_meas:
                self._rate_th.reset(theta)
                self._rate_x.reset(x)
                self._model.reset(theta, x)
                self._k_model = c.k - 1
                c.have_meas = True
            c.theta_dot = self._rate_th.rate(theta)
            c.x_dot = self._rate_x.rate(x)
        else:
            c.theta_dot, c.x_dot = self._rate_th.x2, self._rate_x.x2
        if c.have_meas:
            self._observe(c, ok)
        c.t_read = _perf()
        return 0 if c.frame_ok else 1

    def _observe(self, c: _Cycle, ok: bool) -> None:
        """The model observer's step: the periods the loop skipped are predicted without
        a sample; after an overrun, or skipped periods, or a wake later than the jitter it
        allows (a loaded machine), this sample may be as far off its instant as the gap is
        long, otherwise by the wake jitter. The force is the last cycle's, really sent
        (held over a gap)."""
        mo = self._model
        gap = c.k - self._k_model
        self._k_model = c.k
        if gap > 1 or self._overran or c.late > mo.jitter:
            mo.advance(gap, c.u_force, c.theta, c.x, ok, gap * self.period)
        else:
            mo.step(c.u_force, c.theta, c.x, ok, mo.jitter)

    def _update(self, c: _Cycle) -> None:
        """The controller, on a valid sample while the supervisor lets it run; otherwise
        the last command holds (zero-order hold) until the staleness limit trips."""
        # (x1, x3, x2, x4): positions only, the rates are the TDs' (tuple.__new__: a
        # NamedTuple's own __new__ costs ~1 µs a cycle on the CI machine)
        c.m = _new_tuple(Measurement, (c.theta, c.x, _NAN, _NAN))
        c.finite = True
        c.ran = False
        if c.use_controller and c.sample_ok:
            # the periods since its last sample: more than 1 after missed periods or
            # refused samples, which its estimators then predict over
            cmd = c.cmd = self.controller.update(c.m, c.k - self._k_ctrl)
            self._k_ctrl = c.k
            c.finite = math.isfinite(cmd.u)
            c.ran = True

    def _supervise(self, c: _Cycle, overran: bool,
                   on_event: Callable[[Event], None] | None) -> None:
        """The supervisor judges the cycle; on its word the estimators are reset from this
        cycle's measurement (a non-finite first output trips at once)."""
        drive = self.drive
        sup = self.sup
        mo = self._model
        d = sup.step(observation_from(
            head=observation_head(
                t=c.t, encoder_ok=c.sample_ok, encoder_status=c.status if c.frame_ok else 0,
                theta=c.theta, x=c.x, theta_dot=c.theta_dot, x_dot=c.x_dot,
                link_errors=self._health.refused,  # all refused frames (unknown ids too)
                overrun=overran, drive_seen=drive.fresh(),
                drive_enabled=drive.reported_enabled, drive_fault=drive.reported_fault,
                estop_frame=drive.estop_frame, output_finite=c.finite),
            foreign_frames=self._health.foreign,  # (drive.foreign_frames, without the call)
            drive_current=drive.reported_current_A, drive_reports=drive.reports,
            current_sent=c.i_out,  # the last cycle's command (this one's is not out yet)
            sensor_rejects=self.plausibility.rejects, drive_braking=drive.reported_braking,
            theta_dot_model=mo.theta_dot, x_dot_model=mo.x_dot,
            theta_dot_bound=mo.theta_dot_bound, x_dot_bound=mo.x_dot_bound,
            theta_accel=mo.theta_accel, x_accel=mo.x_accel,
            theta_accel_tol=mo.theta_accel_tol, x_accel_tol=mo.x_accel_tol, late=c.late))
        if d is not c.d:
            c.take(d)
        if d.reset_controller:
            self.controller.reset(c.m)
            cmd = c.cmd = self.controller.update(c.m)
            self._k_ctrl = c.k
            c.ran = True
            if not math.isfinite(cmd.u):
                c.take(sup.trip_now(Trip.NON_FINITE_OUTPUT, "controller output is not finite",
                                    c.t))

    def _limit(self, c: _Cycle) -> None:
        """The current for the controller's force, saturated and slew-limited; 0 A when
        the supervisor does not let the controller command (the log then keeps what the
        controller asked, if it ran, with the supervisor's 0 A as the limit)."""
        cmd = c.cmd
        if c.use_controller and cmd is not None:
            c.f_req = cmd.u
            c.i_req = self._current_for_force(cmd.u)
            c.i_out, c.limited = self.limiter.apply(c.i_req, c.limit_A)
        else:
            c.i_out = self.limiter.stop()
            c.u_force = 0.0
            if c.ran and cmd is not None:
                c.f_req = cmd.u
                c.i_req = self._current_for_force(c.f_req)
                c.limited = c.f_req != 0.0
            else:
                c.i_req = c.f_req = 0.0
                c.limited = False
        c.t_compute = _perf()

    def _write(self, c: _Cycle) -> None:
        """The adapter executes the decision; the force is that of the current really
        sent (the wire's quantum), and the observer hears it for its next step."""
        res = self.drive.write(c.d, c.i_out)
        c.t_write = _perf()
        if c.use_controller and c.cmd is not None:
            c.i_out = res.current_A
            c.u_force = self._force_for_current(c.i_out)
            self.controller.report_applied(c.u_force)  # for its next step (the DOB)
        if self.peer is not None and self.clock.realtime:
            self.peer.service()  # the rig takes the command when it arrives

    def _log(self, c: _Cycle, cycles: int, on_event: Callable[[Event], None] | None) -> None:
        """The cycle's records, the supervisor's state change and events; then, every
        ``ship_every`` cycles, the records go to the writer (the command is out). The
        /timing record waits for its overrun flag (:meth:`_end_cycle`)."""
        c.t_log = _perf()
        log, t_ns = self.log, c.t_ns
        if log is not None:
            realtime = self.clock.realtime
            tick = c.tick
            assert tick is not None
            prev = c.t_prev_wake
            c.period_us = ((c.t_wake - prev) * 1e6 if (realtime and prev is not None)
                           else self.period * 1e6)
            c.jitter_us = c.late * 1e6 if realtime else 0.0
            log.put("/measurement", t_ns, measurement(
                theta=c.theta, theta_dot=c.theta_dot, x=c.x, x_dot=c.x_dot,
                angle_counts=c.angle_counts, cart_counts=c.cart_counts, status=c.status,
                counter=c.counter, cycle=c.cycle, e2e_ok=c.frame_ok, stale=not c.sample_ok,
                theta_dot_model=self._model.theta_dot, x_dot_model=self._model.x_dot))
            if c.ran and c.cmd is not None:
                log.put("/controller", t_ns, controller_record(c.cmd))
            limit_a = c.limit_A
            log.put("/command", t_ns, command(
                force_cmd=c.f_req, force=c.u_force, current_cmd=c.i_req, current=c.i_out,
                limited=c.limited, force_limit=abs(self._force_for_current(limit_a)),
                current_limit=limit_a))
            if self.truth is not None:
                tr = self.truth()
                if tr is not None:
                    log.put("/truth/state", t_ns, tr[0])
                    log.put("/truth/disturbance", t_ns, tr[1])
        self._state_and_events(c.d.state, c.k, t_ns, on_event)
        if self._ship is not None and cycles % self._ship_every == 0:
            self._ship(not self.clock.realtime)  # the command is out: hand records over
        c.t_logged = _perf()

    def _state_and_events(self, state: State, k: int, t_ns: int,
                          on_event: Callable[[Event], None] | None) -> None:
        sup, log = self.sup, self.log
        if state is not self._prev_state:
            if log is not None:
                reason = sup.events[-1].message if sup.events else ""
                log.put("/supervisor/state", t_ns, supervisor_state(
                    state=state.value, previous=self._prev_state.value, reason=reason,
                    cycle=k))
            self._prev_state = state
        if sup.events:
            for ev in sup.events:
                if log is not None:
                    log.put("/supervisor/log", int((ev.t + self._t_clock0) * 1e9),
                            supervisor_log(level=ev.level, message=ev.message,
                                           name="supervisor", file="hil/supervisor.py",
                                           line=0))
                if on_event is not None:
                    on_event(ev)
            sup.events.clear()

    def _account(self, c: _Cycle, tm: CycleTimings, i: int) -> None:
        """Cycle ``i``'s timings, for the end-of-run statistics, in memory that does not
        grow with the run: :meth:`CycleTimings.add <hil.loop_stats.CycleTimings.add>`
        inlined (the values of the cycles its sample keeps: every one up to its size;
        after that, a cycle it passes over costs a decrement, and its maxima). The
        count, ``tm.n``, is set once at the end (:meth:`_finish_stats`)."""
        wake = c.t_wake
        if i >= tm.size:  # CycleTimings.slot
            if tm.skip:
                tm.skip -= 1
                i = -1
            else:
                i = tm.draw()
        if self.clock.realtime:
            jitter = wake - c.tick.deadline  # type: ignore[union-attr]
            enc = _NAN
            if c.sample_ok:  # to the instant the command had left (not its log)
                sent = self._tap.sent_at
                enc = (sent if sent > c.t_enc else c.t_write) - c.t_enc
            if i >= 0:  # kept (the maxima count what is in the sample at the end)
                tm.reads[i] = c.t_read - wake
                tm.computes[i] = c.t_compute - c.t_read
                tm.writes[i] = c.t_write - c.t_compute
                tm.logs[i] = c.t_logged - c.t_log
                tm.jitter[i] = jitter
                tm.enc_cmd[i] = enc
                prev = c.t_prev_wake
                if prev is None:
                    tm.wake0 = wake
                    tm.periods[i] = _NAN
                else:
                    tm.periods[i] = wake - prev
            else:  # a cycle the sample passes over: its maxima now
                if jitter > tm.jitter_max:
                    tm.jitter_max = jitter
                if enc > tm.enc_max:
                    tm.enc_max = enc
        elif i >= 0:
            tm.reads[i] = c.t_read - wake
            tm.computes[i] = c.t_compute - c.t_read
            tm.writes[i] = c.t_write - c.t_compute
            tm.logs[i] = c.t_logged - c.t_log
        c.t_prev_wake = wake

    def _end_cycle(self, c: _Cycle) -> bool:
        """The cycle of ``c.tick`` is done: did it overrun (all its work, logging
        included, ended after the next deadline)? Logs its /timing record. (The
        supervisor hears of it in the next cycle.)"""
        tick = c.tick
        assert tick is not None
        late = self._overran = self.clock.overran(tick)
        if self.log is not None:
            self.log.put("/timing", c.t_ns, timing(
                cycle=c.k, period_us=c.period_us, jitter_us=c.jitter_us,
                read_us=(c.t_read - c.t_wake) * 1e6, compute_us=(c.t_compute - c.t_read) * 1e6,
                write_us=(c.t_write - c.t_compute) * 1e6, overrun=late, missed=tick.missed))
        c.pending = False
        return late

    def _status(self, c: _Cycle, overruns: int) -> dict[str, Any]:
        tick = c.tick
        jitter = (c.t_wake - tick.deadline) if self.clock.realtime and tick else 0.0
        return {"state": c.d.state.value, "theta": c.theta, "x": c.x, "current": c.i_out,
                "jitter_us": jitter * 1e6, "overruns": overruns, "t": c.t}

    # -- the end --------------------------------------------------------------------------
    def _safe_stop(self, error: BaseException | None,
                   on_event: Callable[[Event], None] | None = None) -> None:
        """Zero current and the drive disabled, whatever happened; never raises."""
        sup = self.sup
        t = self.clock.now() - self.clock.time_of(0)
        before = sup.state
        estop: int | None = None
        try:
            if error is not None and sup.state is not State.ESTOP:
                sup.trip_now(Trip.OPERATOR, f"loop ended by {type(error).__name__}: {error}", t,
                             sto=True)  # no cycles left to brake in
                estop = int(Trip.OPERATOR.value)
            elif sup.braking:  # an SS1 stop still braking: the loop ends now, so STO
                cut = sup.end_braking(t, "the loop ended")
                estop = None if cut is None else int(cut)
            elif sup.state not in (State.ESTOP, State.STOPPED):
                sup.request_stop()
                sup.step(observation(
                    t=t, encoder_ok=False, encoder_status=0, theta=0.0, x=0.0, theta_dot=0.0,
                    x_dot=0.0, link_errors=0, overrun=False, drive_seen=False,
                    drive_enabled=False, drive_fault=False, estop_frame=None,
                    output_finite=True, drive_braking=False))
        except Exception:  # the drive must still be disabled below
            pass
        sent = False
        try:
            self.limiter.stop()
            sent = self.drive.deactivate(estop)  # the e-stop frame first, on an error
            if self.peer is not None:
                self.peer.service()
        except Exception:
            pass
        if self.log is not None and sup.state is not before:
            reason = sup.events[-1].message if sup.events else ""
            self.log.put("/supervisor/state", self._now_ns(), supervisor_state(
                state=sup.state.value, previous=before.value, reason=reason, cycle=-1))
        if not sent:  # after the state change's reason was taken from the events
            sup.events.append(Event(
                t, 4, sup.state, "the final disabled, zero-current command could not be"
                f" sent ({DEACTIVATE_TRIES} tries): the drive's own watchdog must zero"
                " the force"))
        for ev in sup.events:
            if self.log is not None:
                self.log.put("/supervisor/log", self._now_ns(), supervisor_log(
                    level=ev.level, message=ev.message, name="supervisor",
                    file="hil/supervisor.py", line=0))
            if on_event is not None:
                with contextlib.suppress(Exception):
                    on_event(ev)
        sup.events.clear()

    def _finish_stats(self, cycles: int, elapsed: float, c: _Cycle, overruns: int,
                      missed: int, timeouts: int) -> LoopStats:
        sup, tm = self.sup, self.timings
        assert tm is not None  # run() made it
        tm.n = cycles  # (_account does not count)
        return tm.stats(
            cycles=cycles, elapsed=elapsed, last_wake=c.t_prev_wake, overruns=overruns,
            missed=missed, timeouts=timeouts, bits=self._bits, bitrate=self.bitrate,
            final_state=sup.state.value, trip=sup.trip.name if sup.trip else "",
            trip_detail=sup.trip_detail, link=self.health.as_dict())
