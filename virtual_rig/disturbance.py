"""Disturbance inputs of the virtual rig: external force/torque and the paper's scenarios.

Two kinds, both applied by ``virtual_rig.plant.CartPolePlant``:

* **Physical inputs**: an external force on the cart (N, along +x) and an external
  torque on the pole about the pivot (N·m, in the sense of positive θ). Each is a set
  value or a callable ``f(t, θ, θ̇, x_c, ẋ_c) -> value`` (s, rad, rad/s, m, m/s),
  evaluated at every RK4 stage. They enter the generalised forces, so their effect on
  θ̈ and ẍ_c goes through the mass matrix like any real push.

* **The paper's scenario disturbances** (Section 4), which the paper writes directly as
  generalised accelerations in (1)-(3): n1 = Δf1 + d1 is added to θ̈ (rad/s²) and
  n2 = Δf2 + d2 to ẍ_c (m/s²), with

      d1 = d1_amp·sin t,  d2 = d2_amp·sin t,
      Δf1 = df1_sin·sin x1 + df1_cos·cos x1,  Δf2 = df2_sin·sin x3,

  t in s since the plant's reset, x1 = θ, x3 = x_c. Scenario 2 also has "a 5 sin(t)
  interference signal added to the simulation until 5 s": the paper does not say
  where. We read it as a *matched* disturbance on the control input, i.e. a force
  force_amp·sin t (N) on the cart for 0 <= t < force_until, which reaches θ̈ and ẍ_c
  as b1·F and b2·F. The switch-off at t = 5 s is a step in force; a sub-step that
  straddles it mixes the two sides in its RK4 stages (an impulse error below
  5 N × one sub-step, once).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

ExternalFn = Callable[[float, float, float, float, float], float]
"""``f(t, θ, θ̇, x_c, ẋ_c) -> value`` in SI units."""

ExternalInput = float | ExternalFn
"""A set value or a time/state callable."""


@dataclass(frozen=True, slots=True)
class PaperScenario:
    """Coefficients of one of the paper's disturbance scenarios (module docstring).

    Attributes:
        name: ``"scenario 1"`` or ``"scenario 2"``.
        d1_amp: amplitude of d1 = d1_amp·sin t, rad/s².
        d2_amp: amplitude of d2 = d2_amp·sin t, m/s².
        df1_sin: Δf1 coefficient of sin x1, rad/s².
        df1_cos: Δf1 coefficient of cos x1, rad/s².
        df2_sin: Δf2 coefficient of sin x3, m/s².
        force_amp: amplitude of the matched cart force force_amp·sin t, N.
        force_until: the cart force acts for 0 <= t < force_until, s.
        start: plant time at which the scenario's clock starts (t above is measured from
            it; nothing acts before it), s. A rig whose pole is held by hand until the
            drive first pushes starts the scenario at the release.
    """

    name: str
    d1_amp: float
    d2_amp: float
    df1_sin: float
    df1_cos: float
    df2_sin: float
    force_amp: float = 0.0
    force_until: float = 0.0
    start: float = 0.0

    @classmethod
    def scenario_1(cls) -> PaperScenario:
        """d1 = d2 = 0.0873 sin t, Δf1 = 0.1 sin x1, Δf2 = 0.1 sin x3."""
        return cls("scenario 1", d1_amp=0.0873, d2_amp=0.0873, df1_sin=0.1, df1_cos=0.0,
                   df2_sin=0.1)  # fmt: skip

    @classmethod
    def scenario_2(cls) -> PaperScenario:
        """d1 = d2 = 0.1 sin t, Δf1 = 0.1 cos x1, Δf2 = 0.5 sin x3, 5 sin t N until 5 s."""
        return cls("scenario 2", d1_amp=0.1, d2_amp=0.1, df1_sin=0.0, df1_cos=0.1,
                   df2_sin=0.5, force_amp=5.0, force_until=5.0)  # fmt: skip

    def bounds(self) -> tuple[float, float, float]:
        """``(|n1|, |n2|, |F|)`` at most: the largest generalised accelerations the
        scenario adds to θ̈ (rad/s²) and ẍ_c (m/s²), and its largest cart force (N), which
        a host that knows its in-process rig's scenario adds to its model's tolerance."""
        return (self.d1_amp + abs(self.df1_sin) + abs(self.df1_cos),
                self.d2_amp + abs(self.df2_sin), abs(self.force_amp))

    @classmethod
    def by_number(cls, number: int) -> PaperScenario:
        """The paper's scenario 1 or 2.

        Raises:
            ValueError: for any other number.
        """
        if number == 1:
            return cls.scenario_1()
        if number == 2:
            return cls.scenario_2()
        raise ValueError(f"the paper has scenarios 1 and 2, not {number!r}")
