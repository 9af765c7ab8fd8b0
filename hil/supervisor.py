"""The safety supervisor: startup procedure, trips, e-stop latch (DESIGN.md, "Safety").

States, each named in the log::

    DISCONNECTED → CHECKING → WAIT_CAPTURE → ARMING → RUNNING → STOPPED
                      └───────────┴────────────┴─────────┴──→ ESTOP (latched)

The supervisor is pure logic: the loop feeds it one :class:`Observation` per cycle and
executes the :class:`Decision` it returns. It never touches the bus or a clock.

* CHECKING: frames arrive (bus up), the drive reports, disabled and fault-free; the
  encoder answered every SYNC; no new link errors; no frame on the host's own identifiers
  from another node (a second commander); readings plausible (cart inside its soft
  limits and still, encoder status clean). All of it for ``check_time``.
* WAIT_CAPTURE (only once the operator asked to arm, or ``auto_arm``): the pendulum held
  inside ``capture_window`` and nearly still for ``capture_hold``.
* ARMING: request enable and wait (``enable_timeout``) for the drive to report operation
  enabled; then reset the estimators from the measurement and ramp the current limit from
  ``ramp_start_fraction`` to full over ``ramp_time`` while the controller runs.
* RUNNING: the controller has the full current limit.
* STOPPED: a controlled stop (end of run, operator stop): zero current, drive disabled.
* ESTOP: zero current, drive disabled, ESTOP_HOST sent every cycle; latched until the
  operator resets, and a reset goes back to CHECKING, never straight to motion. How a
  trip gets there is its **reaction** (:mod:`hil.reactions`, ``[supervisor.reactions]``):
  STO sends ESTOP_HOST at once; SS1, for a trip while the drive may be enabled, first
  has a *braking phase*: the decision asks for a quick stop every cycle (the drive brakes
  the cart to rest on its own) until the drive reports it is neither enabled nor braking
  any more, or reports a fault, or its status goes stale, or an ESTOP frame arrives, or
  ``ss1_timeout`` passed; then ESTOP_HOST as for STO. Both steps are events.

Trips come from a list of **monitors** (:mod:`hil.monitors`): each is called every cycle,
observation in, a finding or None out; while the drive may be enabled (ARMING, RUNNING)
the first finding sends ESTOP in the cycle that detects it. The default list
(:func:`default_monitors`) holds today's trips: a frame on the host's own identifiers
from another node; no valid encoder frame for more than ``stale_periods`` (a frame whose
encoder status flags its sample, or a sample refused as implausible, counts as none);
``sensor_reject_max`` implausible samples within ``sensor_reject_window``; more than
``e2e_max_errors`` link errors in the last ``e2e_window`` cycles; a drive fault (a FAULT
or FAULT_REACTION_ACTIVE state, or fault bits), the drive's status going stale, or the
drive leaving operation enabled once it had reported it; the drive's measured current
not following the commands (``tracking_*``); a non-finite controller output; |θ| beyond
``theta_balance``, the cart beyond ``cart_soft_limit`` or faster than
``cart_speed_limit``; an overrun streak of ``overrun_streak`` cycles, or more than
``overrun_window_max`` overruns in the last ``overrun_window`` cycles (overruns in the
first ``overrun_grace`` of the run are forgiven, not merely held back); with the rig's
model known (:func:`model_facts`), an encoder that reads still where the nominal model
says it must move (MODEL_MISMATCH), and a cart that could not stop inside its soft limit
at the quick stop's deceleration (STOPPING_DISTANCE). An ESTOP frame
from any node trips in every state. Before arming the drive is disabled, so a failed
check only holds the startup in CHECKING, with the reason in the log.

Reset. An operator reset acts only on a latched ESTOP or a STOPPED run, in the cycle it
arrives (one pressed at any other time is dropped and logged, so that it cannot clear a
later trip by itself). It goes to CHECKING and pulses the drive's fault reset; while the
drive still reports a fault it pulses again every ``fault_reset_interval`` for at most
``fault_reset_timeout`` (a drive refuses a reset while the cause persists, e.g. within its
hold time after the last ESTOP frame). Then the whole startup runs again.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from enum import Enum
from typing import NamedTuple

from controller.model import CartPoleParams
from controller.model_observer import ModelObserver, ModelTolerance, late_limit
from drivers.calibration import RigCalibration
from drivers.protocol import EstopReason, encoder_status_names
from hil.model_monitors import ModelConsistency, ModelFacts, StoppingDistance, brake_deceleration
from hil.monitors import (
    ActuatorTracking,
    DriveHealth,
    Finding,
    ForeignSender,
    ImplausibleSensor,
    LinkErrors,
    Monitor,
    MotionLimits,
    NonFiniteOutput,
    Observation,
    Overruns,
    StaleEncoder,
    Trip,
    observation,
    observation_from,
    observation_head,
)
from hil.reactions import Reaction, check_reactions, reaction_table

__all__ = ["ACTIVE", "Decision", "Event", "Finding", "ModelFacts", "Monitor", "Observation",
           "State", "Supervisor", "SupervisorConfig", "Trip", "default_monitors",
           "make_model_observer", "model_facts", "observation", "observation_from",
           "observation_head"]


class State(Enum):
    """Supervisor states (DESIGN.md)."""

    DISCONNECTED = "DISCONNECTED"
    CHECKING = "CHECKING"
    WAIT_CAPTURE = "WAIT_CAPTURE"
    ARMING = "ARMING"
    RUNNING = "RUNNING"
    STOPPED = "STOPPED"
    ESTOP = "ESTOP"


#: States in which the drive may be enabled (motion trips apply).
ACTIVE = frozenset({State.ARMING, State.RUNNING})
#: the same for the every-cycle test: ``in`` a tuple compares identities, ``in`` a set
#: hashes the state first (``Enum.__hash__``, a Python call)
_ACTIVE = tuple(ACTIVE)
#: the states the every-cycle step tests, read once: a member read off its class
#: (``State.ESTOP``) is a Python-level lookup in 3.11 (the class's ``EnumType.__getattr__``
#: hook, ~0.5 k instructions each; six a running cycle)
_ESTOP, _STOPPED, _ARMING, _RUNNING = State.ESTOP, State.STOPPED, State.ARMING, State.RUNNING


@dataclass(frozen=True, slots=True)
class SupervisorConfig:
    """Limits and timings of the startup and safety procedure (SI units; times in s).

    Attributes:
        period: control period.
        theta_balance: |θ| beyond this trips while active, rad.
        capture_window: |θ| must be inside this to arm, rad.
        capture_rate: |θ̇| must be below this to arm ("nearly still"), rad/s.
        capture_hold: how long the pendulum must be held captured.
        cart_soft_limit: |x| beyond this trips while active (and fails CHECKING), m.
        cart_speed_limit: |ẋ| beyond this trips while active, m/s.
        check_rate: |ẋ| must be below this in CHECKING (cart at rest), m/s.
        stale_periods: more periods than this without a valid encoder frame trips.
        e2e_window, e2e_max_errors: link-error rate trip (cycles, count).
        overrun_grace: no overrun trip during this long after the loop starts.
        overrun_streak: this many consecutive overrun cycles trip.
        overrun_window, overrun_window_max: more than max overruns in window cycles trip.
        check_time: how long every CHECKING condition must hold.
        enable_timeout: how long ARMING waits for the drive to report operation enabled.
        fault_reset_interval: after an operator reset, the drive's fault reset is pulsed
            again this often while the drive still reports a fault.
        fault_reset_timeout: ... for at most this long after the reset.
        ramp_time: current-limit ramp in ARMING.
        ramp_start_fraction: the ramp's start, as a fraction of ``current_limit``.
        current_limit: full current limit, A.
        auto_arm: go from CHECKING to WAIT_CAPTURE without an operator request.
        tracking_tau: the drive's current loop as the actuator-tracking monitor models
            it: a first-order lag of this time constant, s (0: it follows at once) ...
        tracking_delay: ... that takes each command this long after the start of the
            cycle that sent it (the host's compute and the frame's bus time), s ...
        tracking_tolerance: ... a measured current (DRIVE_STATUS) further than this from
            what the model spans is a mismatch, A ...
        tracking_window: ... and a mismatch in every report for this long trips
            ACTUATOR_TRACKING, s (0: the first mismatching report).
        sensor_theta_rate_max, sensor_theta_accel_max: the largest |θ̇| (rad/s) and |θ̈|
            (rad/s²) the plant can reach; a sample that moved further is refused ...
        sensor_x_rate_max, sensor_x_accel_max: ... and the same for the cart (m/s,
            m/s²) ...
        sensor_count_error: ... allowing each sample this many counts of the encoder's
            quantum of error (rounding, noise; at least half a count) ...
        sensor_time_error: ... and, in real time (where a sample's time is known from
            its deadline and its frame's receive timestamp, to within their
            disagreement), this much more error in its time, s (the variation of the
            sensor's own latency: a frame's arbitration wait).
        sensor_reject_max, sensor_reject_window: this many refused samples within this
            many s trip IMPLAUSIBLE_SENSOR.
        ss1_timeout: the longest braking phase of an SS1 stop: then ESTOP_HOST (STO) even
            if the drive still reports it is braking (longer than the drive's own
            quick-stop timeout, so that the drive normally ends it).
        reactions: trip name → ``"STO"`` or ``"SS1"``, over the defaults of
            :mod:`hil.reactions` (``[supervisor.reactions]`` in a profile).

    The model monitors (model consistency, the predictive cart limit; issue 12):

    Attributes:
        model_bandwidth: the force-fed model observer's poles, rad/s (at most 2/period).
        model_delay: from the command to the force on the cart, s (at most a period):
            the drive's reaction and its current loop.
        model_rel_tol_theta, model_rel_tol_x: relative error of the nominal model's
            terms of θ̈ and ẍ, in [0, 1) (parameters, force constant: ±20 % in the
            pole's length and both masses make the θ̈ term up to 56 % larger).
        model_accel_tol_theta: what the model leaves out of θ̈ (friction, disturbances,
            their effect through the cart), rad/s².
        model_accel_tol_x: ... of ẍ, m/s².
        model_still_counts: a sample within this many counts of a run's first reads
            still (1: a sensor that dithers by one count is still).
        model_window: the longest window over which a still run is judged against the
            model, s (at least 2 periods): longer windows see weaker forces, but the
            model's error bound grows with the window's square.
        model_holdoff: model consistency is judged from this long after arming (the
            operator's hand may hold the pole while the current ramps), s.
        model_jitter: how far a sample may be off its instant in real time (the loop's
            wake jitter), s, at most a period; a lockstep run's samples are exact (0).
        model_still_timeout: both encoders reading still for this long trips
            MODEL_MISMATCH, s (0: never). Plausibility, not the model's guarantee: a
            pendulum in closed loop is never that still (rig-sim: 0.11 s at most). Measure
            your rig's longest before you lower it.
        model_still_timeout_x: the cart's encoder alone reading still for this long
            trips, s (0: never): the cart must move to balance the pole (rig-sim, every
            controller and scenario: 0.10 s at most), so a frozen cart count is caught
            within it even while the pole's reads live.
        brake_current: the current the drive's quick stop (SS1) brakes with, A.
        stop_latency: from a trip to the drive braking at ``brake_current``, s.
    """

    period: float = 1e-3
    theta_balance: float = 0.35
    capture_window: float = 0.05
    capture_rate: float = 0.2
    capture_hold: float = 0.5
    cart_soft_limit: float = 0.3
    cart_speed_limit: float = 1.5
    check_rate: float = 0.05
    stale_periods: int = 3
    e2e_window: int = 1000
    e2e_max_errors: int = 10
    overrun_grace: float = 0.5
    overrun_streak: int = 5
    overrun_window: int = 1000
    overrun_window_max: int = 10
    check_time: float = 0.2
    enable_timeout: float = 0.1
    fault_reset_interval: float = 0.02
    fault_reset_timeout: float = 1.0
    ramp_time: float = 0.5
    ramp_start_fraction: float = 0.2
    current_limit: float = 2.4
    auto_arm: bool = False
    # -- content monitors: actuator tracking, sensor plausibility (foreign sender: none) --
    tracking_tau: float = 0.16e-3
    tracking_delay: float = 0.5e-3
    tracking_tolerance: float = 0.05
    tracking_window: float = 0.02
    sensor_theta_rate_max: float = 20.0
    sensor_theta_accel_max: float = 2000.0
    sensor_x_rate_max: float = 10.0
    sensor_x_accel_max: float = 300.0
    sensor_count_error: float = 1.0
    sensor_time_error: float = 0.1e-3
    sensor_reject_max: int = 3
    sensor_reject_window: float = 1.0
    ss1_timeout: float = 1.0
    reactions: dict[str, str] = field(default_factory=dict, hash=False)
    # -- the model monitors (issue 12)
    model_bandwidth: float = 200.0
    model_delay: float = 0.0005
    model_rel_tol_theta: float = 0.6
    model_rel_tol_x: float = 0.3
    model_accel_tol_theta: float = 1.0
    model_accel_tol_x: float = 1.0
    model_still_counts: int = 1
    model_window: float = 0.1
    model_holdoff: float = 0.5
    model_jitter: float = 0.0002
    model_still_timeout: float = 0.5
    model_still_timeout_x: float = 0.5
    brake_current: float = 1.5
    stop_latency: float = 0.003

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name == "reactions":
                if not (isinstance(self.reactions, dict)
                        and all(isinstance(k, str) for k in self.reactions)):
                    raise ValueError(f"supervisor.reactions = {self.reactions!r}: must be a"
                                     " table of trip names to \"STO\" or \"SS1\"")
                check_reactions(self.reactions)
                continue
            v = getattr(self, f.name)
            if f.name in _POSITIVE and not (isinstance(v, int | float) and v > 0):
                raise ValueError(f"supervisor.{f.name} = {v!r}: must be a finite number > 0")
            if f.type in ("bool", bool):
                if not isinstance(v, bool):
                    raise ValueError(f"supervisor.{f.name} = {v!r}: must be true or false")
                continue
            if f.type in ("int", int):
                if not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
                    raise ValueError(f"supervisor.{f.name} = {v!r}: must be an integer >= 1")
                continue
            if not (isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
                    and v >= 0):
                raise ValueError(f"supervisor.{f.name} = {v!r}: must be a finite number >= 0")
        if not 0 < self.ramp_start_fraction <= 1:
            raise ValueError(
                f"supervisor.ramp_start_fraction = {self.ramp_start_fraction!r}: must be in (0, 1]"
            )
        if self.capture_window > self.theta_balance:
            raise ValueError(
                f"supervisor.capture_window = {self.capture_window} rad is wider than"
                f" theta_balance = {self.theta_balance} rad: arming would trip at once"
            )
        self._check_model()
        for count, window in (("e2e_max_errors", "e2e_window"),
                              ("overrun_window_max", "overrun_window")):
            if getattr(self, count) > getattr(self, window):
                raise ValueError(
                    f"supervisor.{count} = {getattr(self, count)!r}: must not exceed"
                    f" supervisor.{window} = {getattr(self, window)!r} (a count of cycles"
                    " within that window)")
        self._check_content_monitors()

    def _check_content_monitors(self) -> None:
        """The ranges of the actuator-tracking and sensor-plausibility keys."""
        if self.tracking_tau > 0.1:
            raise ValueError(f"supervisor.tracking_tau = {self.tracking_tau!r}: must be in"
                             " [0, 0.1] s (a drive's current loop; 0 follows at once)")
        if self.tracking_delay > 0.01:
            raise ValueError(f"supervisor.tracking_delay = {self.tracking_delay!r}: must be in"
                             " [0, 0.01] s (the command's transport delay to the drive)")
        if self.tracking_tolerance > self.current_limit:
            raise ValueError(
                f"supervisor.tracking_tolerance = {self.tracking_tolerance!r} A: must not"
                f" exceed current_limit = {self.current_limit!r} A (it could never trip)")
        if self.tracking_window > 1.0:
            raise ValueError(f"supervisor.tracking_window = {self.tracking_window!r}: must be"
                             " in [0, 1] s")
        if not 0.5 <= self.sensor_count_error <= 1000:
            raise ValueError(
                f"supervisor.sensor_count_error = {self.sensor_count_error!r}: must be in"
                " [0.5, 1000] counts (a sample's error, at least the rounding's half count)")
        if self.sensor_time_error > 0.01:
            raise ValueError(f"supervisor.sensor_time_error = {self.sensor_time_error!r}: must"
                             " be in [0, 0.01] s")
        if self.sensor_reject_window > 60.0:
            raise ValueError(f"supervisor.sensor_reject_window = {self.sensor_reject_window!r}:"
                             " must be in (0, 60] s")


    def _check_model(self) -> None:
        """The model monitors' keys, beyond the shared checks of __post_init__."""
        if self.model_bandwidth * self.period > 2.0:
            raise ValueError(
                f"supervisor.model_bandwidth = {self.model_bandwidth!r} rad/s: at most"
                f" 2/period = {2.0 / self.period:g} rad/s (faster poles only pass the"
                " encoders' quantisation through)")
        for key in ("model_delay", "model_jitter"):
            if getattr(self, key) > self.period:
                raise ValueError(f"supervisor.{key} = {getattr(self, key)!r} s: at most the"
                                 f" period ({self.period} s)")
        for key in ("model_rel_tol_theta", "model_rel_tol_x"):
            if not getattr(self, key) < 1.0:
                raise ValueError(f"supervisor.{key} = {getattr(self, key)!r}: must be in"
                                 " [0, 1) (a fraction of the model's terms)")
        if not 2 * self.period <= self.model_window <= 10.0:
            raise ValueError(f"supervisor.model_window = {self.model_window!r} s: must be"
                             f" in [2 periods = {2 * self.period:g} s, 10 s]")
        limit = late_limit(self.model_bandwidth, self.period)
        if self.model_jitter > limit:
            raise ValueError(
                f"supervisor.model_jitter = {self.model_jitter!r} s: at most {limit:.3g} s for"
                f" model_bandwidth = {self.model_bandwidth:g} rad/s at a {self.period:g} s"
                " period (a later sample feeds the model observer's rate bound back into"
                " itself); lower model_bandwidth or model_jitter")
        if self.stop_latency > 0.1:
            raise ValueError(f"supervisor.stop_latency = {self.stop_latency!r} s: at most 0.1"
                             " s (the reaction to a trip is a few periods)")


_POSITIVE = frozenset({"period", "theta_balance", "capture_window", "cart_soft_limit",
                       "cart_speed_limit", "current_limit", "fault_reset_interval",
                       "tracking_tolerance", "sensor_theta_rate_max",
                       "sensor_theta_accel_max", "sensor_x_rate_max", "sensor_x_accel_max",
                       "sensor_reject_window", "ss1_timeout",
                       "model_bandwidth", "brake_current"})


class Decision(NamedTuple):
    """What the loop must do this cycle.

    Attributes:
        state: the state after this cycle.
        enable: request the drive enabled.
        use_controller: the command comes from the controller (else 0 A).
        current_limit: the limit in force, A (ramped in ARMING, 0 when not active).
        estop: send ESTOP_HOST with this reason this cycle, or None.
        fault_reset: pulse the drive's fault reset this cycle.
        reset_controller: reset the controller from this cycle's measurement first.
        quick_stop: command the drive's quick stop this cycle (the braking phase of an
            SS1 stop: ESTOP, ``estop`` None until the braking is over).
    """

    state: State
    enable: bool
    use_controller: bool
    current_limit: float
    estop: EstopReason | None
    fault_reset: bool
    reset_controller: bool
    quick_stop: bool


class Event(NamedTuple):
    """A state change or trip, for the log: level is a foxglove.Log level (1-5)."""

    t: float
    level: int
    state: State
    message: str


INFO, WARNING, ERROR = 2, 3, 4


def default_monitors(config: SupervisorConfig,
                     facts: ModelFacts | None = None) -> list[Monitor]:
    """Today's trips as monitors, in the order they are judged (see :mod:`hil.monitors`).

    The model monitors (:class:`ModelConsistency`, :class:`StoppingDistance`) need what
    the rig's calibration and model say (``facts``, :func:`model_facts`); without it they
    are left out (a supervisor judged on its own, as in the state machine's tests)."""
    monitors: list[Monitor] = [
        ForeignSender(),
        StaleEncoder(config.stale_periods),
        ImplausibleSensor(config.sensor_reject_max, config.sensor_reject_window),
        LinkErrors(config.e2e_window, config.e2e_max_errors),
        DriveHealth(),
        ActuatorTracking(config.period, config.tracking_tau, config.tracking_delay,
                         config.current_limit, config.tracking_tolerance,
                         config.tracking_window),
        NonFiniteOutput(),
        MotionLimits(config.theta_balance, config.cart_soft_limit, config.cart_speed_limit),
        Overruns(config.overrun_grace, config.overrun_streak, config.overrun_window,
                 config.overrun_window_max),
    ]
    if facts is not None:
        monitors += [
            ModelConsistency(facts, config.model_still_counts, config.model_window,
                             config.model_holdoff, config.period,
                             config.model_still_timeout, config.model_still_timeout_x),
            StoppingDistance(config.cart_soft_limit, facts.brake_decel, config.stop_latency),
        ]
    return monitors


def model_facts(config: SupervisorConfig, calibration: RigCalibration,
                plant: CartPoleParams, realtime: bool = False) -> ModelFacts:
    """The encoders' resolutions, the quick stop's guaranteed deceleration, and how far a
    sample may be off its instant (``model_jitter`` in real time, 0 in lockstep).

    Raises:
        ValueError: when ``brake_current`` guarantees no deceleration under the model's
            tolerances (worded as ``supervisor.brake_current = ...``).
    """
    decel = brake_deceleration(config.brake_current, calibration.drive.force_constant_N_per_A,
                               plant.m_t, config.model_rel_tol_x, config.model_accel_tol_x)
    if not decel > 0:
        raise ValueError(
            f"supervisor.brake_current = {config.brake_current!r} A: with the force constant"
            f" {calibration.drive.force_constant_N_per_A} N/A and the nominal mass"
            f" {plant.m_t} kg it guarantees no deceleration under the model's tolerances"
            f" ((1 - model_rel_tol_x)·I·K_f/m - model_accel_tol_x = {decel:.3g} m/s²);"
            " raise it to the drive's quick-stop current")
    return ModelFacts(theta_quantum=calibration.angle.rad_per_count,
                      x_quantum=1.0 / calibration.cart.counts_per_metre, brake_decel=decel,
                      jitter=config.model_jitter if realtime else 0.0)


def make_model_observer(config: SupervisorConfig, calibration: RigCalibration,
                        plant: CartPoleParams, realtime: bool = False) -> ModelObserver:
    """The force-fed observer whose estimates and bounds the model monitors judge (its
    samples' jitter ``model_jitter`` in real time, 0 in lockstep)."""
    tol = ModelTolerance(rel_theta=config.model_rel_tol_theta, rel_x=config.model_rel_tol_x,
                         abs_theta=config.model_accel_tol_theta,
                         abs_x=config.model_accel_tol_x)
    return ModelObserver(plant, config.period, config.model_bandwidth, config.model_delay, tol,
                         theta_quantum=calibration.angle.rad_per_count,
                         x_quantum=1.0 / calibration.cart.counts_per_metre,
                         jitter=config.model_jitter if realtime else 0.0)


class Supervisor:
    """The state machine. Feed :meth:`step` once per cycle; drain :attr:`events`.

    Args:
        config: limits and timings.
        monitors: the trips, judged in order every cycle (default:
            :func:`default_monitors` of ``config``).

    Attributes:
        reactions: every trip's reaction (:mod:`hil.reactions`), from the config.
        braking: in ESTOP, the braking phase of an SS1 stop is on (the decision asks
            for the quick stop; ESTOP_HOST comes when it ends).
    """

    def __init__(self, config: SupervisorConfig,
                 monitors: Sequence[Monitor] | None = None) -> None:
        self.config = config
        self.monitors: tuple[Monitor, ...] = tuple(
            default_monitors(config) if monitors is None else monitors)
        self.reactions: dict[Trip, Reaction] = reaction_table(config.reactions)
        self.braking = False
        self._brake_since = 0.0
        self.state = State.DISCONNECTED
        self.trip: Trip | None = None
        self.trip_detail = ""
        self.events: list[Event] = []
        self._arm_requested = config.auto_arm
        self._stop_requested = False
        self._reset_requested = False
        self._reset_t: float | None = None  # the last operator reset (fault-reset retries)
        self._reset_pulse_t = 0.0
        self._since = 0.0  # when the current state (or sub-phase) began
        self._cond_since: float | None = None  # start of the current "conditions hold" run
        self._ramp_start: float | None = None
        self._t_start: float | None = None
        self._link_errors: int | None = None  # the previous cycle's count (CHECKING)
        self._new_link_errors = False
        self._foreign = 0  # the previous cycle's count of foreign frames (CHECKING)
        self._new_foreign = 0
        self._why_not = ""
        self._capture_t: float | None = None
        self._estop_reason = EstopReason.OTHER
        self._last_decision: Decision | None = None
        self._last_key: tuple[object, ...] | None = None  # what it was made of (_decide)
        #: every CHECKING condition has held for ``check_time`` (pre-flight result)
        self.checks_ok = False

    # -- operator actions -------------------------------------------------------------
    @property
    def waiting_for(self) -> str:
        """The CHECKING condition not met at the last step ('' when all are)."""
        return self._why_not

    def request_arm(self) -> None:
        """Operator: proceed from CHECKING to WAIT_CAPTURE once the checks pass."""
        self._arm_requested = True

    def request_stop(self) -> None:
        """Operator or end of run: a controlled stop at the next cycle."""
        self._stop_requested = True

    def request_reset(self) -> None:
        """Operator: clear a latched ESTOP (or a STOPPED run) and start over at CHECKING.

        Acts at the next :meth:`step` only; in any other state it is dropped (and logged).
        It never restarts motion by itself: the startup procedure runs again, and arming
        needs ``auto_arm`` or a new :meth:`request_arm`.
        """
        self._reset_requested = True

    def trip_now(self, trip: Trip, detail: str, t: float, *, sto: bool = False) -> Decision:
        """Latch ESTOP immediately (exceptions, signals), with the trip's reaction, or STO
        if ``sto`` (the loop ends now: no cycles are left to brake in). Returns the
        ESTOP decision."""
        self._enter_estop(trip, detail, t, sto=sto)
        return self._decide(t, reset_controller=False, fault_reset=False)

    def end_braking(self, t: float, why: str) -> EstopReason | None:
        """Cut the braking phase of an SS1 stop short (the loop ends now): STO.

        Returns:
            The ESTOP reason to send now, or None if no braking phase was on.
        """
        if not self.braking:
            return None
        self._end_braking(t, why, WARNING)
        return self._estop_reason

    # -- the per-cycle step -----------------------------------------------------------
    def step(self, o: Observation) -> Decision:
        """Judge one cycle and return what the loop must do."""
        t = o.t
        if self._t_start is None:
            self._t_start = t
            self._enter(State.CHECKING, t, "supervisor started")
        finding = self._watch(o)
        state = self.state
        reset = self._reset_requested
        self._reset_requested = False  # a reset acts in the cycle it arrives, or never
        if reset and state is not _ESTOP and state is not _STOPPED:
            self._event(t, WARNING, f"operator reset ignored: nothing latched in {state.value}")
        if o.estop_frame is not None and state is not _ESTOP:
            try:
                reason = EstopReason(o.estop_frame)
            except ValueError:
                reason = EstopReason.OTHER
            self._enter_estop(Trip.ESTOP_FRAME, f"ESTOP frame from another node, reason"
                              f" {reason.name}", t, reason)
            return self._decide(t, False, False)
        if state is _ESTOP or state is _STOPPED:
            if self.braking:
                return self._step_braking(o, reset)
            return self._step_latched(t, reset)
        if self._stop_requested:
            self._stop_requested = False
            self._enter(State.STOPPED, t, "controlled stop")
            return self._decide(t, False, False)
        if state in _ACTIVE:
            return self._step_active(o, finding)
        return self._step_startup(o)

    def _watch(self, o: Observation) -> Finding | None:
        """Every monitor sees every cycle (so that those that count miss none); the first
        finding, in list order, is the one acted on."""
        found: Finding | None = None
        for m in self.monitors:
            f = m.check(o)
            if found is None:
                found = f
        n = o.link_errors
        self._new_link_errors = self._link_errors is not None and n != self._link_errors
        self._link_errors = n
        foreign = o.foreign_frames  # (an observation without the count says 0)
        self._new_foreign = foreign - self._foreign if foreign > self._foreign else 0
        if foreign > self._foreign:
            self._foreign = foreign
        return found

    def _step_latched(self, t: float, reset: bool) -> Decision:
        """ESTOP or STOPPED: stay, unless the operator's reset starts over at CHECKING."""
        if not reset:
            return self._decide(t, False, False)
        self.trip = None
        self.trip_detail = ""
        self._arm_requested = self.config.auto_arm
        self._stop_requested = False
        self._reset_t = self._reset_pulse_t = t
        self._enter(State.CHECKING, t, "operator reset")
        return self._decide(t, False, True)

    def _step_braking(self, o: Observation, reset: bool) -> Decision:
        """ESTOP's SS1 braking phase: ask for the quick stop until the drive has ended
        it (or can no longer be trusted to), then ESTOP_HOST."""
        t = o.t
        if reset:
            self._event(t, WARNING, "operator reset ignored: the drive is still braking"
                        " (SS1); reset once the stop is latched")
        why, level = self._braking_over(o)
        if why:
            self._end_braking(t, why, level)
        return self._decide(t, False, False)

    def _braking_over(self, o: Observation) -> tuple[str, int]:
        """Why the braking phase ends this cycle ('' if it goes on), and how loudly."""
        if o.estop_frame is not None:
            try:
                reason = EstopReason(o.estop_frame).name
            except ValueError:
                reason = str(o.estop_frame)
            return f"an ESTOP frame (reason {reason}) arrived while braking", ERROR
        if o.drive_fault:
            return "the drive reports a fault while braking", ERROR
        if not o.drive_seen:
            return "the drive's status went stale while braking", ERROR
        if not (o.drive_enabled or o.drive_braking):
            return "the drive reports it has ended its quick stop", INFO
        if o.t - self._brake_since >= self.config.ss1_timeout - 1e-9:
            return (f"the drive still brakes after ss1_timeout = {self.config.ss1_timeout}"
                    " s", ERROR)
        return "", INFO

    def _end_braking(self, t: float, why: str, level: int) -> None:
        self.braking = False
        self._event(t, level, f"SS1 braking over after {t - self._brake_since:.3f} s: {why};"
                    " STO: ESTOP_HOST")

    def _step_active(self, o: Observation, finding: Finding | None) -> Decision:
        """ARMING and RUNNING: trip on a finding; in ARMING wait for the drive to report
        operation enabled (then reset the estimators and ramp), then go RUNNING."""
        cfg = self.config
        t = o.t
        if finding is not None:
            self._enter_estop(finding.trip, finding.detail, t)
            return self._decide(t, False, False)
        reset_controller = False
        if self.state is _ARMING:
            if self._ramp_start is None:
                if o.drive_enabled:
                    self._ramp_start = t
                    reset_controller = True
                    self._event(t, INFO, "drive enabled; estimators reset; ramping limit")
                elif t - self._since > cfg.enable_timeout:
                    self._enter_estop(Trip.DRIVE_FAULT,
                                      "drive did not report operation enabled within"
                                      f" {cfg.enable_timeout} s", t)
                    return self._decide(t, False, False)
            elif t - self._ramp_start >= cfg.ramp_time:
                self._enter(State.RUNNING, t, "current limit at full; running")
        return self._decide(t, reset_controller, False)

    def _step_startup(self, o: Observation) -> Decision:
        """CHECKING and WAIT_CAPTURE: the drive is disabled; a failed check holds the
        startup (WAIT_CAPTURE falls back to CHECKING)."""
        t = o.t
        why = self._check_failure(o)
        fault_reset = self._fault_reset_pulse(o, t)
        if o.drive_fault and self._reset_t is not None \
                and t - self._reset_t > self.config.fault_reset_timeout:
            why = self._fault_persists()
        if why:
            self.checks_ok = False
            if self.state is State.WAIT_CAPTURE:
                self._enter(State.CHECKING, t, f"check failed: {why}", WARNING)
            elif why != self._why_not:
                self._event(t, INFO, f"checking: waiting for {why}")
            self._why_not = why
            self._cond_since = None
            return self._decide(t, False, fault_reset)
        self._why_not = ""
        if self.state is State.CHECKING:
            self._checking_held(t)
        else:
            self._wait_capture(o)
        return self._decide(t, False, False)

    def _fault_reset_pulse(self, o: Observation, t: float) -> bool:
        """After the operator's reset, pulse the fault reset again every
        ``fault_reset_interval`` while the drive refuses it, for ``fault_reset_timeout``."""
        if not o.drive_fault:
            self._reset_t = None
            return False
        if self._reset_t is None or t - self._reset_t > self.config.fault_reset_timeout:
            return False
        if t - self._reset_pulse_t >= self.config.fault_reset_interval - 1e-9:
            self._reset_pulse_t = t
            return True
        return False

    def _fault_persists(self) -> str:
        return (f"the drive fault to be cleared (still faulted {self.config.fault_reset_timeout}"
                " s after the operator reset: its cause persists; reset again once it"
                " is gone)")

    def _checking_held(self, t: float) -> None:
        held = self._held(t, self.config.check_time)
        if held and not self.checks_ok:
            self.checks_ok = True
            if not self._arm_requested:
                self._event(t, INFO, "checks passed; waiting for the operator to arm")
        if held and self._arm_requested:
            self._enter(State.WAIT_CAPTURE, t, "checks passed; waiting for capture")

    def _wait_capture(self, o: Observation) -> None:
        cfg = self.config
        t = o.t
        if not (abs(o.theta) <= cfg.capture_window and abs(o.theta_dot) <= cfg.capture_rate):
            self._cond_since = t  # restart the hold (the checks still hold)
            self._capture_t = None
            return
        if self._capture_t is None:
            self._capture_t = t
        if t - self._capture_t >= cfg.capture_hold:
            self._capture_t = None
            self._ramp_start = None
            self._enter(State.ARMING, t, "pendulum captured; arming")

    # -- helpers ----------------------------------------------------------------------
    def _check_failure(self, o: Observation) -> str:
        cfg = self.config
        if self._new_foreign:
            return (f"a bus without a second commander ({self._new_foreign} frame(s) on the"
                    " host's own identifiers came from another node: find it and take it"
                    " off the bus)")
        if o.encoder_status:
            return (f"a clean encoder status (bits {o.encoder_status:#x}:"
                    f" {encoder_status_names(o.encoder_status)})")
        if not o.encoder_ok:
            return "the encoder to answer every SYNC"
        if not o.drive_seen:
            return "a fresh drive status"
        if o.drive_fault:
            return "the drive fault to be cleared (operator reset)"
        if o.drive_enabled:
            return "the drive to be disabled"
        if o.drive_braking:
            return "the drive to end its quick stop"
        if self._new_link_errors:
            return "a clean link (frames were refused)"
        if abs(o.x) > cfg.cart_soft_limit:
            return f"the cart inside its soft limit (|x| = {abs(o.x):.3f} m)"
        if abs(o.x_dot) > cfg.check_rate:
            return "the cart at rest"
        if not (math.isfinite(o.theta) and math.isfinite(o.x)):
            return "plausible readings"
        return ""

    def _held(self, t: float, duration: float) -> bool:
        if self._cond_since is None:
            self._cond_since = t
        return t - self._cond_since >= duration

    def _limit(self, t: float) -> float:
        cfg = self.config
        if self.state is _RUNNING:
            return cfg.current_limit
        if self.state is _ARMING and self._ramp_start is not None:
            frac = cfg.ramp_start_fraction + (1 - cfg.ramp_start_fraction) * min(
                1.0, (t - self._ramp_start) / cfg.ramp_time if cfg.ramp_time > 0 else 1.0)
            return cfg.current_limit * frac
        return 0.0

    def _decide(self, t: float, reset_controller: bool, fault_reset: bool) -> Decision:
        s = self.state
        use = s is _RUNNING or (s is _ARMING and self._ramp_start is not None)
        limit = self._limit(t) if use else 0.0
        braking = self.braking
        estop = self._estop_reason if s is _ESTOP and not braking else None
        # most cycles decide what the last one did: the same (immutable) decision again,
        # found by one comparison of what it is made of (not field by field: each field of
        # a NamedTuple read is a generic attribute lookup)
        key = (s, use, limit, estop, fault_reset, reset_controller, braking)
        if key == self._last_key:
            return self._last_decision  # type: ignore[return-value]
        self._last_key = key
        d = self._last_decision = Decision(
            state=s, enable=s in ACTIVE, use_controller=use, current_limit=limit,
            estop=estop, fault_reset=fault_reset, reset_controller=reset_controller,
            quick_stop=braking)
        return d

    def _enter(self, state: State, t: float, why: str, level: int = INFO) -> None:
        if state in ACTIVE and self.state not in ACTIVE:
            for m in self.monitors:
                m.reset()
        self.state = state
        self._since = t
        self._cond_since = None
        self._event(t, level, f"{state.value}: {why}")

    def _enter_estop(self, trip: Trip, detail: str, t: float,
                     reason: EstopReason | None = None, *, sto: bool = False) -> None:
        self.trip = trip
        self.checks_ok = False  # a pre-flight that ends in an e-stop has not passed
        self._estop_reason = trip.value if reason is None else reason
        self.trip_detail = detail
        # SS1 only while the drive may be enabled: otherwise there is nothing to brake
        self.braking = (not sto and self.state in ACTIVE
                        and self.reactions[trip] is Reaction.SS1)
        self._brake_since = t
        how = ("SS1: quick stop, the drive brakes the cart to rest" if self.braking
               else "STO")
        self._enter(State.ESTOP, t, f"trip {trip.name}: {detail}; {how}", ERROR)

    def _event(self, t: float, level: int, message: str) -> None:
        self.events.append(Event(t, level, self.state, message))
