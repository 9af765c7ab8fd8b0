"""The linear motor and its drive: current command in, force on the cart out.

Two implementations of one small contract (``Actuator``), picked from the profile by
``make_actuator``:

``IdealActuator``
    i = i_cmd instantly, force = K_f · i, no limits (the paper's plant).

``CurrentLoopDrive``
    A first-order current loop  di/dt = (c − i) / τ  following the *limited* command
    c = clamp(i_cmd, ±I_lim). With τ = 0.16 ms against sub-steps of ~0.5 ms the loop
    is stiff, so it is not integrated by RK4: over a sub-step of length h with c held
    (the command is zero-order-held between CAN frames) it is solved exactly,

        i(t0 + s) = c + (i0 − c)·e^(−s/τ),
        mean current  ī = c + (i0 − c)·τ(1 − e^(−h/τ)) / h,
        ∫ i² ds       = c²h + 2c(i0 − c)·τ(1 − e^(−h/τ)) + (i0 − c)²·(τ/2)(1 − e^(−2h/τ)).

    The mechanics receives the constant force K_f·ī for the sub-step, so the impulse
    K_f∫i ds delivered to the cart is exact; only its distribution inside one
    sub-step is approximated (a position error of order K_f·|Δi|·τ·h / m).

    **Thermal (I²t) model.** The drive keeps an accumulator of heating above the
    continuous rating,

        E = ∫ (i² − I_cont²) dt,   floored at 0   [A²·s],

    with a budget E_max = (I_peak² − I_cont²)·t_peak: from cold, the full peak current
    is allowed for t_peak seconds. When E reaches E_max the limit *folds back* from
    I_peak to I_cont, which holds E (the RMS current is then the continuous rating).
    The peak limit returns once the motor has cooled to E ≤ f_release·E_max; the
    hysteresis avoids chattering between the two limits. E is updated once per
    sub-step with the exact ∫i² above; the limit changes at sub-step boundaries.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod

from virtual_rig.profiles.schema import ActuatorParams


class Actuator(ABC):
    """Current command in, mean current per sub-step out (A); force = K_f · current.

    The plant calls ``advance(h)`` once per integration sub-step; callers set the
    command with ``set_command`` whenever a new CAN command takes effect.
    """

    __slots__ = ("K_f",)

    def __init__(self, K_f: float) -> None:
        self.K_f = K_f  # N/A

    @abstractmethod
    def reset(self) -> None:
        """Zero the current, the command and any thermal state (a cold, idle drive)."""

    @abstractmethod
    def set_command(self, i_cmd: float) -> None:
        """Latch a new current command (A); held until the next call."""

    @abstractmethod
    def advance(self, h: float) -> float:
        """Advance the drive by h seconds; return the mean current over that interval (A)."""

    @property
    @abstractmethod
    def current(self) -> float:
        """Instantaneous motor current, A."""

    @property
    @abstractmethod
    def command(self) -> float:
        """The latched current command, A (before limiting)."""

    @property
    @abstractmethod
    def limit(self) -> float:
        """The present current limit, A (inf when unlimited)."""


class IdealActuator(Actuator):
    """Force = K_f · i_cmd exactly: no lag, no limits."""

    __slots__ = ("_i",)

    def __init__(self, K_f: float) -> None:
        super().__init__(K_f)
        self._i = 0.0

    def reset(self) -> None:
        self._i = 0.0

    def set_command(self, i_cmd: float) -> None:
        self._i = i_cmd

    def advance(self, h: float) -> float:
        return self._i

    @property
    def current(self) -> float:
        return self._i

    @property
    def command(self) -> float:
        return self._i

    @property
    def limit(self) -> float:
        return math.inf


class CurrentLoopDrive(Actuator):
    """First-order current loop with a peak clamp and I²t fold-back (module docstring)."""

    __slots__ = (
        "_A1",
        "_A2",
        "_E",
        "_E_max",
        "_E_release",
        "_avg",
        "_cmd",
        "_decay",
        "_folded",
        "_h",
        "_i",
        "_i_cont",
        "_i_cont_sq",
        "_i_peak",
        "_tau",
    )

    def __init__(self, params: ActuatorParams) -> None:
        if params.model != "current_loop":
            raise ValueError(f"CurrentLoopDrive needs model 'current_loop', got {params.model!r}")
        super().__init__(params.K_f)
        self._tau = params.tau
        self._i_peak = params.i_peak
        self._i_cont = params.i_cont
        self._i_cont_sq = params.i_cont**2
        self._E_max = params.i2t_budget
        self._E_release = params.i2t_release_fraction * params.i2t_budget
        self._h = -1.0  # sub-step length the cached factors belong to
        self._decay = self._avg = self._A1 = self._A2 = 0.0
        self._i = self._cmd = self._E = 0.0
        self._folded = False

    def reset(self) -> None:
        self._i = self._cmd = self._E = 0.0
        self._folded = False

    def set_command(self, i_cmd: float) -> None:
        self._cmd = i_cmd

    def _factors(self, h: float) -> None:
        # Cached because the plant uses the same h for every sub-step of a period.
        self._h = h
        if self._tau == 0.0:
            self._decay = self._avg = self._A1 = self._A2 = 0.0
            return
        r = h / self._tau
        self._decay = math.exp(-r)
        self._A1 = -self._tau * math.expm1(-r)  # τ(1 − e^(−h/τ)), no cancellation
        self._A2 = -0.5 * self._tau * math.expm1(-2.0 * r)  # (τ/2)(1 − e^(−2h/τ))
        self._avg = self._A1 / h

    def advance(self, h: float) -> float:
        if h != self._h:
            self._factors(h)
        lim = self._i_cont if self._folded else self._i_peak
        c = self._cmd
        if c > lim:
            c = lim
        elif c < -lim:
            c = -lim
        d = self._i - c
        mean = c + d * self._avg
        sq_integral = c * c * h + 2.0 * c * d * self._A1 + d * d * self._A2
        self._i = c + d * self._decay
        heat = self._E + sq_integral - self._i_cont_sq * h
        if heat < 0.0:
            heat = 0.0
        self._E = heat
        if self._folded:
            if heat <= self._E_release:
                self._folded = False
        elif heat >= self._E_max:
            self._folded = True
        return mean

    @property
    def current(self) -> float:
        return self._i

    @property
    def command(self) -> float:
        return self._cmd

    @property
    def limit(self) -> float:
        return self._i_cont if self._folded else self._i_peak

    @property
    def i2t(self) -> float:
        """Accumulated heating above the continuous rating E, A²·s."""
        return self._E

    @property
    def i2t_budget(self) -> float:
        """E_max, A²·s: the fold-back threshold."""
        return self._E_max

    @property
    def folded_back(self) -> bool:
        """True while the limit is folded back to the continuous current."""
        return self._folded


def make_actuator(params: ActuatorParams) -> Actuator:
    """Build the actuator a profile asks for (chosen by ``params.model``)."""
    if params.model == "ideal":
        return IdealActuator(params.K_f)
    return CurrentLoopDrive(params)
