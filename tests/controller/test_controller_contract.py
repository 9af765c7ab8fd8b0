"""The one controller contract: reset/update/report_applied, velocity source, presets."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.contract import Measurement, VelocitySource
from controller.hierarchical import DOSHFTSMParams, HFTSMParams, HSMParams
from controller.lqr import LQRParams
from controller.model import CartPoleParams, NominalModel
from controller.observer import TanhGains
from controller.registry import NAMES, make_controller, preset

P = CartPoleParams.paper()


@pytest.mark.parametrize("name", NAMES)
def test_reset_then_update_is_deterministic_and_repeatable(name: str) -> None:
    ms = [Measurement(0.1 * math.sin(k / 50), 0.02 * k / 100, 0.3, -0.1) for k in range(200)]
    runs = []
    for _ in range(2):
        c = make_controller(name, P, 1e-3, "td")
        c.reset(ms[0])
        runs.append([c.update(m).u for m in ms])
    assert runs[0] == runs[1]
    # and reset really clears the state: a third pass on the same object matches
    c.reset(ms[0])
    assert [c.update(m).u for m in ms] == runs[0]


def test_measured_velocity_source_needs_rates() -> None:
    c = make_controller("doshftsm", P, 1e-3, "measured")
    c.reset(Measurement(0.1, 0.0))
    with pytest.raises(ValueError, match=r"x2 and \.x4"):
        c.update(Measurement(0.1, 0.0))


def test_td_velocity_source_ignores_caller_rates() -> None:
    a = make_controller("hsm", P, 1e-3, "td")
    b = make_controller("hsm", P, 1e-3, "td")
    a.reset(Measurement(0.1, 0.0))
    b.reset(Measurement(0.1, 0.0))
    for k in range(1, 50):
        ua = a.update(Measurement(0.1 + k * 1e-4, 0.0)).u
        ub = b.update(Measurement(0.1 + k * 1e-4, 0.0, 99.0, -99.0)).u
        assert ua == ub


def test_td_rates_are_what_the_law_uses() -> None:
    c = make_controller("doshftsm", P, 1e-3, "td")
    c.reset(Measurement(0.0, 0.0))
    for k in range(1, 2000):
        cmd = c.update(Measurement(0.2 * k * 1e-3, -0.1 * k * 1e-3))
    assert cmd.x2 == pytest.approx(0.2, abs=1e-4)
    assert cmd.x4 == pytest.approx(-0.1, abs=1e-4)


def test_first_update_after_reset_does_not_propagate() -> None:
    c = make_controller("doshftsm", P, 1e-3)
    m = Measurement(0.2, 0.1, 0.0, 0.0)
    c.reset(m)
    first = c.update(m)
    assert first.n1_hat == 0.0 and first.n2_hat == 0.0
    assert c.integrals == (0.0, 0.0)  # type: ignore[attr-defined]
    c.update(m)
    assert c.integrals == pytest.approx((0.2 * 1e-3, 0.1 * 1e-3))  # type: ignore[attr-defined]


def test_report_applied_changes_the_dob_prediction() -> None:
    m0 = Measurement(0.1, 0.0, 0.0, 0.0)
    outs = []
    for applied in (None, 0.0):
        c = make_controller("doshftsm", P, 1e-3)
        c.reset(m0)
        cmd = c.update(m0)
        if applied is not None:
            c.report_applied(applied)
        outs.append(c.update(m0).n1_hat)
    # The rate did not move. Predicting with the commanded u instead of the applied 0
    # moves x̂2 by h·b1·u more, and the innovation pulls n̂ the other way.
    assert cmd.u != 0
    assert outs[0] != outs[1]
    assert math.copysign(1.0, outs[1] - outs[0]) == math.copysign(1.0, cmd.u)


@pytest.mark.parametrize("name", NAMES)
def test_every_controller_has_a_table1_preset_and_builds_by_name(name: str) -> None:
    c = make_controller(name, P, 1e-3)
    assert c.name.lower() == name
    assert type(preset(name)) in (HSMParams, HFTSMParams, DOSHFTSMParams, LQRParams)


def test_table1_values() -> None:
    d = DOSHFTSMParams.table1()
    assert (d.beta1, d.beta2, d.alpha1, d.alpha2) == (0.01, 1.0, 3.5, 0.01)
    assert (d.q1, d.p1, d.q2, d.p2) == (19, 21, 19, 21)
    assert (d.a1, d.a2, d.lam1, d.lam2) == (-1.0, 1.0, 0.001, 0.001)
    assert (d.k1, d.k2, d.c1, d.c2) == (0.8, 1.0, 0.5, 1.5)
    assert (d.observer.m1, d.observer.m2, d.observer.h1, d.observer.h2, d.observer.R) == (
        1.0, 1.0, 5.0, 5.0, 25.0)
    h = HSMParams.table1()
    assert (h.alpha1, h.alpha2, h.rho, h.w, h.a1, h.a2) == (3.5, 1.5, 1.0, 0.8, -1.0, 1.0)
    f = HFTSMParams.table1()
    assert (f.beta1, f.beta2, f.alpha1, f.alpha2, f.rho, f.w) == (0.01, 1.0, 2.7, 0.01, 1.0, 0.8)


@pytest.mark.parametrize("cls", [HSMParams, HFTSMParams, DOSHFTSMParams, LQRParams, TanhGains])
def test_table1_is_the_defaults(cls: type) -> None:
    # Table 1's numbers are written once, as the field defaults; the preset is cls().
    assert cls.table1() == cls()
    assert CartPoleParams.paper() == CartPoleParams()


def test_unknown_names_and_bad_parameters_are_clear() -> None:
    with pytest.raises(ValueError, match="choose one of hsm, hftsm, doshftsm, lqr"):
        make_controller("pid", P, 1e-3)
    with pytest.raises(ValueError, match="velocity source"):
        make_controller("hsm", P, 1e-3, "guess")
    with pytest.raises(ValueError, match="c1"):
        DOSHFTSMParams(c1=1.5)
    with pytest.raises(ValueError, match="c2"):
        DOSHFTSMParams(c2=0.5)
    with pytest.raises(ValueError, match="odd"):
        HFTSMParams(q1=18)
    with pytest.raises(ValueError, match="alpha"):
        HSMParams(alpha1=-1.0)
    with pytest.raises(ValueError, match="dt"):
        make_controller("lqr", P, 0.0)
    with pytest.raises(ValueError, match="denom_min"):
        HSMParams(denom_min=0.0)


def test_velocity_source_enum_values() -> None:
    assert {v.value for v in VelocitySource} == {"td", "measured", "eso"}


def test_lqr_closes_a_stable_loop_on_the_linear_model() -> None:
    c = make_controller("lqr", P, 1e-3)
    A, B = NominalModel(P).linearised()
    K = np.array(c.K)  # type: ignore[attr-defined]
    Acl = np.array(A) - np.outer(np.array(B), K)
    assert np.all(np.linalg.eigvals(Acl).real < 0)


def test_lqr_gain_is_optimal_for_its_weights() -> None:
    """J(K) = x0ᵀ X x0 with X from the closed-loop Lyapunov equation; any perturbation of
    the Riccati gain must cost more."""
    from scipy.linalg import solve_continuous_lyapunov

    params = LQRParams()
    c = make_controller("lqr", P, 1e-3)
    A, B = (np.array(v) for v in NominalModel(P).linearised())
    Q = np.diag(params.q)
    x0 = np.array([-0.5, 0.0, 0.1, 0.0])

    def cost(K: np.ndarray) -> float:
        Acl = A - np.outer(B, K)
        X = solve_continuous_lyapunov(Acl.T, -(Q + params.r * np.outer(K, K)))
        return float(x0 @ X @ x0)

    K = np.array(c.K)  # type: ignore[attr-defined]
    best = cost(K)
    rng = np.random.default_rng(1)
    for _ in range(20):
        assert cost(K * (1 + 0.02 * rng.standard_normal(4))) > best


def test_commands_are_built_with_keywords() -> None:
    # Fifteen fields: a reader checks each against the paper only if each is named.
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parents[2] / "controller"
    calls = [
        (p.name, node)
        for p in sorted(root.glob("*.py"))
        for node in ast.walk(ast.parse(p.read_text(encoding="utf-8")))
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
        and node.func.id in ("Command", "command")
    ]
    assert {name for name, _ in calls} == {"hierarchical.py", "lqr.py"}
    assert [(name, node.lineno) for name, node in calls if node.args] == []


def test_the_fast_command_builder_equals_the_class() -> None:
    from controller.contract import Command, command

    fields = {name: float(i) for i, name in enumerate(Command._fields)}
    fields["singular"] = True  # type: ignore[assignment]
    built = command(**fields)  # type: ignore[arg-type]
    assert built == Command(**fields) and type(built) is Command  # type: ignore[arg-type]
    assert built._asdict() == fields
