"""Sliding-mode building blocks shared by HSM (35), HFTSM (36) and DOSHFTSM (9)-(19).

One first-level surface covers all three controllers. For a subsystem with position e,
rate ė, integral I = ∫e dt and acceleration ë = f' + b·u + n:

    s   = e + λ·I                          (9)   (λ = 0: HSM, HFTSM)
    ṡ   = ė + λ·e                          (9)
    σ   = α·s + β·sig(s, r) + ṡ            (10)  (β = 0: HSM's s_i of (35))
    σ̇   = ë + λ·ė + ṡ·(α + β·r·|s|^(r-1))
    b·u_eq = -(f' + n̂ + λ·ė + ṡ·(α + β·r·|s|^(r-1)))     (11), (12), (35), (36)

so that σ̇ = 0 when u = u_eq and n = n̂. The second level (14) is ``S = a1·σ1 + a2·σ2``,
and with a reaching law ``Ṡ = -K(S, ‖M‖∞)`` the switching term (18) and the total
control (19) follow:

    u_sw = -(a1·b1·u_eq2 + a2·b2·u_eq1 + K) / (a1·b1 + a2·b2)              (18)
    u    = (a1·b1·u_eq1 + a2·b2·u_eq2 - K) / (a1·b1 + a2·b2)               (19)

(19) is evaluated in the form ``(a1·N1 + a2·N2 - K)/D`` with ``N_i = b_i·u_eq_i``, so it
never divides by b1 (which vanishes at |x1| = 90°).

Near-singularity guard (documented choice): ``D = a1·b1 + a2·b2`` vanishes where the two
subsystems' input gains cancel (|x1| = acos(2/3) ≈ 48.2° for Table 1 and the paper's
plant). ``|D|`` is floored at ``denom_min`` keeping its sign, the result carries
``singular = True``, and u stays finite. Under the guard (18) no longer holds exactly;
u_sw is then reported as ``u - u_eq1 - u_eq2`` so that (13) holds in the logs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

from controller.checks import finite_positive
from controller.power import DEFAULT_POW_EPS, dpow_factor, odd_ratio, sig_pow

#: Floor for |b_i| when u_eq_i = N_i / b_i is reported (diagnostics only).
B_FLOOR = 1e-9


@dataclass(frozen=True, slots=True)
class Surface:
    """First-level (integral fast terminal) sliding surface of one subsystem, (9)-(10).

    Attributes:
        alpha: linear gain α (1/s), > 0.
        beta: fractional gain β, >= 0 (0 gives the linear surface of HSM).
        q, p: odd integers of the exponent r = q/p < 1 (ignored when beta = 0).
        lam: integral gain λ (1/s), >= 0 (0: no integral action, as in (35), (36)).
        pow_eps: floor of |s| in the factor s^(r-1); see ``controller.power``.
    """

    alpha: float
    beta: float = 0.0
    q: int = 1
    p: int = 1
    lam: float = 0.0
    pow_eps: float = DEFAULT_POW_EPS

    def __post_init__(self) -> None:
        finite_positive("Surface.alpha", self.alpha)
        finite_positive("Surface.beta", self.beta, allow_zero=True)
        finite_positive("Surface.lam", self.lam, allow_zero=True)
        finite_positive("Surface.pow_eps", self.pow_eps)
        if self.beta > 0:
            odd_ratio(self.q, self.p, "Surface exponent")

    @property
    def r(self) -> float:
        """The exponent q/p."""
        return self.q / self.p


def surface_terms(
    sf: Surface, e: float, e_dot: float, integral: float, f: float, n_hat: float
) -> tuple[float, float, float]:
    """Evaluate one subsystem: ``(s, σ, N)`` with ``N = b·u_eq``.

    Args:
        sf: the surface parameters.
        e, e_dot: position and rate of the subsystem (rad, rad/s or m, m/s).
        integral: ∫e dt (rad·s or m·s).
        f: the nominal drift f' of (34) for this subsystem.
        n_hat: the disturbance estimate (0 without an observer).

    Returns:
        s of (9), σ (``S_sosl``) of (10), and N = b·u_eq of (11)/(12).
    """
    lam = sf.lam
    s = e + lam * integral
    s_dot = e_dot + lam * e
    if sf.beta:
        r = sf.q / sf.p
        sigma = sf.alpha * s + sf.beta * sig_pow(s, r) + s_dot
        gain = sf.alpha + sf.beta * dpow_factor(s, r, sf.pow_eps)
    else:
        sigma = sf.alpha * s + s_dot
        gain = sf.alpha
    N = -(f + n_hat + lam * e_dot + s_dot * gain)
    return s, sigma, N


class ReachingLaw(Protocol):
    """A reaching law ``Ṡ = -K(S, ‖M‖∞)``; ``term`` returns K."""

    def term(self, S: float, M_inf: float) -> float:
        """Return K for the second-level surface S and ‖M‖∞ = max(|σ1|, |σ2|)."""
        ...


@dataclass(frozen=True, slots=True)
class ExponentialReaching:
    """Exponential reaching law of (35), (36): ``Ṡ = -ρ·S - w·sgn(S)``."""

    rho: float
    w: float

    def __post_init__(self) -> None:
        finite_positive("ExponentialReaching.rho", self.rho, allow_zero=True)
        finite_positive("ExponentialReaching.w", self.w, allow_zero=True)

    def term(self, S: float, M_inf: float) -> float:
        """K = ρ·S + w·sgn(S) (sgn(0) = 0)."""
        sgn = (S > 0.0) - (S < 0.0)
        return self.rho * S + self.w * sgn


@dataclass(frozen=True, slots=True)
class DoublePowerReaching:
    """Variable-coefficient double-power reaching law (15):

    ``Ṡ = -(k1·|S|^c1·sgn(S) + k2·|S|^c2·sgn(S))·(1 + 2‖M‖∞)``, 0 < c1 < 1 < c2.
    """

    k1: float
    k2: float
    c1: float
    c2: float

    def __post_init__(self) -> None:
        finite_positive("DoublePowerReaching.k1", self.k1)
        finite_positive("DoublePowerReaching.k2", self.k2)
        if not (isinstance(self.c1, int | float) and 0.0 < self.c1 < 1.0):
            raise ValueError(f"DoublePowerReaching.c1 = {self.c1!r}: the paper requires 0 < c1 < 1")
        if not (isinstance(self.c2, int | float) and math.isfinite(self.c2) and self.c2 > 1.0):
            raise ValueError(f"DoublePowerReaching.c2 = {self.c2!r}: the paper requires c2 > 1")

    def term(self, S: float, M_inf: float) -> float:
        """K = (k1·sig(S, c1) + k2·sig(S, c2))·(1 + 2‖M‖∞)."""
        return (self.k1 * sig_pow(S, self.c1) + self.k2 * sig_pow(S, self.c2)) * (
            1.0 + 2.0 * M_inf
        )


def hierarchical_control(
    N1: float,
    N2: float,
    b1: float,
    b2: float,
    a1: float,
    a2: float,
    K: float,
    denom_min: float,
) -> tuple[float, float, float, float, float, bool]:
    """Total control (19) with its parts (11), (12), (18) and the singularity guard.

    Args:
        N1, N2: ``b_i·u_eq_i`` from :func:`surface_terms`.
        b1, b2: input gains of (34).
        a1, a2: second-level weights of (14).
        K: the reaching-law term.
        denom_min: floor of |a1·b1 + a2·b2| (see the module docstring).

    Returns:
        ``(u, u_eq1, u_eq2, u_sw, D, singular)`` with D the unguarded denominator.
    """
    D = a1 * b1 + a2 * b2
    singular = not abs(D) >= denom_min  # also catches a NaN denominator
    Dg = math.copysign(denom_min, D) if singular else D
    u = (a1 * N1 + a2 * N2 - K) / Dg  # (19)
    u_eq1 = N1 / (b1 if abs(b1) >= B_FLOOR else math.copysign(B_FLOOR, b1))  # (11)
    u_eq2 = N2 / (b2 if abs(b2) >= B_FLOOR else math.copysign(B_FLOOR, b2))  # (12)
    # (18), or under the guard the remainder that keeps (13) exact
    u_sw = u - u_eq1 - u_eq2 if singular else -(a1 * b1 * u_eq2 + a2 * b2 * u_eq1 + K) / D
    return u, u_eq1, u_eq2, u_sw, D, singular
