"""TANH tracking differentiator (4) and TANH disturbance observer (5).

Both share one nonlinear right-hand side,

    a(e, v) = -R²·[m1·tanh(h1·e) + m2·tanh(h2·v / R)],

with e the tracking error and v the rate state. (4) is ``ẋ1 = x2, ẋ2 = a(x1 - v(t), x2)``;
(5) is, per channel, ``x̂̇ = f' + b·u + n̂, n̂̇ = a(x̂ - x, n̂)``.

Discrete-time form (documented choice; the paper gives only the continuous one). With
sample period h:

* TD, forward Euler (Han's discrete TD): ``x1 ← x1 + h·x2``,
  ``x2 ← x2 + h·a(x1_old - v_k, x2_old)``; the updated state is the output at sample k.
* DOB, semi-implicit Euler: predict ``x̂_k = x̂_{k-1} + h·(f'_{k-1} + b_{k-1}·u_{k-1} + n̂_{k-1})``
  with the force that was *actually applied* over the last period, then innovate with the
  newest measurement ``n̂_k = n̂_{k-1} + h·a(x̂_k - x_k, n̂_{k-1})``.

Linearised about zero, both are the second-order filter ``ë + R·m2·h2·ė + R²·m1·h1·e = 0``
(natural frequency ``R·sqrt(m1·h1)``, damping ``sqrt(m2²h2²/(4·m1·h1))``); the discrete
forms are checked for stability at construction.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from controller.checks import finite_positive

_tanh = math.tanh


@dataclass(frozen=True, slots=True)
class TanhGains:
    """Gains of the TANH right-hand side shared by (4) and (5).

    The defaults are the paper's Table 1 observer gains, so ``TanhGains()`` is that
    preset; the tracking differentiators (4) take their shape and a faster R
    (:func:`tracking_gains`).

    Attributes:
        R: speed factor, R > 0 (1/s).
        m1, m2: weights of the error and rate terms, > 0.
        h1, h2: slopes of the error and rate tanh terms, > 0.
    """

    R: float = 25.0
    m1: float = 1.0
    m2: float = 1.0
    h1: float = 5.0
    h2: float = 5.0

    def __post_init__(self) -> None:
        for name in ("R", "m1", "m2", "h1", "h2"):
            finite_positive(f"TanhGains.{name}", getattr(self, name))

    @classmethod
    def table1(cls) -> TanhGains:
        """Table 1's observer gains: the defaults."""
        return cls()

    def check_sample_period(self, h: float, what: str) -> None:
        """Raise ``ValueError`` if Euler at period h (s) is unstable for the linearised filter.

        The linearisation is the worst case for stability: tanh has its largest slope at 0.
        """
        finite_positive(f"{what}.dt", h, unit="s")
        k1 = self.R * self.R * self.m1 * self.h1
        k2 = self.R * self.m2 * self.h2
        # Euler map [[1, h], [-h k1, 1 - h k2]]: stable iff both eigenvalues are inside the
        # unit circle (Jury: |det| < 1 and |tr| < 1 + det).
        det = 1.0 - h * k2 + h * h * k1
        tr = 2.0 - h * k2
        if not (abs(det) < 1.0 and abs(tr) < 1.0 + det):
            raise ValueError(
                f"{what}: dt = {h} s is too long for R = {self.R}, m1·h1 = {self.m1 * self.h1},"
                f" m2·h2 = {self.m2 * self.h2} (the Euler step of (4)/(5) is unstable);"
                " use a shorter control period or a smaller R"
            )


#: ω_n·dt of tracking differentiators derived from the sample period (:func:`tracking_gains`)
TD_OMEGA_DT = 0.2


def tracking_gains(dt: float, shape: TanhGains | None = None) -> TanhGains:
    """Gains of the tracking differentiators (4) for sample period dt (s): this project's
    rule, since the paper gives no gains for (4) (it publishes only the observer's).

    The TDs feed the DOB (5) its rates, so they must be faster than the DOB: a TD as slow
    as the DOB (Table 1's R = 25 for both) lags the rate by 1/R = 40 ms, the DOB reads that
    lag as disturbance, and n̂ rings (README, "The observer on the bus"). The rule keeps
    Table 1's shape (m1, m2, h1, h2) and takes R so that the TD's natural frequency
    ``R·sqrt(m1·h1)`` is ``TD_OMEGA_DT/dt`` (200 rad/s at 1 kHz: R = 89 /s, four times the
    DOB's bandwidth), the fastest its Euler step still follows, and never below the shape's
    own R (Table 1's, at long periods).
    """
    finite_positive("tracking_gains.dt", dt, unit="s")
    g = shape if shape is not None else TanhGains.table1()
    R = max(g.R, TD_OMEGA_DT / (dt * math.sqrt(g.m1 * g.h1)))
    return dataclasses.replace(g, R=R)


