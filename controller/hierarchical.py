"""Hierarchical sliding-mode controllers: DOSHFTSM (9)-(19) and the baselines HSM (35)
and HFTSM (36), as one law with three parameter sets.

All three are ``u = (a1·N1 + a2·N2 - K)/(a1·b1 + a2·b2)`` (19) over the first-level
surfaces of ``controller.sliding``; they differ only in

* the surface of each subsystem (HSM: linear, λ = β = 0; HFTSM: fast terminal, λ = 0;
  DOSHFTSM: integral fast terminal (9), (10));
* the reaching law (HSM, HFTSM: exponential; DOSHFTSM: double power (15));
* the disturbance estimate (DOSHFTSM: the TANH DOB (5); the others: none).

Typo fixed (36): the paper prints HFTSM's ``u_eq2 = (f2 + x4(...))/b2`` without the minus
sign that (35) and the derivation of (19) need; we use ``u_eq2 = -(f2 + x4(...))/b2``.

The baselines use the nominal drift f' of (34) where (35), (36) write f: a controller
cannot know the unknown part Δf.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import ClassVar

from controller.base import ControllerBase
from controller.checks import finite_positive
from controller.contract import Command, VelocitySource, command
from controller.eso import ESOGains
from controller.model import CartPoleParams
from controller.observer import TanhDOB, TanhGains
from controller.power import DEFAULT_POW_EPS
from controller.sliding import (
    DoublePowerReaching,
    ExponentialReaching,
    ReachingLaw,
    Surface,
    hierarchical_control,
    surface_terms,
)

#: Default floor of |a1·b1 + a2·b2| (1/kg). |D| is 0.49 upright for the paper's plant and
#: Table 1; the floor acts within about ±1° of the singular angle acos(2/3) ≈ 48.2°.
DEFAULT_DENOM_MIN = 0.02


class HierarchicalSMC(ControllerBase):
    """The hierarchical sliding-mode law shared by HSM, HFTSM and DOSHFTSM.

    Args:
        name: controller name (for logs).
        surface1, surface2: first-level surfaces of the pendulum (x1) and cart (x3).
        a1, a2: second-level weights of (14).
        reaching: the reaching law.
        observer: TANH DOB gains of (5), or None for no disturbance estimate.
        denom_min: guard floor of |a1·b1 + a2·b2|.
        plant, dt, velocity, td_gains, eso_gains: see :class:`controller.base.ControllerBase`.
    """

    def __init__(
        self,
        name: str,
        surface1: Surface,
        surface2: Surface,
        a1: float,
        a2: float,
        reaching: ReachingLaw,
        observer: TanhGains | None,
        denom_min: float,
        plant: CartPoleParams,
        dt: float,
        velocity: VelocitySource = VelocitySource.MEASURED,
        td_gains: TanhGains | None = None,
        eso_gains: ESOGains | None = None,
    ) -> None:
        self.name = name
        super().__init__(plant, dt, velocity, td_gains, eso_gains)
        denom_min = finite_positive(f"{name}.denom_min", denom_min, unit="1/kg")
        self.surface1 = surface1
        self.surface2 = surface2
        self.a1 = float(a1)
        self.a2 = float(a2)
        self.reaching = reaching
        self.denom_min = float(denom_min)
        #: with the ESO velocity source the ESOs supply n̂ (the law's disturbance term),
        #: in place of the TANH DOB (5)
        self._eso_n = observer is not None and self._eso is not None
        use_dob = observer is not None and not self._eso_n
        dob_gains = observer if use_dob else None
        self._dob1 = TanhDOB(dob_gains, self.dt) if dob_gains is not None else None
        self._dob2 = TanhDOB(dob_gains, self.dt) if dob_gains is not None else None
        self._I1 = 0.0
        self._I3 = 0.0
        self._n1 = 0.0
        self._n2 = 0.0
        self._fb = (0.0, 0.0, 0.0, 0.0)
        self._gap = 0  # periods without a sample before the coming one (_coast_law)

    def law(
        self,
        x1: float,
        x2: float,
        x3: float,
        x4: float,
        I1: float,
        I3: float,
        n1: float,
        n2: float,
    ) -> Command:
        """Evaluate the law at a state; no state advances.

        Args:
            x1, x2, x3, x4: state (rad, rad/s, m, m/s), rates as the law should use them.
            I1, I3: ∫x1 dt (rad·s) and ∫x3 dt (m·s) of the integral surfaces (9).
            n1, n2: disturbance estimates n̂1 (rad/s²), n̂2 (m/s²).

        Returns:
            The command with all diagnostics. f', b of (34) are cached for the DOB's next
            prediction (``set_model``).
        """
        f1, b1, f2, b2 = fb = self.model.terms(x1, x2)
        self._fb = fb
        s1, S1, N1 = surface_terms(self.surface1, x1, x2, I1, f1, n1)  # (9)-(11)
        s2, S2, N2 = surface_terms(self.surface2, x3, x4, I3, f2, n2)  # (9), (10), (12)
        S = self.a1 * S1 + self.a2 * S2  # (14)
        M_inf = abs(S1) if abs(S1) > abs(S2) else abs(S2)
        K = self.reaching.term(S, M_inf)  # (15) or (35)/(36)
        u, ueq1, ueq2, usw, D, sing = hierarchical_control(
            N1, N2, b1, b2, self.a1, self.a2, K, self.denom_min
        )  # (18), (19)
        return command(
            u=u,  # (19)
            s1=s1, s2=s2,  # (9)
            S_sosl1=S1, S_sosl2=S2,  # (10)
            S=S,  # (14)
            u_eq1=ueq1, u_eq2=ueq2, u_sw=usw,  # (11), (12), (18)
            n1_hat=n1, n2_hat=n2,  # (5)
            x2=x2, x4=x4,
            denom=D, singular=sing,  # (18)/(19) and its guard
        )

    # -- discrete ------------------------------------------------------------------------
    def _reset_law(self, x1: float, x2: float, x3: float, x4: float) -> None:
        self._I1 = 0.0
        self._I3 = 0.0
        self._n1 = 0.0
        self._n2 = 0.0
        self._gap = 0
        if self._dob1 is not None and self._dob2 is not None:
            self._dob1.reset(x2)
            self._dob2.reset(x4)

    def _step(self, x1: float, x2: float, x3: float, x4: float, propagate: bool) -> Command:
        dob1 = self._dob1
        dob2 = self._dob2
        if propagate:
            dt = self.dt
            if self._gap:  # the periods without a sample, at this sample's value
                dt *= 1 + self._gap
                self._gap = 0
            self._I1 += dt * x1  # ∫x1 dt, backward rectangle
            self._I3 += dt * x3
            if dob1 is not None and dob2 is not None:
                self._n1 = dob1.update(x2)
                self._n2 = dob2.update(x4)
            elif self._eso_n and self._eso is not None:
                self._n1 = self._eso.n1  # advanced by ControllerBase.update
                self._n2 = self._eso.n2
        cmd = self.law(x1, x2, x3, x4, self._I1, self._I3, self._n1, self._n2)
        if dob1 is not None and dob2 is not None:
            f1, b1, f2, b2 = self._fb
            u = cmd.u
            dob1.set_model(f1 + b1 * u)
            dob2.set_model(f2 + b2 * u)
        return cmd

    def _coast_law(self, n: int) -> None:
        """Over n periods without a sample: the DOB predicts with its model and n̂ held,
        the integrals take the coming sample's value for them too."""
        self._gap = n
        for dob in (self._dob1, self._dob2):
            if dob is not None:
                dob.predict(n)

    def report_applied(self, u: float) -> None:
        """Predict the DOB with the force actually applied (N), not the commanded one."""
        super().report_applied(u)
        if self._dob1 is not None and self._dob2 is not None:
            f1, b1, f2, b2 = self._fb
            self._dob1.set_model(f1 + b1 * u)
            self._dob2.set_model(f2 + b2 * u)

    @property
    def integrals(self) -> tuple[float, float]:
        """(∫x1 dt, ∫x3 dt) of the integral surfaces (9)."""
        return self._I1, self._I3

    # -- continuous ----------------------------------------------------------------------
    def _ct_law_init(self, x: Sequence[float]) -> list[float]:
        z = [0.0, 0.0]  # ∫x1, ∫x3
        if self._dob1 is not None:
            z += [x[1], 0.0, x[3], 0.0]  # x̂2, n̂1, x̂4, n̂2
        return z

    def _ct_law_eval(
        self, x1: float, x2: float, x3: float, x4: float, z: Sequence[float]
    ) -> tuple[Command, list[float]]:
        dob1 = self._dob1
        if dob1 is None:
            n1, n2 = self._ct_n if self._eso_n else (0.0, 0.0)
            cmd = self.law(x1, x2, x3, x4, z[0], z[1], n1, n2)
            return cmd, [x1, x3]
        xh2, n1, xh4, n2 = z[2], z[3], z[4], z[5]
        cmd = self.law(x1, x2, x3, x4, z[0], z[1], n1, n2)
        f1, b1, f2, b2 = self._fb
        u = cmd.u
        dxh2, dn1 = dob1.rhs(xh2, n1, x2, f1 + b1 * u)  # (5), channel 1
        dxh4, dn2 = dob1.rhs(xh4, n2, x4, f2 + b2 * u)  # (5), channel 2 (same gains)
        return cmd, [x1, x3, dxh2, dn1, dxh4, dn2]


