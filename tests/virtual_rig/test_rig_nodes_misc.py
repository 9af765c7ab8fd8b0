"""The e-stop button and babbling nodes used directly, the rig's composition, layering."""

from __future__ import annotations

import pytest

from drivers.protocol import EstopReason
from virtual_rig.nodes import BabblingNode, EstopButtonNode
from virtual_rig.probe import LockstepSession


def test_the_babbler_floods_while_started_and_stops_when_told() -> None:
    with LockstepSession("paper") as s:
        s.rig.babbler.configure(0x7F0, burst=2, interval=0.002, dlc=3, fill=0x55)
        s.rig.babbler.start()
        s.run(10)
        s.rig.babbler.stop()
        s.run(10)
        assert s.probe.health.unknown_id == 2 * 5  # at once (t = 0), then at 2, 4, 6, 8 ms
        assert s.rig.babbler.sent == 10


def test_a_stalled_babbler_resumes_instead_of_sending_a_backlog() -> None:
    with LockstepSession("paper") as s:
        s.rig.babbler.start()
        s.rig.babbler.poll(1.0)  # as if 1000 bursts were due
        assert s.rig.babbler.sent <= 4 * 18


def test_node_arguments_are_checked() -> None:
    with pytest.raises(ValueError, match="11-bit"):
        BabblingNode(0x800)
    with pytest.raises(ValueError, match="burst"):
        BabblingNode(burst=0)
    with pytest.raises(ValueError, match="repeat"):
        EstopButtonNode(0.0)


def test_button_release_ends_the_repetition() -> None:
    with LockstepSession("paper") as s:
        s.rig.button.press(EstopReason.OTHER)
        s.run(15)
        s.rig.button.release()
        s.run(30)
        assert s.rig.button.sent == 2 and not s.rig.button.pressed
        assert s.probe.health.stream("ESTOP_BUTTON").good == 2


def test_node_names_are_unique_and_unattached_nodes_say_so() -> None:
    with LockstepSession("paper") as s:
        with pytest.raises(ValueError, match="already has a node named 'babbler'"):
            s.rig.add_node(BabblingNode())
        s.rig.add_node(BabblingNode(name="second"))
        assert "second" in s.rig.nodes
    with pytest.raises(RuntimeError, match="not attached"):
        BabblingNode().start()