class _TanhRHS:
    """Precomputed constants of a(e, v) for the hot path."""

    __slots__ = ("_h1", "_h2_over_R", "_m1R2", "_m2R2", "gains")

    def __init__(self, gains: TanhGains) -> None:
        self.gains = gains
        R2 = gains.R * gains.R
        self._m1R2 = gains.m1 * R2
        self._m2R2 = gains.m2 * R2
        self._h1 = gains.h1
        self._h2_over_R = gains.h2 / gains.R

    def accel(self, e: float, v: float) -> float:
        """``-R²[m1 tanh(h1 e) + m2 tanh(h2 v / R)]`` (the bracket of (4) and (5))."""
        return -(self._m1R2 * _tanh(self._h1 * e) + self._m2R2 * _tanh(self._h2_over_R * v))


class TanhTD(_TanhRHS):
    """TANH tracking differentiator (4) for one signal, as a discrete-time filter.

    ``update(v)`` takes a sampled position (rad or m) and returns the filtered position
    and its rate (rad/s or m/s).
    """

    __slots__ = ("dt", "x1", "x2")

    def __init__(self, gains: TanhGains, dt: float) -> None:
        gains.check_sample_period(dt, "TanhTD")
        super().__init__(gains)
        self.dt = dt
        self.x1 = 0.0
        self.x2 = 0.0

    def rhs(self, x1: float, x2: float, v: float) -> tuple[float, float]:
        """Continuous-time right-hand side of (4): ``(ẋ1, ẋ2)`` for input v."""
        return x2, self.accel(x1 - v, x2)

    def reset(self, v: float, v_dot: float = 0.0) -> None:
        """Start at position v with rate v_dot (the filter then has zero error)."""
        self.x1 = v
        self.x2 = v_dot

    def update(self, v: float) -> tuple[float, float]:
        """Advance one sample with input v (forward Euler); return ``(x1, x2)``."""
        self.rate(v)
        return self.x1, self.x2

    def rate(self, v: float) -> float:
        """Advance one sample with input v, as :meth:`update`; return the rate x2 only
        (the hot path's form: no tuple built)."""
        x1 = self.x1
        x2 = self.x2
        dt = self.dt
        self.x1 = x1 + dt * x2
        # accel() written out: a call costs more than the arithmetic of (4)
        x2 = self.x2 = x2 - dt * (self._m1R2 * _tanh(self._h1 * (x1 - v))
                                  + self._m2R2 * _tanh(self._h2_over_R * x2))
        return x2


class TanhDOB(_TanhRHS):
    """One channel of the TANH disturbance observer (5).

    Per sample: ``update(x)`` with the measured (or TD-estimated) rate x, which returns n̂;
    then ``set_model(f_plus_bu)`` with ``f' + b·u`` evaluated at this sample for the
    force that will actually be applied over the coming period.
    """

    __slots__ = ("_model", "dt", "n_hat", "x_hat")

    def __init__(self, gains: TanhGains, dt: float) -> None:
        gains.check_sample_period(dt, "TanhDOB")
        super().__init__(gains)
        self.dt = dt
        self.x_hat = 0.0
        self.n_hat = 0.0
        self._model = 0.0

    def rhs(self, x_hat: float, n_hat: float, x: float, f_plus_bu: float) -> tuple[float, float]:
        """Continuous-time right-hand side of (5) for one channel: ``(x̂̇, n̂̇)``."""
        return f_plus_bu + n_hat, self.accel(x_hat - x, n_hat)

    def reset(self, x: float, n_hat: float = 0.0) -> None:
        """Start with x̂ equal to the measured rate x and the estimate n̂ (default 0)."""
        self.x_hat = x
        self.n_hat = n_hat
        self._model = 0.0

    def set_model(self, f_plus_bu: float) -> None:
        """Record ``f'(x_k) + b(x_k)·u_k`` (u_k: the force applied from sample k on)."""
        self._model = f_plus_bu

    def predict(self, n: int) -> None:
        """Advance n periods without a sample: x̂ with the model, n̂ held."""
        self.x_hat += n * self.dt * (self._model + self.n_hat)

    def update(self, x: float) -> float:
        """Advance one sample with the newest rate x; return n̂ (same unit as ẋ)."""
        n_hat = self.n_hat
        self.x_hat += self.dt * (self._model + n_hat)
        self.n_hat = n_hat + self.dt * self.accel(self.x_hat - x, n_hat)
        return self.n_hat