# -- parameter sets and Table 1 presets ----------------------------------------------------

_Parts = tuple[Surface, Surface, ReachingLaw, TanhGains | None]


class _HierarchicalParams:
    """What the three parameter sets share: ``build`` and the second-level weights."""

    __slots__ = ()
    name: ClassVar[str]
    a1: float
    a2: float
    denom_min: float

    def __post_init__(self) -> None:
        # Validate at construction, so a bad preset fails where it is written.
        self._parts()
        finite_positive(f"{type(self).__name__}.denom_min", self.denom_min, unit="1/kg")

    def _parts(self) -> _Parts:
        raise NotImplementedError

    def build(
        self,
        plant: CartPoleParams,
        dt: float,
        velocity: VelocitySource = VelocitySource.MEASURED,
        td_gains: TanhGains | None = None,
        eso_gains: ESOGains | None = None,
    ) -> HierarchicalSMC:
        """The controller for this parameter set (see :class:`HierarchicalSMC`)."""
        surface1, surface2, reaching, observer = self._parts()
        return HierarchicalSMC(
            self.name, surface1, surface2, self.a1, self.a2, reaching, observer,
            self.denom_min, plant, dt, velocity, td_gains, eso_gains,
        )


@dataclass(frozen=True, slots=True)
class HSMParams(_HierarchicalParams):
    """HSM (35): linear surfaces ``s_i = α_i·e + ė`` and an exponential reaching law.

    The defaults are the paper's Table 1, HSM column (α, ρ, w of (35), a of (14)), so
    ``HSMParams()`` is that preset; ``denom_min`` is this project's guard, not the paper's.
    """

    name: ClassVar[str] = "HSM"

    alpha1: float = 3.5
    alpha2: float = 1.5
    rho: float = 1.0
    w: float = 0.8
    a1: float = -1.0
    a2: float = 1.0
    denom_min: float = DEFAULT_DENOM_MIN

    @classmethod
    def table1(cls) -> HSMParams:
        """Table 1, HSM column: the defaults."""
        return cls()

    def _parts(self) -> _Parts:
        return (
            Surface(alpha=self.alpha1),
            Surface(alpha=self.alpha2),
            ExponentialReaching(self.rho, self.w),
            None,
        )


