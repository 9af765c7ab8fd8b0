"""The one "finite number > 0" check of controller/, and that every parameter uses it."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from controller.checks import finite_positive
from controller.hierarchical import DOSHFTSMParams, HierarchicalSMC, HSMParams
from controller.lqr import LQRParams
from controller.model import CartPoleParams
from controller.observer import TanhDOB, TanhGains, TanhTD
from controller.registry import make_controller
from controller.scenarios import SCENARIO_1
from controller.simulate import simulate
from controller.sliding import DoublePowerReaching, ExponentialReaching, Surface

P = CartPoleParams.paper()
CONTROLLER = Path(__file__).resolve().parents[2] / "controller"


@pytest.mark.parametrize("value", [1, 2.5, 1e-300, np.float64(3.0)])
def test_a_finite_positive_number_passes_and_comes_back_as_a_float(value: float) -> None:
    out = finite_positive("X.y", value)
    assert out == float(value) and type(out) is float


@pytest.mark.parametrize(
    ("value", "allow_zero", "unit", "message"),
    [
        (0.0, False, "", "X.y = 0.0: must be a finite number > 0"),
        (-1, False, "s", "X.y = -1: must be a finite number > 0 s"),
        (math.nan, False, "", "X.y = nan: must be a finite number > 0"),
        (math.inf, False, "", "X.y = inf: must be a finite number > 0"),
        (-math.inf, True, "", "X.y = -inf: must be a finite number >= 0"),
        (-1e-9, True, "kg", "X.y = -1e-09: must be a finite number >= 0 kg"),
        ("1.0", False, "", "X.y = '1.0': must be a finite number > 0"),
        (None, True, "", "X.y = None: must be a finite number >= 0"),
    ],
)
def test_the_message_names_the_field_the_value_and_what_is_allowed(
    value: object, allow_zero: bool, unit: str, message: str
) -> None:
    with pytest.raises(ValueError) as exc:
        finite_positive("X.y", value, allow_zero=allow_zero, unit=unit)
    assert str(exc.value) == message


def test_zero_passes_only_when_allowed() -> None:
    assert finite_positive("X.y", 0.0, allow_zero=True) == 0.0
    with pytest.raises(ValueError):
        finite_positive("X.y", 0.0)


def _sim(dt: float) -> object:
    return simulate(make_controller("hsm", P, 1e-3), SCENARIO_1, dt=dt, duration=0.01)


#: Each user of the check, given a bad value, and the whole message it must raise.
CASES: list[tuple[Callable[[], object], str]] = [
    (lambda: CartPoleParams(m_c=0.0), "CartPoleParams.m_c = 0.0: must be a finite number > 0 kg"),
    (lambda: CartPoleParams(g=math.nan),
     "CartPoleParams.g = nan: must be a finite number > 0 m/s²"),
    (lambda: TanhGains(R=-1.0), "TanhGains.R = -1.0: must be a finite number > 0"),
    (lambda: TanhTD(TanhGains(), 0.0), "TanhTD.dt = 0.0: must be a finite number > 0 s"),
    (lambda: TanhDOB(TanhGains(), math.inf), "TanhDOB.dt = inf: must be a finite number > 0 s"),
    (lambda: Surface(alpha=0.0), "Surface.alpha = 0.0: must be a finite number > 0"),
    (lambda: Surface(alpha=1.0, lam=-1.0), "Surface.lam = -1.0: must be a finite number >= 0"),
    (lambda: ExponentialReaching(rho=1.0, w=-0.5),
     "ExponentialReaching.w = -0.5: must be a finite number >= 0"),
    (lambda: DoublePowerReaching(0.0, 1.0, 0.5, 1.5),
     "DoublePowerReaching.k1 = 0.0: must be a finite number > 0"),
    (lambda: make_controller("hsm", P, -1e-3), "HSM.dt = -0.001: must be a finite number > 0 s"),
    (lambda: HSMParams(denom_min=0.0),
     "HSMParams.denom_min = 0.0: must be a finite number > 0 1/kg"),
    (lambda: DOSHFTSMParams(denom_min=math.inf),
     "DOSHFTSMParams.denom_min = inf: must be a finite number > 0 1/kg"),
    (lambda: HierarchicalSMC("HSM", Surface(1.0), Surface(1.0), -1.0, 1.0,
                             ExponentialReaching(1.0, 1.0), None, -0.1, P, 1e-3),
     "HSM.denom_min = -0.1: must be a finite number > 0 1/kg"),
    (lambda: LQRParams(r=0.0), "LQRParams.r = 0.0: must be a finite number > 0"),
    (lambda: LQRParams(q=(1.0, -1.0, 1.0, 1.0)),
     "LQRParams.q[1] = -1.0: must be a finite number >= 0"),
    (lambda: _sim(-1.0), "dt = -1.0: must be a finite number > 0 s"),
]


@pytest.mark.parametrize(("build", "message"), CASES, ids=[m.split(" =")[0] for _, m in CASES])
def test_every_parameter_uses_the_one_check(build: Callable[[], object], message: str) -> None:
    with pytest.raises(ValueError) as exc:
        build()
    assert str(exc.value) == message


def test_lqr_q_still_needs_four_weights() -> None:
    with pytest.raises(ValueError, match="need four finite weights >= 0"):
        LQRParams(q=(1.0, 1.0, 1.0))  # type: ignore[arg-type]


def test_no_other_module_of_controller_writes_the_message_itself() -> None:
    writers = [p.name for p in sorted(CONTROLLER.glob("*.py"))
               if "must be a finite number" in p.read_text(encoding="utf-8")]
    assert writers == ["checks.py"]
