"""How a law estimates its disturbance: ``observer`` of the registry and the config."""

from __future__ import annotations

import pytest

from controller.contract import Measurement
from controller.model import CartPoleParams
from controller.registry import OBSERVERS, make_controller
from controller.scenarios import SCENARIOS
from controller.simulate import simulate

PLANT = CartPoleParams.paper()


def test_off_holds_the_estimate_at_zero_and_changes_only_the_disturbance_term() -> None:
    tanh = make_controller("doshftsm", PLANT, 1e-3, "measured")
    off = make_controller("doshftsm", PLANT, 1e-3, "measured", observer="off")
    r_tanh = simulate(tanh, SCENARIOS["s1"], "sampled", 1e-4, 2.0, 1e-3)
    r_off = simulate(off, SCENARIOS["s1"], "sampled", 1e-4, 2.0, 1e-3)
    assert (r_off.diag["n1_hat"] == 0.0).all() and (r_off.diag["n2_hat"] == 0.0).all()
    assert abs(r_tanh.diag["n1_hat"]).max() > 1e-3  # the observer does estimate
    # the same law: at the first sample (no estimate yet) the commands agree
    assert r_off.u[0] == pytest.approx(r_tanh.u[0])
    assert r_off.u[-1] != pytest.approx(r_tanh.u[-1])


def test_off_is_the_same_as_tanh_for_a_law_without_an_observer() -> None:
    m = Measurement(0.1, 0.05, 0.2, -0.1)
    for name in ("hsm", "hftsm", "lqr"):
        a = make_controller(name, PLANT, 1e-3, "measured")
        b = make_controller(name, PLANT, 1e-3, "measured", observer="off")
        a.reset(m)
        b.reset(m)
        assert a.update(m).u == b.update(m).u


def test_an_unknown_observer_is_refused_with_the_choices() -> None:
    with pytest.raises(ValueError, match="observer 'dob'.*" + ", ".join(OBSERVERS)):
        make_controller("doshftsm", PLANT, 1e-3, "measured", observer="dob")