@dataclass(frozen=True, slots=True)
class HFTSMParams(_HierarchicalParams):
    """HFTSM (36): fast terminal surfaces ``s_i = α_i·e + β_i·e^(q/p) + ė``, exponential
    reaching law.

    The defaults are the paper's Table 1, HFTSM column (α, β, q, p, ρ, w of (36), a of
    (14)), so ``HFTSMParams()`` is that preset; ``pow_eps`` and ``denom_min`` are this
    project's guards, not the paper's.
    """

    name: ClassVar[str] = "HFTSM"

    alpha1: float = 2.7
    alpha2: float = 0.01
    beta1: float = 0.01
    beta2: float = 1.0
    q1: int = 19
    p1: int = 21
    q2: int = 19
    p2: int = 21
    rho: float = 1.0
    w: float = 0.8
    a1: float = -1.0
    a2: float = 1.0
    pow_eps: float = DEFAULT_POW_EPS
    denom_min: float = DEFAULT_DENOM_MIN

    @classmethod
    def table1(cls) -> HFTSMParams:
        """Table 1, HFTSM column: the defaults."""
        return cls()

    def _parts(self) -> _Parts:
        return (
            Surface(self.alpha1, self.beta1, self.q1, self.p1, 0.0, self.pow_eps),
            Surface(self.alpha2, self.beta2, self.q2, self.p2, 0.0, self.pow_eps),
            ExponentialReaching(self.rho, self.w),
            None,
        )


@dataclass(frozen=True, slots=True)
class DOSHFTSMParams(_HierarchicalParams):
    """DOSHFTSM (9)-(19): integral fast terminal surfaces, double-power reaching law (15)
    and the TANH disturbance observer (5).

    The defaults are the paper's Table 1, DOSHFTSM column (α, β, q, p, λ of (9), (10); a
    of (14); k, c of (15); the observer's gains of (5), see :class:`TanhGains`), so
    ``DOSHFTSMParams()`` is that preset; ``pow_eps`` and ``denom_min`` are this
    project's guards, not the paper's.
    """

    name: ClassVar[str] = "DOSHFTSM"

    alpha1: float = 3.5
    alpha2: float = 0.01
    beta1: float = 0.01
    beta2: float = 1.0
    q1: int = 19
    p1: int = 21
    q2: int = 19
    p2: int = 21
    lam1: float = 0.001
    lam2: float = 0.001
    a1: float = -1.0
    a2: float = 1.0
    k1: float = 0.8
    k2: float = 1.0
    c1: float = 0.5
    c2: float = 1.5
    #: None holds n̂ at 0: the law of (19) without its observer, the ablation that shows
    #: what (5) buys (``[controller] observer = "off"``); not a controller of the paper.
    observer: TanhGains | None = field(default_factory=TanhGains.table1)
    pow_eps: float = DEFAULT_POW_EPS
    denom_min: float = DEFAULT_DENOM_MIN

    @classmethod
    def table1(cls) -> DOSHFTSMParams:
        """Table 1, DOSHFTSM column: the defaults."""
        return cls()

    def _parts(self) -> _Parts:
        return (
            Surface(self.alpha1, self.beta1, self.q1, self.p1, self.lam1, self.pow_eps),
            Surface(self.alpha2, self.beta2, self.q2, self.p2, self.lam2, self.pow_eps),
            DoublePowerReaching(self.k1, self.k2, self.c1, self.c2),
            self.observer,
        )
