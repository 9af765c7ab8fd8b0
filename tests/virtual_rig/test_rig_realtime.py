"""Real time: the rig on its own thread, blocking in recv(timeout), on a virtual bus.

No wall-clock timing is asserted: waits are generous upper bounds for events that must
happen, and the checks are about what happened, not how fast.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator

import can
import pytest

from drivers.protocol import DriveFault, DriveState, EstopReason
from virtual_rig.probe import HostProbe
from virtual_rig.rig import VirtualRig

pytestmark = [pytest.mark.realtime]

WAIT = 5.0  # s: an upper bound, never a timing assertion


@pytest.fixture
def pair(request: pytest.FixtureRequest) -> Iterator[tuple[VirtualRig, HostProbe]]:
    channel = f"test_rig_realtime-{request.node.name}"
    host = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    rig = VirtualRig(
        can.Bus(interface="virtual", channel=channel, ignore_config=True),
        "rig",
        clock="realtime",
        initial=(0.3, 0.0, 0.0, 0.0),
        own_bus=True,
    )
    rig.start()
    try:
        yield rig, HostProbe(host)
    finally:
        rig.close()
        host.shutdown()


def _until(condition: Callable[[], bool], probe: HostProbe) -> bool:
    deadline = time.monotonic() + WAIT
    while time.monotonic() < deadline:
        if condition():
            return True
        msg = probe.bus.recv(0.01)
        if msg is not None:
            probe.on_frame(msg)
    return condition()


def test_every_sync_is_answered_and_time_follows_the_wall(
    pair: tuple[VirtualRig, HostProbe],
) -> None:
    rig, probe = pair
    for _ in range(50):
        probe.sync()
        assert probe.wait_encoder(WAIT) is not None
        time.sleep(0.001)
    assert probe.answered == 50 and probe.sync_mismatch == 0
    assert probe.health.rejected == 0
    assert rig.cycle == 49
    assert rig.truth().t > 0.0  # the pendulum fell while we talked
    assert rig.truth().theta != 0.3


def test_a_dead_host_trips_the_watchdog_without_any_frame(
    pair: tuple[VirtualRig, HostProbe],
) -> None:
    rig, probe = pair
    probe.command()  # shutdown, switch on, enable operation
    probe.command(switch_on=True)
    probe.command(200, enable=True)
    assert _until(lambda: probe.status is not None
                  and probe.status.state == DriveState.OPERATION_ENABLED, probe)  # fmt: skip
    # Silence from the host: no SYNC, no command. The drive's own timer must trip.
    assert _until(lambda: bool(rig.drive.faults & DriveFault.WATCHDOG), probe)
    assert _until(lambda: probe.status is not None and probe.status.state == DriveState.FAULT,
                  probe)  # fmt: skip
    assert rig.plant.actuator.command == 0.0
    assert _until(lambda: probe.drive_estops == 1, probe)


def test_the_button_pressed_from_another_thread_stops_the_drive(
    pair: tuple[VirtualRig, HostProbe],
) -> None:
    rig, probe = pair
    probe.command()  # shutdown, switch on, enable operation
    probe.command(switch_on=True)
    probe.command(100, enable=True)
    assert _until(lambda: rig.drive.state == DriveState.OPERATION_ENABLED, probe)
    rig.button.press(reason=EstopReason.OPERATOR)
    assert _until(lambda: rig.drive.state == DriveState.FAULT, probe)
    assert rig.drive.faults & DriveFault.ESTOP
    assert _until(lambda: probe.health.stream("ESTOP_BUTTON").good >= 2, probe)  # repeats
    rig.button.release()


def test_the_thread_owns_the_rig_while_it_runs(pair: tuple[VirtualRig, HostProbe]) -> None:
    rig, _ = pair
    assert rig.running
    with pytest.raises(RuntimeError, match="own thread"):
        rig.service()
    with pytest.raises(RuntimeError, match="already running"):
        rig.start()
    rig.stop()
    assert not rig.running
    rig.stop()  # idempotent
    rig.service()  # the caller may drive it again


def test_commands_act_on_arrival_in_real_time(pair: tuple[VirtualRig, HostProbe]) -> None:
    rig, probe = pair
    probe.command()  # shutdown, switch on, enable operation
    probe.command(switch_on=True)
    probe.command(1000, enable=True)
    assert _until(lambda: rig.plant.actuator.command == 1.0, probe)
    assert _until(lambda: rig.truth().current > 0.5, probe)
