"""The virtual rig: a set of nodes on one python-can bus around one plant.

::

    bus ──recv──▶ [fault stage rx] ──▶ encoder (SYNC → ENCODER)
                                      drive   (CURRENT_CMD, ESTOP_* → plant current,
                                               DRIVE_STATUS, ESTOP_DRIVE)
    bus ◀──send── [fault stage tx] ◀── every node (+ e-stop button, babbling nodes)

All nodes share the rig's one bus object, as the nodes of a real rig share one wire: a
frame one node sends is also delivered, in the rig, to the rig's other nodes listening
to it (the button's ESTOP_BUTTON reaches the drive), because a bus interface does not
receive its own frames. One bus object also means python-can's virtual bus copies each
host frame once for the whole rig, not once per node.

How to drive it
---------------
*Lockstep, in-process* (``clock="lockstep"``, python-can ``virtual`` bus): the host
loop calls :meth:`VirtualRig.service` right after each send. ``service`` drains the
rig's receive queue with ``recv(0)`` and handles every frame inline, so when it returns,
every frame the rig sends in answer (ENCODER for a SYNC, DRIVE_STATUS, ESTOP_DRIVE) is
already in the host's queue: read them with ``recv(0)``, no waiting. Frames are handled
in bus order, so calling ``service`` only after SYNC is also correct (the command of
cycle k is then handled just before SYNC(k+1)); calling it after CURRENT_CMD too costs
one empty ``recv(0)``. Nothing blocks and no thread is involved.

*Real time* (``clock="realtime"``): :meth:`VirtualRig.start` runs the rig on a
background thread that blocks in ``recv(timeout)`` (which releases the GIL) until the
next frame or timer; :meth:`VirtualRig.stop` ends it. A separate process (``python -m
virtual_rig``) runs the same loop, :meth:`VirtualRig.run_once`, on its main thread, in
either clock.

Truth
-----
:meth:`VirtualRig.truth` returns the plant's true :class:`~virtual_rig.state.RigState`
(including the true lumped disturbance n1, n2); :meth:`VirtualRig.subscribe` calls a
function with ``(cycle, RigState)`` once per period (at each SYNC, at the SYNC's time,
i.e. the instant the encoder samples). The truth never goes on the bus.
"""

from __future__ import annotations

import dataclasses
import heapq
import itertools
import math
import random
import secrets
import threading
from collections import deque
from collections.abc import Callable, Iterable

import can

from drivers.e2e import LinkHealth
from drivers.frames import FrameReceiver
from drivers.protocol import CONTROL_PERIOD_S, MESSAGES_BY_ID, MESSAGES_BY_NAME, SYNC_ID, DriveFault
from drivers.secoc import read_key
from virtual_rig.clocks import RigClock, make_rig_clock
from virtual_rig.disturbance import PaperScenario
from virtual_rig.faults.schedule import FaultEntry, FaultSchedule
from virtual_rig.faults.stage import FaultStage
from virtual_rig.node_sets import NodeContext, build_nodes
from virtual_rig.nodes.babbler import BabblingNode
from virtual_rig.nodes.base import TIME_EPS, Node
from virtual_rig.nodes.estop import EstopButtonNode
from virtual_rig.nodes.session import DriveSession
from virtual_rig.plant import CartPolePlant
from virtual_rig.profiles import RigProfile, load_profile
from virtual_rig.state import RigState

TruthCallback = Callable[[int, RigState], None]
"""``fn(cycle, state)``, called once per period with the truth at the SYNC instant."""

_Handler = Callable[[can.Message, float], None]


