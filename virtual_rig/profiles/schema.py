"""The rig profile as frozen dataclasses (SI units throughout).

A profile says what the virtual rig *is*: its masses, friction, drive, track and
sensors. ``loader.py`` builds one from a TOML file and validates every field; code
that needs a variant (a test that switches friction off, say) uses
``dataclasses.replace`` on a loaded profile, and ``__post_init__`` re-checks the
invariants that tie fields together.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

ActuatorModel = Literal["ideal", "current_loop"]


def _require(ok: bool, message: str) -> None:
    """Reject an inconsistent profile built in code (files get richer errors in loader.py)."""
    if not ok:
        raise ValueError(message)


@dataclass(frozen=True, slots=True)
class MechanicsParams:
    """Rigid-body parameters of the cart-pole.

    Attributes:
        m_c: cart mass (including the motor's moving part), kg.
        m_p: pole mass, kg; the pole is a uniform rod.
        L: pole half length, pivot to centre of mass, m. Inertia about the pivot is
            (4/3) m_p L².
        g: gravitational acceleration, m/s².
    """

    m_c: float
    m_p: float
    L: float
    g: float

    def __post_init__(self) -> None:
        for name in ("m_c", "m_p", "L", "g"):
            _require(0.0 < getattr(self, name) < math.inf, f"MechanicsParams.{name} must be > 0")


@dataclass(frozen=True, slots=True)
class FrictionParams:
    """Friction on the cart and at the pivot.

    Attributes:
        cart_viscous: cart viscous coefficient, N·s/m.
        cart_coulomb: cart Coulomb (dry) friction level F_c, N.
        coulomb_v_eps: velocity scale of the smoothed Coulomb law
            F_c·tanh(v / v_eps), m/s. Below |v| ≈ v_eps the dry friction acts like a
            stiff viscous term, so a force below F_c lets the cart creep at
            v_eps·atanh(F / F_c) instead of sticking exactly.
        pivot_viscous: pivot viscous coefficient, N·m·s/rad.
    """

    cart_viscous: float
    cart_coulomb: float
    coulomb_v_eps: float
    pivot_viscous: float

    def __post_init__(self) -> None:
        for name in ("cart_viscous", "cart_coulomb", "pivot_viscous"):
            _require(0.0 <= getattr(self, name) < math.inf, f"FrictionParams.{name} must be >= 0")
        _require(self.coulomb_v_eps > 0.0, "FrictionParams.coulomb_v_eps must be > 0")


@dataclass(frozen=True, slots=True)
class ActuatorParams:
    """The linear motor and its drive's current loop.

    ``model = "ideal"``: force = K_f · i_cmd exactly, no lag, no limits (``tau`` is 0
    and the limits are infinite). ``model = "current_loop"``: first-order current
    loop with a peak clamp and an I²t thermal fold-back (see
    ``virtual_rig.actuator.CurrentLoopDrive``).

    Attributes:
        model: ``"ideal"`` or ``"current_loop"``.
        K_f: force constant, N/A.
        tau: current-loop time constant, s (0 for the ideal actuator).
        i_peak: peak current, A; the command is clamped to ±i_peak.
        i_cont: continuous (RMS) current, A; the fold-back level.
        i2t_peak_time: how long i_peak can be held from cold before fold-back, s.
            Fixes the I²t budget (i_peak² − i_cont²)·i2t_peak_time, A²·s.
        i2t_release_fraction: once folded back, the peak limit returns when the
            accumulated I²t has fallen to this fraction of the budget (0 ≤ f < 1).
    """

    model: ActuatorModel
    K_f: float
    tau: float = 0.0
    i_peak: float = math.inf
    i_cont: float = math.inf
    i2t_peak_time: float = math.inf
    i2t_release_fraction: float = 0.5

    def __post_init__(self) -> None:
        _require(0.0 < self.K_f < math.inf, "ActuatorParams.K_f must be > 0")
        if self.model == "ideal":
            _require(
                self.tau == 0.0 and math.isinf(self.i_peak) and math.isinf(self.i_cont),
                "an ideal actuator has tau = 0 and no current limits",
            )
        else:
            _require(self.model == "current_loop", f"unknown actuator model {self.model!r}")
            _require(self.tau >= 0.0, "ActuatorParams.tau must be >= 0")
            _require(0.0 < self.i_cont <= self.i_peak < math.inf, "need 0 < i_cont <= i_peak")
            _require(0.0 < self.i2t_peak_time < math.inf, "need 0 < i2t_peak_time < inf")
            _require(0.0 <= self.i2t_release_fraction < 1.0, "need 0 <= release fraction < 1")

    @property
    def i2t_budget(self) -> float:
        """I²t budget above the continuous level, A²·s (infinite for the ideal model)."""
        if self.model == "ideal":
            return math.inf
        return (self.i_peak**2 - self.i_cont**2) * self.i2t_peak_time


@dataclass(frozen=True, slots=True)
class TrackParams:
    """The track and its end stops.

    Attributes:
        end_stops: whether the track has end stops at all.
        x_max: end-stop position from track centre, m (inf without end stops). The
            stops touch the cart when |x_c| = x_max.
        k_stop: end-stop contact stiffness, N/m.
        stop_damping: Hunt–Crossley damping λ of the stops, s/m. With penetration
            p >= 0 the stop pushes with k_stop·p·(1 + λ·ṗ), clipped at zero so that a
            stop never pulls. The damping grows with penetration, so the force is
            continuous at touch-down; the coefficient of restitution is about
            1 − (2/3)·λ·v_impact for small losses (Marhefka & Orin's approximation),
            i.e. slow knocks bounce and fast crashes are absorbed.
    """

    end_stops: bool
    x_max: float = math.inf
    k_stop: float = 0.0
    stop_damping: float = 0.0

    def __post_init__(self) -> None:
        if self.end_stops:
            _require(
                0.0 < self.x_max < math.inf and self.k_stop > 0.0 and self.stop_damping >= 0.0,
                "end stops need 0 < x_max < inf, k_stop > 0, stop_damping >= 0",
            )
        else:
            _require(math.isinf(self.x_max), "a track without end stops has x_max = inf")


@dataclass(frozen=True, slots=True)
class SensorParams:
    """Encoders, as the encoder node will emulate them (only loaded and checked here).

    Counts are what the encoders would put on the bus: ``count = sign · value ·
    resolution + offset`` (before quantisation and noise), so ``drivers/`` calibration
    has a sign and an offset to undo, as on the real rig.

    Attributes:
        quantise: round to whole counts (False: report the exact value).
        counts_per_rev: pendulum encoder counts per revolution (after quadrature).
        counts_per_m: cart encoder counts per metre.
        angle_sign: +1 if counts grow with the paper's θ, −1 if they fall.
        position_sign: +1 if counts grow with x_c, −1 if they fall.
        angle_offset_counts: pendulum count at θ = 0 (upright).
        position_offset_counts: cart count at x_c = 0 (track centre).
        angle_noise_std_counts: white noise on the pendulum reading, counts (1σ).
        position_noise_std_counts: white noise on the cart reading, counts (1σ).
        reply_latency: time from SYNC to the encoder frame, s; the sample is taken
            at the SYNC.
    """

    quantise: bool
    counts_per_rev: int
    counts_per_m: float
    angle_sign: int
    position_sign: int
    angle_offset_counts: int
    position_offset_counts: int
    angle_noise_std_counts: float
    position_noise_std_counts: float
    reply_latency: float


@dataclass(frozen=True, slots=True)
class IntegratorParams:
    """How the plant integrates.

    Attributes:
        max_substep: longest fixed RK4 sub-step, s. ``step(period, ...)`` uses
            ceil(period / max_substep) equal sub-steps.
        contact_steps_per_period: near an end stop each sub-step is cut so that one
            period of the contact oscillation, 2π/ω_stop, spans at least this many
            steps (and likewise 2π over the stop's damping rate).
    """

    max_substep: float
    contact_steps_per_period: int = 60

    def __post_init__(self) -> None:
        _require(0.0 < self.max_substep < math.inf, "IntegratorParams.max_substep must be > 0")
        _require(self.contact_steps_per_period >= 8, "contact_steps_per_period must be >= 8")


@dataclass(frozen=True, slots=True)
class NodeParams:
    """The rig's bus nodes: drive supervision, status rate, lockstep I/O delay.

    All optional in a profile file (section ``[nodes]``); the defaults are the DBC's.

    Attributes:
        command_delay: lockstep only: a CURRENT_CMD received after SYNC(k) takes effect
            at plant time t_k + command_delay, s (0 <= delay < control period). Models
            the encoder reply, the host's computation and the command frame; 0 is the
            paper's ideal sampled-data loop. In real time a command acts on arrival.
        watchdog_periods: the drive latches FAULT_WATCHDOG when no valid, fresh
            CURRENT_CMD arrived for this many control periods (armed by the first
            valid command).
        status_period: DRIVE_STATUS cycle time, s (DBC: 10 ms); a state change sends
            one more, at most once per control period.
        overcurrent_margin: A. The drive trips (FAULT_OVERCURRENT) when a valid command
            in OPERATION_ENABLED asks for more than i_peak + margin, or the measured
            current exceeds i_peak + margin; commands up to that are just saturated at
            i_peak. No trip with an ideal actuator (i_peak = inf).
        estop_hold: s. An e-stop's cause stays present until no ESTOP_* frame arrived
            for this long, so a fault reset while a stop is still being sent fails.
        e2e_error_limit: FAULT_E2E when this many CURRENT_CMD frames were rejected
            (CRC, counter, DLC) within ``e2e_window``; 0 disables the check.
        e2e_window: s, see ``e2e_error_limit``.
        button_repeat: s. The e-stop button node repeats ESTOP_BUTTON at this period
            while pressed.
        motor_counts_per_m: the drive's own motor encoder, counts per metre of cart
            travel: the drive brakes (quick stop, SS1) from this quantised position and
            the speed it differences from it, never from the host's sensors.
        quick_stop_current: A, the largest braking current of a quick stop (at most the
            actuator's i_peak).
        quick_stop_ramp: A/s, the largest slope of the braking current (it starts from
            0 A when the quick stop begins).
        quick_stop_gain: A per m/s: the braking current asks for ``-gain · v`` (v the
            drive's own speed estimate), within ``±quick_stop_current``, so that it
            fades out as the cart comes to rest instead of reversing it.
        quick_stop_rest_speed: m/s: when the cart's mean speed over the last
            ``quick_stop_rest_time`` is at or below this, it is at rest: the current goes
            to 0 and the drive to SWITCH_ON_DISABLED.
        quick_stop_rest_time: s, the window of that mean speed (long enough that a few
            motor-encoder counts resolve the rest speed).
        quick_stop_timeout: s: a quick stop that has not reached rest by then ends
            anyway (zero current, SWITCH_ON_DISABLED).
    """

    command_delay: float = 0.0
    watchdog_periods: int = 10
    status_period: float = 0.01
    overcurrent_margin: float = 0.5
    estop_hold: float = 0.05
    e2e_error_limit: int = 10
    e2e_window: float = 0.1
    button_repeat: float = 0.01
    motor_counts_per_m: float = 1e6
    quick_stop_current: float = 1.2
    quick_stop_ramp: float = 500.0
    quick_stop_gain: float = 5.0
    quick_stop_rest_speed: float = 0.01
    quick_stop_rest_time: float = 0.01
    quick_stop_timeout: float = 0.5

    def __post_init__(self) -> None:
        _require(
            0.0 <= self.command_delay < 0.01, "NodeParams.command_delay must be in [0, 0.01) s"
        )
        _require(self.watchdog_periods >= 1, "NodeParams.watchdog_periods must be >= 1")
        for name in ("status_period", "estop_hold", "e2e_window", "button_repeat"):
            _require(0.0 < getattr(self, name) < math.inf, f"NodeParams.{name} must be > 0")
        _require(self.overcurrent_margin >= 0.0, "NodeParams.overcurrent_margin must be >= 0")
        _require(self.e2e_error_limit >= 0, "NodeParams.e2e_error_limit must be >= 0")
        for name in ("motor_counts_per_m", "quick_stop_current", "quick_stop_ramp",
                     "quick_stop_gain", "quick_stop_rest_speed", "quick_stop_rest_time",
                     "quick_stop_timeout"):
            _require(0.0 < getattr(self, name) < math.inf, f"NodeParams.{name} must be > 0")
        _require(
            self.estop_hold > self.button_repeat,
            f"NodeParams.estop_hold ({self.estop_hold} s) must be longer than button_repeat"
            f" ({self.button_repeat} s): else a fault reset could pass between two repeats of"
            " a button still held",
        )


@dataclass(frozen=True, slots=True)
class AuthParams:
    """The drive's authenticated commands (``drivers.secoc``; section ``[auth]``, optional).

    Attributes:
        enabled: the drive verifies the tags of CURRENT_CMD and ESTOP_HOST, draws a
            session nonce and announces it in DRIVE_SESSION. Off: tags are not checked.
        key_file: the key file (``hil keygen``): absolute, or as written in the profile
            (the loader resolves a relative path against the profile file's folder).
    """

    enabled: bool = False
    key_file: str = ""

    def __post_init__(self) -> None:
        _require(not self.enabled or bool(self.key_file.strip()),
                 "AuthParams: enabled needs a key_file")


@dataclass(frozen=True, slots=True)
class CanopenParams:
    """The CANopen nodes' commissioning values (section ``[canopen]``, optional; used only
    by the rig's ``cia402`` protocol).

    Attributes:
        rated_torque_mNm: the drive's 0x6076, the linear motor's rated force in mN
            (CiA 402's "motor rated torque"): target and actual torque are per-mille of
            it. 0: not set (the ``cia402`` rig then refuses to start, naming the key).
        drive_node_id, encoder_node_id: the nodes' CANopen IDs (1..127).
    """

    rated_torque_mNm: int = 0
    drive_node_id: int = 1
    encoder_node_id: int = 2

    def __post_init__(self) -> None:
        _require(0 <= self.rated_torque_mNm <= 0xFFFFFFFF,
                 "CanopenParams.rated_torque_mNm must be 0..4294967295 (mN)")
        for name in ("drive_node_id", "encoder_node_id"):
            _require(1 <= getattr(self, name) <= 127, f"CanopenParams.{name} must be 1..127")
        _require(self.drive_node_id != self.encoder_node_id,
                 "CanopenParams: the drive and the encoder need different node IDs")


@dataclass(frozen=True, slots=True)
class RigProfile:
    """A complete description of one virtual rig.

    Attributes:
        name: short name (``paper``, ``rig``, ...).
        description: one line for humans and logs.
        source: where it was loaded from (file path), or ``"<code>"``.
        mechanics, friction, actuator, track, sensors, integrator: the sections.
        nodes: the bus nodes' parameters (optional section; DBC defaults).
        auth: the drive's authentication (optional section; off).
        canopen: the CANopen nodes' commissioning values (optional section).
    """

    name: str
    description: str
    mechanics: MechanicsParams
    friction: FrictionParams
    actuator: ActuatorParams
    track: TrackParams
    sensors: SensorParams
    integrator: IntegratorParams
    nodes: NodeParams = field(default_factory=NodeParams)
    auth: AuthParams = field(default_factory=AuthParams)
    canopen: CanopenParams = field(default_factory=CanopenParams)
    source: str = field(default="<code>")

    def __post_init__(self) -> None:
        _require(
            self.nodes.quick_stop_current <= self.actuator.i_peak,
            f"NodeParams.quick_stop_current = {self.nodes.quick_stop_current} A must not"
            f" exceed the actuator's i_peak = {self.actuator.i_peak} A",
        )
