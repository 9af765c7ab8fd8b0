"""The paper's two simulation scenarios (Section 4) as data.

In the disturbed form (3) the plant is ``ẋ2 = f1' + b1·(u + w) + n1``,
``ẋ4 = f2' + b2·(u + w) + n2`` with ``n_i = Δf_i(x) + d_i(t)`` and an input disturbance
w(t). The true lumped disturbance that the DOB (5) estimates is therefore
``n1 + b1·w`` and ``n2 + b2·w``.

* Scenario 1: x(0) = [-30/57.3, 0, 0, 0], d1 = d2 = 0.0873·sin t, Δf1 = 0.1·sin x1,
  Δf2 = 0.1·sin x3, w = 0.
* Scenario 2: x(0) = [-45/57.3, 0, 0, 0], d1 = d2 = 0.1·sin t, Δf1 = 0.1·cos x1,
  Δf2 = 0.5·sin x3, and the paper's "5 sin(t) interference signal added to the simulation
  until 5 s". The paper does not say where it enters; our reading (documented choice) is a
  force on the cart input, ``w = 5·sin t`` N for t < 5 s, the usual place for an
  interference signal in a Simulink model and the one that excites both channels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

Trig = Literal["sin", "cos"]


@dataclass(frozen=True, slots=True)
class Scenario:
    """One closed-loop scenario.

    Attributes:
        name: short name (``"s1"``, ``"s2"``).
        x0: initial state [x1, x2, x3, x4] (rad, rad/s, m, m/s).
        d_amp: amplitude of d1 = d2 = d_amp·sin t (rad/s² and m/s² alike, as printed).
        df1: (function, amplitude) of Δf1 = amp·fn(x1).
        df2: (function, amplitude) of Δf2 = amp·fn(x3).
        w_amp: amplitude of the input force disturbance w = w_amp·sin t, N.
        w_until: w acts for t < w_until, s.
    """

    name: str
    x0: tuple[float, float, float, float]
    d_amp: float
    df1: tuple[Trig, float]
    df2: tuple[Trig, float]
    w_amp: float = 0.0
    w_until: float = 0.0

    def n(self, t: float, x1: float, x3: float) -> tuple[float, float]:
        """``(n1, n2) = (Δf1 + d1, Δf2 + d2)`` of (3) at time t (s)."""
        d = self.d_amp * math.sin(t)
        fn1 = math.sin if self.df1[0] == "sin" else math.cos
        fn2 = math.sin if self.df2[0] == "sin" else math.cos
        return self.df1[1] * fn1(x1) + d, self.df2[1] * fn2(x3) + d

    def w(self, t: float) -> float:
        """Input force disturbance at time t, N."""
        return self.w_amp * math.sin(t) if t < self.w_until else 0.0


SCENARIO_1 = Scenario(
    name="s1",
    x0=(-30 / 57.3, 0.0, 0.0, 0.0),
    d_amp=0.0873,
    df1=("sin", 0.1),
    df2=("sin", 0.1),
)

SCENARIO_2 = Scenario(
    name="s2",
    x0=(-45 / 57.3, 0.0, 0.0, 0.0),
    d_amp=0.1,
    df1=("cos", 0.1),
    df2=("sin", 0.5),
    w_amp=5.0,
    w_until=5.0,
)

SCENARIOS: dict[str, Scenario] = {"s1": SCENARIO_1, "s2": SCENARIO_2}