class _Link:
    """The rig as its nodes see it (``NodeLink`` and ``PlantPort``).

    The hot entries are bound methods of the rig or of its plant, stored as attributes,
    so a node's call costs one call, not two or three.
    """

    __slots__ = ("_rig", "apply_current", "in_contact", "measured_current", "motor_position",
                 "post", "send")

    def __init__(self, rig: VirtualRig) -> None:
        self._rig = rig
        self.send = rig._send
        self.post = rig.post
        self.measured_current = rig.plant.motor_current
        self.in_contact = rig.plant.touches_stop
        # takes ``from_frame`` by keyword as PlantPort says, in one call
        self.apply_current = rig._apply_current
        self.motor_position = rig.plant.motor_position

    @property
    def now(self) -> float:
        return self._rig.time

    @property
    def period(self) -> float:
        return self._rig.period


class _Controls:
    """The rig as the fault stage's control faults see it (``FaultControls``)."""

    __slots__ = ("_rig",)

    def __init__(self, rig: VirtualRig) -> None:
        self._rig = rig

    def set_babble(self, entry: FaultEntry, on: bool) -> None:
        node = self._rig.nodes[f"babbler#{entry.index}"]
        assert isinstance(node, BabblingNode)
        if on:
            node.start()
        else:
            node.stop()

    def set_drive_fault(self, cause: DriveFault, on: bool) -> None:
        if on:
            self._rig.drive.force_fault(cause)
        else:
            self._rig.drive.clear_forced(cause)


class TruthRecorder:
    """Collects the per-period truth of a rig (``rig.record_truth()``).

    Attributes:
        cycles: the cycle of each record.
        states: the truth of each record.
    """

    def __init__(self) -> None:
        self.cycles: list[int] = []
        self.states: list[RigState] = []

    def __call__(self, cycle: int, state: RigState) -> None:
        self.cycles.append(cycle)
        self.states.append(state)

    def __len__(self) -> int:
        return len(self.states)


