"""The virtual rig's rigid-body plant: a cart with a uniform rod, derived here from scratch.

This module deliberately shares no code with ``controller/``: it is the "real" plant
the controller's nominal model (34) is checked against.

Derivation (SI, Lagrange, mass-matrix form)
-------------------------------------------
Generalised coordinates q = (θ, x_c). θ is measured from upright and is positive when
the pole leans towards −x (the paper's convention), so the pole's centre of mass, at
half length L from the pivot, is at

    r = (x_c − L sin θ,  L cos θ),   ṙ = (ẋ_c − L cos θ·θ̇,  −L sin θ·θ̇).

With the rod's inertia about its centre m_p L²/3 and m_t = m_c + m_p,

    T = ½ m_t ẋ_c² − m_p L cos θ·ẋ_c θ̇ + ½ J θ̇²,   J = (4/3) m_p L²  (rod about its end)
    V = m_p g L cos θ.

Lagrange's equations d/dt ∂T/∂q̇ − ∂T/∂q + ∂V/∂q = Q give M(q) q̈ = r(q, q̇, t) with

    M = [[ J,            −m_p L cos θ ],
         [ −m_p L cos θ,  m_t         ]]

    r_θ = m_p g L sin θ − b_p θ̇ + τ_ext
    r_x = F − m_p L sin θ·θ̇² − b_c ẋ_c − F_c tanh(ẋ_c / v_eps) + F_stop + F_ext

where F = K_f·i is the motor force, b_p the pivot viscous coefficient, b_c and F_c the
cart's viscous and (smoothed) Coulomb friction, F_stop the end-stop contact force and
F_ext, τ_ext the external disturbance inputs. (The θ̇ẋ_c terms of the θ row cancel.)
det M = m_p L² ((4/3) m_t − m_p cos²θ) >= m_p L² ((4/3) m_c + m_p/3) > 0, so the closed-form
2×2 solve never divides by zero. A positive F gives θ̈ > 0, as the paper's (34) says.
The paper's scenario disturbances are generalised accelerations and are added to
θ̈ and ẍ_c after the solve (see ``virtual_rig.disturbance``).

End stops
---------
With penetration p = |x_c| − x_max > 0 a stop pushes back with the Hunt–Crossley force
k p (1 + λ ṗ), clipped at zero so that a stop never pulls. Unlike a linear
spring-damper k p + c ṗ, whose damper force jumps to c·ṗ at touch-down, this force is
continuous at p = 0, so RK4 keeps its order through the impact (with a linear damper
the rebound speed was still 0.7 % off at 60 steps per contact period; with this law it
is within 2e-5). The contact oscillates at
ω0 = sqrt(k / m_eff), where the effective mass the stop feels is
m_t − (3/4) m_p cos²θ >= m_c + m_p/4, and damps at a rate λ k p / m_eff that grows with
penetration; both are stiff. Only sub-steps that start within |ẋ_c|·2h + 1 mm of a
stop are cut into pieces of h_c = 2π / (N·max(ω0, λ k p̂ / m_eff)), with p̂ the
penetration the sub-step can reach and N = ``contact_steps_per_period``. Free-flight
sub-steps pay one comparison for this. The 1 mm margin covers accelerations up to
8000 m/s² at h = 0.5 ms; the drive can produce ~110 m/s².

Integration
-----------
Fixed-step classical RK4 on (θ, θ̇, x_c, ẋ_c), plain floats. The motor current is
solved exactly per sub-step by the actuator (``virtual_rig.actuator``) and enters as
the constant force K_f·ī, ī being the exact mean current over the sub-step: the
impulse is exact, only its timing inside the sub-step is approximated. With the
default h = 0.5 ms (two sub-steps per 1 ms period) and pendulum frequencies of a few
rad/s the RK4 error is far below the encoder resolution: for the ``rig`` profile under
a varying command the state after 0.5 s is within 1e-5 (rad/s, m/s) of a 1/64 ms
reference, the current transient's timing being the largest part. The stiffest
free-flight term is the Coulomb smoothing, F_c/(v_eps·m) ≈ 400 1/s for ``rig``, i.e.
h·λ = 0.2, well inside RK4's stability region (2.78).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace

from virtual_rig.actuator import Actuator, make_actuator
from virtual_rig.disturbance import ExternalFn, ExternalInput, PaperScenario
from virtual_rig.profiles.schema import FrictionParams, RigProfile, TrackParams
from virtual_rig.state import RigState

AccelFn = Callable[[float, float, float, float, float, float], tuple[float, float]]
"""``acc(t, θ, θ̇, x_c, ẋ_c, F) -> (θ̈, ẍ_c)`` with F the motor force, N."""

_NEAR_CONTACT_MARGIN = 1e-3  # m, see "End stops" in the module docstring


def rk4_step(
    acc: AccelFn, t: float, h: float, F: float, th: float, om: float, x: float, v: float
) -> tuple[float, float, float, float]:
    """One classical RK4 step of length h (s) with the motor force F (N) held constant.

    Returns the new (θ, θ̇, x_c, ẋ_c).
    """
    hh = 0.5 * h
    t_mid = t + hh  # stages 2 and 3 share it: the same sum, formed once
    a1, b1 = acc(t, th, om, x, v, F)
    om2 = om + hh * a1
    v2 = v + hh * b1
    a2, b2 = acc(t_mid, th + hh * om, om2, x + hh * v, v2, F)
    om3 = om + hh * a2
    v3 = v + hh * b2
    a3, b3 = acc(t_mid, th + hh * om2, om3, x + hh * v2, v3, F)
    om4 = om + h * a3
    v4 = v + h * b3
    a4, b4 = acc(t + h, th + h * om3, om4, x + h * v3, v4, F)
    h6 = h / 6.0
    return (
        th + h6 * (om + 2.0 * (om2 + om3) + om4),
        om + h6 * (a1 + 2.0 * (a2 + a3) + a4),
        x + h6 * (v + 2.0 * (v2 + v3) + v4),
        v + h6 * (b1 + 2.0 * (b2 + b3) + b4),
    )


def make_accelerations(
    profile: RigProfile,
    cart_force: ExternalInput = 0.0,
    pole_torque: ExternalInput = 0.0,
    scenario: PaperScenario | None = None,
) -> AccelFn:
    """Build ``acc(t, θ, θ̇, x_c, ẋ_c, F) -> (θ̈, ẍ_c)`` for a profile and disturbance set.

    The returned closure is the plant's hot path: every constant is bound once, the
    optional terms are switched by captured flags, and only ``math`` on floats runs.

    Args:
        profile: the rig.
        cart_force: external force on the cart, N (value or ``f(t, θ, θ̇, x, v)``).
        pole_torque: external torque on the pole, N·m, positive in the sense of θ.
        scenario: the paper's scenario disturbance, or None.
    """
    mech, fr, tr = profile.mechanics, profile.friction, profile.track
    m_t = mech.m_c + mech.m_p
    mpL = mech.m_p * mech.L
    mpgL = mpL * mech.g
    J = 4.0 / 3.0 * mech.m_p * mech.L**2
    Jm_t = J * m_t
    b_c = fr.cart_viscous
    b_p = fr.pivot_viscous
    F_c = fr.cart_coulomb
    has_coulomb = F_c > 0.0
    inv_veps = 1.0 / fr.coulomb_v_eps
    has_stops = tr.end_stops
    x_max, k_stop, lam = tr.x_max, tr.k_stop, tr.stop_damping
    F_ext_fn, F_ext = _split_input(cart_force)
    tq_fn, tq = _split_input(pole_torque)
    has_scn = scenario is not None
    if scenario is not None:
        d1, d2 = scenario.d1_amp, scenario.d2_amp
        df1s, df1c, df2s = scenario.df1_sin, scenario.df1_cos, scenario.df2_sin
        f_amp, f_until = scenario.force_amp, scenario.force_until
        t_start = scenario.start
    else:
        d1 = d2 = df1s = df1c = df2s = f_amp = f_until = t_start = 0.0
    neg_x_max = -x_max
    has_ext = F_ext_fn is not None or tq_fn is not None  # one test when neither is set
    sin, cos, tanh = math.sin, math.cos, math.tanh

    def acc(
        t: float, th: float, om: float, x: float, v: float, F: float
    ) -> tuple[float, float]:
        s = sin(th)
        c = cos(th)
        r_th = mpgL * s - b_p * om + tq
        r_x = F - mpL * s * om * om - b_c * v + F_ext
        if has_coulomb:
            r_x -= F_c * tanh(v * inv_veps)
        if has_stops:
            if x > x_max:
                push = k_stop * (x - x_max) * (1.0 + lam * v)
                if push > 0.0:
                    r_x -= push
            elif x < neg_x_max:
                push = k_stop * (neg_x_max - x) * (1.0 - lam * v)
                if push > 0.0:
                    r_x += push
        if has_ext:
            if F_ext_fn is not None:
                r_x += F_ext_fn(t, th, om, x, v)
            if tq_fn is not None:
                r_th += tq_fn(t, th, om, x, v)
        if has_scn:
            ts = t - t_start  # the scenario's own time (only formed with a scenario)
            if 0.0 <= ts < f_until:
                r_x += f_amp * sin(ts)
        m12 = mpL * c  # M's off-diagonal is −m12
        det = Jm_t - m12 * m12
        th_dd = (m_t * r_th + m12 * r_x) / det
        x_dd = (m12 * r_th + J * r_x) / det
        if has_scn and ts >= 0.0:
            st = sin(ts)
            th_dd += d1 * st + df1s * s + df1c * c
            x_dd += d2 * st + df2s * sin(x)
        return th_dd, x_dd

    return acc


class CartPolePlant:
    """The virtual rig's physics: state, drive, disturbances, fixed-step integration.

    Typical lockstep use, one control period per call::

        plant = CartPolePlant(load_profile("rig"))
        plant.reset(theta=0.05)
        plant.step(1e-3, i_cmd)   # advance one period with a new current command, A
        truth = plant.state()

    A real-time clock instead latches commands with ``set_command`` as they arrive and
    calls ``advance_to(t)`` with its own time.

    Args:
        profile: the rig to emulate.
        max_substep: override the profile's longest RK4 sub-step, s.
    """

    def __init__(self, profile: RigProfile, *, max_substep: float | None = None) -> None:
        self.profile = profile
        self.actuator: Actuator = make_actuator(profile.actuator)
        h_max = profile.integrator.max_substep if max_substep is None else max_substep
        if not (0.0 < h_max <= 0.01):
            raise ValueError(f"max_substep = {h_max!r} s: must be > 0 and <= 0.01 s")
        self.max_substep = h_max
        mech, tr = profile.mechanics, profile.track
        self._x_max = tr.x_max
        self._k_stop = tr.k_stop
        m_eff = mech.m_c + 0.25 * mech.m_p  # the least mass the cart can present to a stop
        self._omega_stop = math.sqrt(tr.k_stop / m_eff)  # rad/s (0 without stops)
        self._damp_rate_per_m = tr.stop_damping * tr.k_stop / m_eff  # 1/s per m of p
        self._contact_angle = 2.0 * math.pi / profile.integrator.contact_steps_per_period
        self._motor_cpm = profile.nodes.motor_counts_per_m
        self._cart_force: ExternalInput = 0.0
        self._pole_torque: ExternalInput = 0.0
        self._scenario: PaperScenario | None = None
        self._nominal = make_accelerations(_frictionless(profile))
        self._acc = make_accelerations(profile)
        self._t = self._th = self._om = self._x = self._v = 0.0
        self._contact = False
        self._split_key: tuple[float, float, float] | None = None
        self._split_value = (1, 0)
        self._substeps_for = self._substeps_h = math.nan  # nothing remembered yet
        self._substeps_n = 1

    # -- configuration -------------------------------------------------------------------

    def set_cart_force(self, value: ExternalInput) -> None:
        """Set the external force on the cart: N, or ``f(t, θ, θ̇, x, v) -> N``."""
        self._cart_force = value
        self._rebuild()

    def set_pole_torque(self, value: ExternalInput) -> None:
        """Set the external torque on the pole (sense of +θ): N·m, or a callable."""
        self._pole_torque = value
        self._rebuild()

    def set_scenario(self, scenario: PaperScenario | None) -> None:
        """Switch the paper's scenario disturbance on (or off with None)."""
        self._scenario = scenario
        self._rebuild()

    @property
    def scenario(self) -> PaperScenario | None:
        """The active paper scenario, if any."""
        return self._scenario

    def _rebuild(self) -> None:
        self._acc = make_accelerations(
            self.profile, self._cart_force, self._pole_torque, self._scenario
        )

    # -- state ---------------------------------------------------------------------------

    def reset(
        self, theta: float = 0.0, omega: float = 0.0, x: float = 0.0, v: float = 0.0, t: float = 0.0
    ) -> None:
        """Put the plant at a state (rad, rad/s, m, m/s) and time t (s); cold, idle drive."""
        for name, value in (("theta", theta), ("omega", omega), ("x", x), ("v", v), ("t", t)):
            if not math.isfinite(value):
                raise ValueError(f"reset: {name} = {value!r} must be finite")
        self._t, self._th, self._om, self._x, self._v = float(t), theta, omega, x, v
        self.actuator.reset()
        self._contact = abs(x) > self._x_max

    def place(self, theta: float, omega: float = 0.0, x: float = 0.0, v: float = 0.0) -> None:
        """Put the plant at a state (rad, rad/s, m, m/s) by hand, now: time, the
        actuator and the scenario carry on (unlike :meth:`reset`)."""
        for name, value in (("theta", theta), ("omega", omega), ("x", x), ("v", v)):
            if not math.isfinite(value):
                raise ValueError(f"place: {name} = {value!r} must be finite")
        self._th, self._om, self._x, self._v = float(theta), float(omega), float(x), float(v)
        self._contact = abs(x) > self._x_max

    def hold_at(self, t: float) -> None:
        """Let time pass to t (s) with the state held still (an operator's hand on the
        pole before the drive takes over); the drive's state is untouched."""
        if t < self._t:
            raise ValueError(f"hold_at({t!r}): the plant is already at t = {self._t!r} s")
        self._t = t

    @property
    def t(self) -> float:
        """Plant time, s."""
        return self._t

    @property
    def q(self) -> tuple[float, float, float, float]:
        """(θ, θ̇, x_c, ẋ_c) in rad, rad/s, m, m/s."""
        return self._th, self._om, self._x, self._v

    @property
    def in_contact(self) -> bool:
        """True if the cart touched an end stop during the last advance, or touches one now."""
        return self.touches_stop()

    # The three below are what the rig's nodes read every period, as plain methods so
    # that a node's bound reference reaches the plant in one call.

    def pose(self) -> tuple[float, float]:
        """The encoder's view: true (θ, x_c) now, rad and m."""
        return self._th, self._x

    def motor_position(self) -> float:
        """The drive's motor encoder: x_c now, m, rounded to whole counts of
        ``[nodes] motor_counts_per_m`` (a linear motor's encoder moves with the cart)."""
        cpm = self._motor_cpm
        return round(self._x * cpm) / cpm

    def touches_stop(self) -> bool:
        """:attr:`in_contact` as a method."""
        return self._contact or abs(self._x) > self._x_max

    def motor_current(self) -> float:
        """The drive's current sensor: the instantaneous motor current, A."""
        return self.actuator.current

    def state(self) -> RigState:
        """The truth record at the present instant (see ``RigState``)."""
        t, th, om, x, v = self._t, self._th, self._om, self._x, self._v
        i = self.actuator.current
        F = self.actuator.K_f * i
        a_th, a_x = self._acc(t, th, om, x, v, F)
        nom_th, nom_x = self._nominal(t, th, om, x, v, F)
        return RigState(
            t=t,
            theta=th,
            omega=om,
            x=x,
            v=v,
            current=i,
            force=F,
            n1=a_th - nom_th,
            n2=a_x - nom_x,
            contact=self._contact or abs(x) > self._x_max,
        )

    def accelerations(
        self, theta: float, omega: float, x: float, v: float, force: float, t: float | None = None
    ) -> tuple[float, float]:
        """(θ̈, ẍ_c) in rad/s², m/s² at a state with motor force ``force`` (N).

        Uses exactly the function the integrator uses, with all friction, stops and
        disturbances of this plant; t defaults to the plant time.
        """
        return self._acc(self._t if t is None else t, theta, omega, x, v, force)

    def mechanical_energy(self) -> float:
        """Kinetic + gravitational (zero at pivot height) + end-stop spring energy, J."""
        mech = self.profile.mechanics
        th, om, x, v = self._th, self._om, self._x, self._v
        mpL = mech.m_p * mech.L
        J = 4.0 / 3.0 * mech.m_p * mech.L**2
        T = 0.5 * (mech.m_c + mech.m_p) * v * v - mpL * math.cos(th) * v * om + 0.5 * J * om * om
        V = mpL * mech.g * math.cos(th)
        p = abs(x) - self._x_max
        if p > 0.0:
            V += 0.5 * self._k_stop * p * p
        return T + V

    # -- time ----------------------------------------------------------------------------

    def set_command(self, i_cmd: float) -> None:
        """Latch a new motor current command, A (held until the next one)."""
        self.actuator.set_command(i_cmd)

    def step(self, period: float, i_cmd: float | None, substeps: int | None = None) -> None:
        """Latch ``i_cmd`` (A) and advance exactly one control period (s).

        Args:
            period: control period, s.
            i_cmd: motor current command, A, held for the period; None keeps the
                latched one.
            substeps: number of equal RK4 sub-steps; default ceil(period / max_substep).
                Sub-steps near an end stop are refined further, locally.
        """
        if substeps is not None and substeps < 1:
            raise ValueError(f"substeps = {substeps!r}: need at least 1")
        if i_cmd is not None:
            self.actuator.set_command(i_cmd)
        self._advance(period, substeps)

    def step_delayed(self, period: float, delay: float, i_cmd: float) -> None:
        """Advance one control period (s) in which a new command ``i_cmd`` (A) takes
        effect ``delay`` s after its start; until then the latched command holds.

        The lockstep rig models the host's I/O delay with it. When ``delay`` falls on a
        boundary of the period's equal sub-steps (the bundled ``rig``: 0.5 ms of 1 ms
        with 0.5 ms sub-steps) this is one integration pass with the command switched
        between two sub-steps; otherwise the period is integrated in two pieces.

        Raises:
            ValueError: if ``delay`` is not in [0, period).
        """
        if not 0.0 <= delay < period:
            raise ValueError(f"delay = {delay!r} s: must be >= 0 and < period = {period!r} s")
        if delay == 0.0:
            self.step(period, i_cmd)
            return
        n, switch = self._split(period, delay)
        if switch > 0:
            self._advance(period, n, switch, i_cmd)
            return
        self._advance(delay)
        touched = self._contact
        self.actuator.set_command(i_cmd)
        self._advance(period - delay)
        self._contact = self._contact or touched

    def _split(self, period: float, delay: float) -> tuple[int, int]:
        """(sub-steps of the period, the one before which ``delay`` falls), or (n, 0) if
        it falls inside one. Remembered for the last arguments: a lockstep rig asks the
        same every period, and working it out costs more than a comparison."""
        key = (period, delay, self.max_substep)
        if key != self._split_key:
            n = self._substeps(period)
            j = delay * n / period
            switch = round(j)
            on_boundary = 0 < switch < n and abs(j - switch) < 1e-9
            self._split_key = key
            self._split_value = (n, switch if on_boundary else 0)
        return self._split_value

    def _substeps(self, duration: float) -> int:
        """The equal sub-steps no longer than ``max_substep`` that make up ``duration``
        s; remembered for the last duration (a lockstep rig's is always its period)."""
        if duration != self._substeps_for or self.max_substep != self._substeps_h:
            self._substeps_for, self._substeps_h = duration, self.max_substep
            self._substeps_n = max(1, math.ceil(duration / self.max_substep - 1e-9))
        return self._substeps_n

    def advance_to(self, t: float) -> None:
        """Integrate with the latched command up to plant time t (s), in equal sub-steps
        no longer than ``max_substep``.

        Raises:
            ValueError: if t is earlier than the plant time.
        """
        if t < self._t:
            raise ValueError(f"advance_to({t!r}): the plant is already at t = {self._t!r} s")
        self._advance(t - self._t)

    def _advance(
        self,
        duration: float,
        substeps: int | None = None,
        switch_at: int = -1,
        switch_cmd: float = 0.0,
    ) -> None:
        """Integrate ``duration`` s in equal sub-steps; before sub-step ``switch_at``
        (if >= 0) the command becomes ``switch_cmd``."""
        if not duration > 0.0:
            if duration == 0.0:
                return
            raise ValueError(f"cannot advance by {duration!r} s")
        n = substeps or self._substeps(duration)
        h = duration / n
        t0 = self._t
        th, om, x, v = self._th, self._om, self._x, self._v
        acc = self._acc
        advance_drive = self.actuator.advance
        K_f = self.actuator.K_f
        x_max = self._x_max
        reach = 2.0 * h
        margin = _NEAR_CONTACT_MARGIN
        rk4 = rk4_step
        contact = False
        for k in range(n):
            if k == switch_at:
                self.actuator.set_command(switch_cmd)
            F = K_f * advance_drive(h)
            tk = t0 + k * h
            if x_max - abs(x) < reach * abs(v) + margin:
                th, om, x, v, touched = self._contact_substep(acc, tk, h, F, th, om, x, v)
                contact = contact or touched
            else:
                th, om, x, v = rk4(acc, tk, h, F, th, om, x, v)
                # Only an acceleration far beyond the margin's reach could land here.
                contact = contact or abs(x) > x_max
        self._th, self._om, self._x, self._v = th, om, x, v
        self._t = t0 + duration
        self._contact = contact

    def _contact_substep(
        self, acc: AccelFn, t: float, h: float, F: float, th: float, om: float, x: float, v: float
    ) -> tuple[float, float, float, float, bool]:
        """One sub-step near or in contact, cut into pieces short enough for the stop."""
        x_max = self._x_max
        reachable = abs(x) - x_max + abs(v) * h
        rate = max(self._omega_stop, self._damp_rate_per_m * max(reachable, 0.0))
        m = max(1, math.ceil(h * rate / self._contact_angle - 1e-9))
        hc = h / m
        touched = False
        for j in range(m):
            th, om, x, v = rk4_step(acc, t + j * hc, hc, F, th, om, x, v)
            touched = touched or abs(x) > x_max
        return th, om, x, v, touched


def _split_input(value: ExternalInput) -> tuple[ExternalFn | None, float]:
    """(callable, 0.0) for a callable input, (None, value) for a set value."""
    if callable(value):
        return value, 0.0
    return None, float(value)


def _frictionless(profile: RigProfile) -> RigProfile:
    """The same masses with nothing but gravity, inertia and the motor force: the
    reference against which the true disturbance (n1, n2) is measured."""
    return replace(
        profile,
        friction=FrictionParams(0.0, 0.0, profile.friction.coulomb_v_eps, 0.0),
        track=TrackParams(end_stops=False),
    )