class VirtualRig:
    """The emulated rig on a python-can bus: encoder, drive, e-stop button, faults.

    Args:
        bus: the rig's bus (any python-can interface). Create it with
            ``receive_own_messages=False`` (the default).
        profile: a :class:`RigProfile` or a profile name/path for :func:`load_profile`.
        clock: ``"lockstep"`` or ``"realtime"`` (see :mod:`virtual_rig.clocks`), or a
            :class:`RigClock`.
        faults: fault schedule (None or empty: no fault stage at all).
        seed: seed of the sensor noise (faults use the schedule's own seed).
        period: control period, s (the host's SYNC period; the DBC says 1 ms).
        initial: initial (θ, θ̇, x_c, ẋ_c) in rad, rad/s, m, m/s.
        scenario: the paper's scenario disturbance, or None.
        own_bus: shut the bus down in :meth:`close`.
        hold: emulate the operator's hand: the pole (and cart) stay at ``initial``, while
            time passes, until the drive first applies a non-zero current; the scenario's
            clock starts at that release (:attr:`released_at`).
        max_wait: longest blocking ``recv`` in :meth:`run_once` when no timer is due,
            s; bounds how late a posted action (e.g. a button press from another
            thread) runs.
        auth_key: the drive authenticates commands with this key (32 bytes); None: as
            the profile's ``[auth]`` says (its key file is read here). The session nonces
            come from ``secrets`` in real time and, in lockstep, from a generator seeded
            with ``seed``, so that lockstep runs repeat bit for bit.
        protocol: the encoder and drive nodes, by name (``virtual_rig.node_sets``):
            ``"rig"`` (``drivers/pendulum_rig.dbc``) or ``"cia402"`` (CANopen: a CiA 402
            drive and a CiA 406 encoder; ``nodes/canopen_node.py``).

    Attributes:
        plant: the physics.
        encoder, drive, button, babbler: the nodes (``babbler`` is idle until started;
            a schedule's babble entries get their own ``babbler#N`` nodes).
        nodes: every node by name.
        health: rig-level receive counts: unknown identifiers, bad frame types, frames
            of known messages no rig node listens to, failed sends, and the SYNC frames
            as the rig's clock judged them (``SYNC.good``, ``SYNC.wrong_dlc``; a frame
            with SYNC's id that is no valid SYNC neither starts a period nor reaches a
            node).

    Raises:
        ValueError: if the profile's ``command_delay`` is not below ``period``, or a
            clock name is unknown.
        ProfileError: if a profile name or file cannot be loaded.
        drivers.secoc.KeyFileError: if the profile's key file cannot be used.
    """

    def __init__(
        self,
        bus: can.BusABC,
        profile: RigProfile | str = "rig",
        *,
        clock: str | RigClock = "lockstep",
        faults: FaultSchedule | None = None,
        seed: int = 0,
        period: float = CONTROL_PERIOD_S,
        initial: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0),
        scenario: PaperScenario | None = None,
        own_bus: bool = False,
        hold: bool = False,
        max_wait: float = 0.002,
        auth_key: bytes | None = None,
        protocol: str = "rig",
    ) -> None:
        try:
            self._build(bus, profile, clock, faults, seed, period, initial, scenario, own_bus,
                        auth_key, protocol)
        except BaseException:
            if own_bus:
                bus.shutdown()
            raise
        self.max_wait = max_wait
        self._held = hold
        #: plant time at which the hand let go (None: still held, or never held)
        self.released_at: float | None = None

    def _build(
        self,
        bus: can.BusABC,
        profile: RigProfile | str,
        clock: str | RigClock,
        faults: FaultSchedule | None,
        seed: int,
        period: float,
        initial: tuple[float, float, float, float],
        scenario: PaperScenario | None,
        own_bus: bool,
        auth_key: bytes | None = None,
        protocol: str = "rig",
    ) -> None:
        if not (math.isfinite(period) and period > 0):
            raise ValueError(f"period = {period!r} s must be finite and > 0")
        self.profile = load_profile(profile) if isinstance(profile, str) else profile
        delay = self.profile.nodes.command_delay
        if not delay < period:
            raise ValueError(
                f"{self.profile.source}: [nodes] command_delay = {delay} s "
                f"must be shorter than the control period {period} s"
            )
        nodes_params = self.profile.nodes
        self._bus = bus
        self._own_bus = own_bus
        self.period = float(period)
        self._clock = make_rig_clock(clock, self.period) if isinstance(clock, str) else clock
        self._realtime = self._clock.realtime
        self._delay = self._clock.effect_delay(nodes_params.command_delay)
        self.plant = CartPolePlant(self.profile)
        self.plant.set_scenario(scenario)
        self.plant.reset(*initial)
        self.health = LinkHealth(names=())
        # The rig's time follows the host's SYNC as it is on the wire (before the fault
        # stage, which may keep a SYNC from the encoder, never from time), judged as the
        # encoder node judges it: the drivers' FrameReceiver (classic base data frame,
        # id 0x080, DLC 1). Anything else with that id is counted here and ignored.
        self._sync_rx = FrameReceiver(["SYNC"], health=self.health)
        self._link = _Link(self)
        self._k = -1
        self._t = 0.0
        self._started = False
        self._pending: float | None = None  # lockstep: current (A) due at t_k + delay
        self._deferred: list[tuple[float, int, can.Message]] = []  # real-time sends
        self._seq = itertools.count()
        self._local: deque[can.Message] = deque()
        self._draining = False
        self._posted: deque[Callable[[], None]] = deque()
        self._subscribers: list[TruthCallback] = []
        self._snapshot: RigState | None = None
        self._thread: threading.Thread | None = None
        self._thread_id: int | None = None
        self._stop = threading.Event()
        self._handlers: dict[int, list[_Handler]] = {}
        self.nodes: dict[str, Node] = {}
        self._timed: list[Node] = []

        self.encoder, self.drive = build_nodes(protocol, NodeContext(
            self.profile, self._link, self.plant.pose, self.period, seed,
            self._session(auth_key, seed)))
        self.button = EstopButtonNode(nodes_params.button_repeat)
        self.babbler = BabblingNode()
        for node in (self.encoder, self.drive, self.button, self.babbler):
            self.add_node(node)

        schedule = faults if faults is not None and len(faults) else None
        self.faults = schedule
        self._stage: FaultStage | None = None
        if schedule is not None:
            self._stage = FaultStage(schedule, _Controls(self))
            for entry in self._stage.babble_entries:
                p = entry.params
                self.add_node(
                    BabblingNode(
                        int(p["id"]),
                        burst=int(p["burst"]),
                        interval=float(p["interval_s"]),
                        dlc=int(p["dlc"]),
                        fill=int(p["fill"]),
                        name=f"babbler#{entry.index}",
                    )
                )

    def _session(self, key: bytes | None, seed: int) -> DriveSession | None:
        """The drive's authentication session: with ``key``, or the profile's key file."""
        auth = self.profile.auth
        if key is None and auth.enabled:
            key = read_key(auth.key_file)
        if key is None:
            return None
        if self._realtime:
            return DriveSession(key, lambda: secrets.randbits(32))
        draw = random.Random(f"pendulum-hil drive session {seed}").getrandbits
        return DriveSession(key, lambda: draw(32))

    # -- composition -----------------------------------------------------------------------

    def add_node(self, node: Node) -> None:
        """Put one more node on the rig's bus (e.g. a second babbler).

        Raises:
            ValueError: if a node of that name is already there.
        """
        if node.name in self.nodes:
            raise ValueError(f"the rig already has a node named {node.name!r}")
        node.attach(self._link)
        self.nodes[node.name] = node
        ids = [MESSAGES_BY_NAME[name].frame_id for name in node.listens]
        for frame_id in (*ids, *node.listen_ids):
            self._handlers.setdefault(frame_id, []).append(node.on_frame)
        if type(node).poll is not Node.poll:
            self._timed.append(node)

    # -- state -----------------------------------------------------------------------------

    @property
    def cycle(self) -> int:
        """The rig's period index: SYNC frames seen minus one (-1 before the first)."""
        return self._k

    @property
    def time(self) -> float:
        """Rig time, s (lockstep: start of the present period)."""
        return self._t

    @property
    def bus(self) -> can.BusABC:
        """The rig's bus."""
        return self._bus

    @property
    def clock(self) -> RigClock:
        """The rig's clock."""
        return self._clock

    @property
    def stage(self) -> FaultStage | None:
        """The fault stage, if a schedule was given."""
        return self._stage

    def place(self, theta: float, omega: float = 0.0, x: float = 0.0, v: float = 0.0) -> None:
        """The operator's hand: put the pole and the cart at a state (rad, rad/s, m,
        m/s) and hold them there until the drive next applies a non-zero current, as
        ``hold`` does at the start (the scenario's clock restarts at the release).
        Runs on the rig's thread (:meth:`post`).

        Raises:
            ValueError: if a value is not finite.
        """
        for name, value in (("theta", theta), ("omega", omega), ("x", x), ("v", v)):
            if not math.isfinite(value):
                raise ValueError(f"place: {name} = {value!r} must be finite")

        def put() -> None:
            self.plant.place(theta, omega, x, v)
            self._held = True
            self.released_at = None

        self.post(put)

    def truth(self) -> RigState:
        """The plant's true state and disturbance.

        In lockstep (or with no rig thread), the present instant; while the rig thread
        runs, a consistent snapshot safe to read from any thread: in real time from the
        thread's last wake-up (at most ``max_wait`` old), in lockstep from the last SYNC.
        """
        if self._thread is not None and self._snapshot is not None:
            return self._snapshot
        return self.plant.state()

    def subscribe(self, callback: TruthCallback) -> Callable[[], None]:
        """Call ``callback(cycle, state)`` once per period, at the SYNC instant.

        The callback runs on the rig's thread (in lockstep: inside :meth:`service`)
        and must be quick. Returns a function that unsubscribes it.
        """
        self._subscribers.append(callback)

        def unsubscribe() -> None:
            if callback in self._subscribers:
                self._subscribers.remove(callback)

        return unsubscribe

    def record_truth(self) -> TruthRecorder:
        """Subscribe and return a :class:`TruthRecorder` collecting every period."""
        recorder = TruthRecorder()
        self.subscribe(recorder)
        return recorder

    def health_report(self) -> dict[str, dict[str, int]]:
        """Receive counts of the rig and of each node that judges frames."""
        report = {
            "rig": self.health.as_dict(),
            "encoder": self.encoder.health.as_dict(),
            "drive": self.drive.health.as_dict(),
        }
        session = getattr(self.drive, "session", None)  # the rig protocol's drive only
        if isinstance(session, DriveSession):
            report["drive_auth"] = session.as_dict()
        return report

    # -- driving it ------------------------------------------------------------------------

    def service(self) -> int:
        """Handle every frame waiting on the rig's bus now, inline; never blocks.

        The lockstep seam for an in-process host: call it right after each send
        (at least after each SYNC). In real time without a rig thread it also runs the
        timers that are due.

        Returns:
            The number of frames handled.

        Raises:
            RuntimeError: if the rig's own thread is running (it does this itself).
        """
        if self._thread is not None:
            raise RuntimeError("the rig runs its own thread; do not call service() as well")
        if not self._started:
            self._begin()
        return self._handle_waiting(0)

    def run_once(self, timeout: float | None = None) -> int:
        """Wait up to ``timeout`` s for a frame, then handle all waiting frames and the
        timers that are due. The loop body of the rig thread and of ``python -m
        virtual_rig``.

        Args:
            timeout: longest wait, s; None waits until the next timer (at most
                ``max_wait``).

        Returns:
            The number of frames handled.
        """
        if not self._started:
            self._begin()
        return self._handle_waiting(self.wait_timeout() if timeout is None else timeout)

    def _handle_waiting(self, timeout: float) -> int:
        """Wait up to ``timeout`` s for a frame, handle it and every frame waiting behind
        it, then the posted actions and (real time) the timers that are due."""
        recv = self._bus.recv
        handle = self._on_bus_frame
        n = 0
        msg = recv(timeout)
        while msg is not None:
            handle(msg)
            n += 1
            msg = recv(0)
        if self._posted:
            self._run_posted()
        if self._realtime:
            self._idle()
        return n

    def handle(self, msg: can.Message) -> None:
        """Handle one frame as if the rig had just received it from the bus.

        For benchmarks and unit tests of the rig's own work; a HIL test sends frames
        over the bus instead.
        """
        if not self._started:
            self._begin()
        self._on_bus_frame(msg)

    def wait_timeout(self) -> float:
        """How long :meth:`run_once` may block: until the next timer, at most
        ``max_wait`` s (lockstep: ``max_wait``, timers run at SYNC)."""
        if not self._realtime:
            return self.max_wait
        now = self._clock.now(self._t)
        due = self._next_due(now)
        return min(max(due - now, 0.0), self.max_wait)

    def start(self) -> None:
        """Run the rig on a background thread (``run_once`` in a loop) until :meth:`stop`.

        Raises:
            RuntimeError: if it already runs.
        """
        if self._thread is not None:
            raise RuntimeError("the rig thread is already running")
        if not self._started:
            self._begin()
        self._stop.clear()
        self._snapshot = self.plant.state()
        thread = threading.Thread(target=self._loop, name="virtual-rig", daemon=True)
        self._thread = thread
        thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        """Stop the rig thread (if any) and wait for it, at most ``timeout`` s."""
        thread = self._thread
        if thread is None:
            return
        self._stop.set()
        thread.join(timeout)
        self._thread = None
        self._thread_id = None
        if self._posted:
            self._run_posted()

    @property
    def running(self) -> bool:
        """True while the rig thread runs."""
        return self._thread is not None

    def close(self) -> None:
        """Stop the thread and, if the rig owns it, shut the bus down."""
        self.stop()
        if self._own_bus:
            self._bus.shutdown()

    def __enter__(self) -> VirtualRig:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def post(self, action: Callable[[], None]) -> None:
        """Run ``action`` on the rig's thread: now if no rig thread runs or the caller
        is that thread, else at its next wake-up (within ``max_wait``)."""
        if self._thread is None or threading.get_ident() == self._thread_id:
            action()
            self._drain_local(self._t)
        else:
            self._posted.append(action)

    # -- internals: the loop ---------------------------------------------------------------

    def _begin(self) -> None:
        self._started = True
        self._clock.start(self._t)
        for node in list(self.nodes.values()):
            node.begin(self._t)
        if self._local:
            self._drain_local(self._t)

    def _loop(self) -> None:
        self._thread_id = threading.get_ident()
        stop = self._stop
        while not stop.is_set():
            self.run_once(self.wait_timeout())

    def _run_posted(self) -> None:
        posted = self._posted
        while posted:
            posted.popleft()()
        self._drain_local(self._t)

    def _on_bus_frame(self, msg: can.Message) -> None:
        if msg.arbitration_id == SYNC_ID and self._sync_rx.receive(msg) is None:
            return  # SYNC's id, but no valid SYNC: counted (rig health), no period begins
        if self._realtime:
            self._advance_realtime()
            if msg.arbitration_id == SYNC_ID:
                self._period(self._k + 1, self._t)
        elif msg.arbitration_id == SYNC_ID:
            k = self._k + 1
            t = k * self.period
            if k > 0:
                self._integrate_period()
            self._k = k
            self._t = t
            self._period(k, t)
        t = self._t
        stage = self._stage
        if stage is None:
            self._dispatch(msg, t)
        else:
            for frame in stage.rx(msg, self._k, t):
                self._dispatch(frame, t)
        if self._local:
            self._drain_local(t)

    def _period(self, k: int, t: float) -> None:
        """Work at the start of period k (rig time t): faults, timers, truth."""
        self._k = k
        stage = self._stage
        if stage is not None:
            to_bus, to_nodes = stage.tick(k, t)
            for msg in to_bus:
                self._wire(msg)
            for msg in to_nodes:
                self._dispatch(msg, t)
        for node in self._timed:
            node.poll(t)
        if self._local:
            self._drain_local(t)
        if self._subscribers or self._thread is not None:
            state = self.plant.state()
            self._snapshot = state
            for callback in self._subscribers:
                callback(k, state)

    def _dispatch(self, msg: can.Message, t: float) -> None:
        handlers = self._handlers.get(msg.arbitration_id)
        if handlers is None:
            if msg.is_error_frame or msg.is_extended_id or msg.is_remote_frame or msg.is_fd:
                self.health.bad_frame_type += 1
            elif msg.arbitration_id in MESSAGES_BY_ID:
                self.health.ignored += 1
            else:
                self.health.unknown_id += 1
            return
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame or msg.is_fd:
            self.health.bad_frame_type += 1
            return
        for handler in handlers:
            handler(msg, t)

    def _drain_local(self, t: float) -> None:
        if self._draining:
            return
        self._draining = True
        try:
            local = self._local
            while local:
                self._dispatch(local.popleft(), t)
        finally:
            self._draining = False

    # -- internals: sending ----------------------------------------------------------------

    def _send(self, msg: can.Message, at: float | None = None) -> None:
        if self._realtime and at is not None and at > self._t + TIME_EPS:
            heapq.heappush(self._deferred, (at, next(self._seq), msg))
            return
        stage = self._stage
        if stage is None:
            self._wire(msg)
        else:
            for frame in stage.tx(msg, self._k, self._t):
                self._wire(frame)

    def _wire(self, msg: can.Message) -> None:
        try:
            self._bus.send(msg)
        except can.CanError:
            self.health.tx_failed += 1
            return
        if msg.arbitration_id in self._handlers:
            self._local.append(msg)

    # -- internals: physics ----------------------------------------------------------------

    def _release(self) -> None:
        """The hand lets go: from now on the physics runs; the scenario clock starts."""
        self._held = False
        plant = self.plant
        self.released_at = plant.t
        scn = plant.scenario
        if scn is not None:
            plant.set_scenario(dataclasses.replace(scn, start=plant.t))

    def _apply_current(self, current_A: float, from_frame: bool) -> None:
        if self._held and current_A != 0.0 and (self._realtime or not from_frame
                                                 or self._delay == 0.0):
            # takes effect now (real time, or no modelled delay): the hand lets go now;
            # a delayed lockstep command releases inside _integrate_period instead
            if self._realtime:
                self._advance_realtime()
            self._release()
        if from_frame and self._delay > 0.0:
            # Lockstep: every frame of period k acts at t_k + command_delay; the last
            # one handled wins, as it would on the drive.
            self._pending = current_A
            return
        # The drive's own decision, or no modelled delay: at once, and it overrides a
        # command still waiting for its effect time (a fault beats an older command).
        self._pending = None
        self.plant.set_command(current_A)

    def _integrate_period(self) -> None:
        """Lockstep: integrate one period; a command waiting for t_k + command_delay
        switches inside it. Only fixed lengths enter (never differences of times), so
        every period has the same sub-steps and a run is bit-identical."""
        plant = self.plant
        pending = self._pending
        if self._held:
            current = plant.actuator.command if pending is None else pending
            if current == 0.0:
                self._pending = None
                plant.hold_at(plant.t + self.period)
                return
            # the first non-zero current takes effect at t_k + delay: held until then
            delay = self._delay if pending is not None else 0.0
            if delay > 0.0:
                plant.hold_at(plant.t + delay)
            self._release()
            self._pending = None
            plant.step(self.period - delay, current)
            return
        if pending is None:
            plant.step(self.period, None)  # the latched command holds
        else:
            self._pending = None
            plant.step_delayed(self.period, self._delay, pending)

    def _advance_realtime(self) -> None:
        now = self._clock.now(self._t)
        if now > self.plant.t:
            if self._held:
                self.plant.hold_at(now)
            else:
                self.plant.advance_to(now)
        self._t = now

    def _next_due(self, now: float) -> float:
        due = math.inf
        for node in self._timed:
            node_due = node.next_due()
            if node_due < due:
                due = node_due
        if self._deferred:
            due = min(due, self._deferred[0][0])
        if self._stage is not None:
            due = min(due, self._stage.next_due(now))
        return due

    def _idle(self) -> None:
        """Real time: advance to now; send deferred frames; run due timers and faults."""
        self._advance_realtime()
        t = self._t
        deferred = self._deferred
        while deferred and deferred[0][0] <= t + TIME_EPS:
            _, _, msg = heapq.heappop(deferred)
            stage = self._stage
            frames: Iterable[can.Message] = (
                (msg,) if stage is None else stage.tx(msg, self._k, t)
            )
            for frame in frames:
                self._wire(frame)
        stage = self._stage
        if stage is not None:
            to_bus, to_nodes = stage.tick(self._k, t)
            for msg in to_bus:
                self._wire(msg)
            for msg in to_nodes:
                self._dispatch(msg, t)
        for node in self._timed:
            if node.next_due() <= t + TIME_EPS:
                node.poll(t)
        if self._local:
            self._drain_local(t)
        if self._thread is not None:
            self._snapshot = self.plant.state()

    def __repr__(self) -> str:
        return (
            f"VirtualRig(profile={self.profile.name!r}, clock={self._clock.name!r}, "
            f"cycle={self._k}, t={self._t:.6f})"
        )

