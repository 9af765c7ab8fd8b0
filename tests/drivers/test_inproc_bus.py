"""The ``inproc`` interface against python-can's ``virtual``: each semantic checked on
both (parametrized, so the test proves parity), the copy's mutation safety, a blocking
``recv`` woken by a send, and the whole stack in lockstep, bit-identical on both."""

from __future__ import annotations

import itertools
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import asdict
from typing import Any

import can
import pytest

from drivers.inproc_bus import INTERFACE, InprocBus

INTERFACES = ["virtual", INTERFACE]

_channels = itertools.count()


@pytest.fixture(params=INTERFACES)
def interface(request: pytest.FixtureRequest) -> str:
    return str(request.param)


@pytest.fixture
def open_bus(interface: str) -> Iterator[Callable[..., can.BusABC]]:
    """Opens buses of this interface on one private channel (or another, by keyword);
    shuts every one down afterwards."""
    channel = f"test-inproc-{next(_channels)}"
    opened: list[can.BusABC] = []

    def make(**kwargs: Any) -> can.BusABC:
        kwargs.setdefault("channel", channel)
        bus = can.Bus(interface=interface, ignore_config=True, **kwargs)
        opened.append(bus)
        return bus

    yield make
    for bus in opened:
        bus.shutdown()


def frame(arbitration_id: int = 0x190, data: bytes = b"\x01\x02\x03\x04") -> can.Message:
    return can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False)


def drain(bus: can.BusABC) -> list[can.Message]:
    out = []
    msg = bus.recv(0)
    while msg is not None:
        out.append(msg)
        msg = bus.recv(0)
    return out


def blocked_in_wait(thread: threading.Thread) -> bool:
    """Whether ``thread`` is inside ``threading.Condition.wait`` (a lock wait, where the
    GIL is released): both buses block there, python-can's in ``queue.Queue.get``."""
    assert thread.ident is not None
    f = sys._current_frames().get(thread.ident)
    while f is not None:
        if f.f_code.co_name == "wait" and f.f_code.co_filename.endswith("threading.py"):
            return True
        f = f.f_back
    return False


def wait_until_blocked(thread: threading.Thread) -> None:
    deadline = time.monotonic() + 10.0
    while not blocked_in_wait(thread):
        assert thread.is_alive() and time.monotonic() < deadline
        time.sleep(0.001)


# -- the interface ------------------------------------------------------------------------


def test_the_entry_point_names_this_bus() -> None:
    """``can.Bus`` finds the plugin by its entry point; no other package took the name."""
    assert can.interfaces.BACKENDS[INTERFACE] == ("drivers.inproc_bus", "InprocBus")
    bus = can.Bus(interface=INTERFACE, channel="test-inproc-ep", ignore_config=True)
    try:
        assert isinstance(bus, InprocBus)
        assert bus.protocol is can.CanProtocol.CAN_20
        assert bus.state is can.BusState.ACTIVE
        assert "test-inproc-ep" in str(bus)
    finally:
        bus.shutdown()


def test_a_run_profile_selects_it() -> None:
    from hil.config import load_config

    cfg = load_config("sim", {"bus": {"interface": INTERFACE, "ignore_config": True}})
    assert cfg.bus.interface == INTERFACE
    assert load_config("sim").bus.interface == "virtual"  # the default stays


def test_protocol_is_what_was_asked(interface: str) -> None:
    bus = can.Bus(interface=interface, channel=f"test-inproc-{next(_channels)}",
                  ignore_config=True, protocol=can.CanProtocol.CAN_FD)
    try:
        assert bus.protocol is can.CanProtocol.CAN_FD
    finally:
        bus.shutdown()


def test_refuses_a_negative_queue_size() -> None:
    with pytest.raises(ValueError, match="rx_queue_size"):
        InprocBus("test-inproc-neg", rx_queue_size=-1)


# -- semantics, on both interfaces --------------------------------------------------------


def test_buses_on_a_channel_see_each_others_frames_not_their_own(
        open_bus: Callable[..., can.BusABC]) -> None:
    a, b, c = open_bus(), open_bus(), open_bus()
    other = open_bus(channel=f"test-inproc-other-{next(_channels)}")
    a.send(frame(0x080, b"\x07"))
    for bus in (b, c):
        got = drain(bus)
        assert [(m.arbitration_id, bytes(m.data), m.is_rx, m.is_extended_id, m.dlc)
                for m in got] == [(0x080, b"\x07", True, False, 1)]
    assert drain(a) == [] and drain(other) == []


def test_own_messages_on_request(open_bus: Callable[..., can.BusABC]) -> None:
    a, b = open_bus(receive_own_messages=True), open_bus()
    a.send(frame())
    own, theirs = drain(a), drain(b)
    assert len(own) == len(theirs) == 1
    assert own[0].is_rx is False and theirs[0].is_rx is True
    assert own[0] is not theirs[0]


def test_order_is_kept(open_bus: Callable[..., can.BusABC]) -> None:
    a, b = open_bus(), open_bus()
    for k in range(100):
        a.send(frame(data=bytes([k])))
    assert [m.data[0] for m in drain(b)] == list(range(100))


def test_timestamp_is_set_at_send_and_channel_is_set(open_bus: Callable[..., can.BusABC]
                                                    ) -> None:
    a, b = open_bus(), open_bus()
    keep, kept = open_bus(preserve_timestamps=True), open_bus()
    msg = frame()
    msg.timestamp = 12.5
    before = time.time()
    a.send(msg)
    after = time.time()
    (got,) = drain(b)
    assert before <= got.timestamp <= after
    assert got.channel == b.channel_info.rsplit(" ", 1)[-1]
    drain(kept)
    keep.send(msg)
    assert [m.timestamp for m in drain(kept) if m.arbitration_id == msg.arbitration_id] == [12.5]
    assert msg.timestamp == 12.5 and msg.channel is None  # the sender's message is untouched


def test_every_field_arrives(open_bus: Callable[..., can.BusABC]) -> None:
    a, b = open_bus(), open_bus()
    sent = [
        can.Message(arbitration_id=0x1ABCDEF0, data=b"\xff" * 8, is_extended_id=True),
        can.Message(arbitration_id=0x123, is_remote_frame=True, dlc=4, is_extended_id=False),
        can.Message(is_error_frame=True),
        can.Message(arbitration_id=0x7FF, data=bytes(range(64)), is_fd=True,
                    bitrate_switch=True, error_state_indicator=True, is_extended_id=False),
    ]
    for m in sent:
        a.send(m)
    got = drain(b)
    assert len(got) == len(sent)
    for s, g in zip(sent, got, strict=True):
        assert g.equals(s, timestamp_delta=None, check_channel=False, check_direction=False)
        assert type(g) is can.Message and type(g.data) is bytearray


def test_recv_zero_polls_and_a_timeout_expires(open_bus: Callable[..., can.BusABC]) -> None:
    a, b = open_bus(), open_bus()
    t0 = time.monotonic()
    assert b.recv(0) is None
    assert b.recv(0.05) is None
    assert time.monotonic() - t0 >= 0.045
    a.send(frame())
    assert b.recv(0) is not None


def test_filters_work(open_bus: Callable[..., can.BusABC]) -> None:
    a = open_bus()
    b = open_bus(can_filters=[{"can_id": 0x190, "can_mask": 0x7FF, "extended": False}])
    for arbitration_id in (0x080, 0x190, 0x210, 0x190):
        a.send(frame(arbitration_id))
    # recv(0) looks at one queued frame: None for one the filters refuse
    got = [b.recv(0) for _ in range(5)]
    assert [None if m is None else m.arbitration_id for m in got] == [None, 0x190, None, 0x190,
                                                                      None]
    b.set_filters([{"can_id": 0x200, "can_mask": 0x700}])
    a.send(frame(0x190))
    a.send(frame(0x210))
    msg = b.recv(1.0)  # with time left, the refused 0x190 is skipped inside the call
    assert msg is not None and msg.arbitration_id == 0x210
    assert b.recv(0) is None


def test_shutdown_leaves_the_channel_and_is_idempotent(
        interface: str, open_bus: Callable[..., can.BusABC]) -> None:
    a, b = open_bus(), open_bus()
    channel = a.channel_info.rsplit(" ", 1)[-1]
    cls = type(a)
    assert channel in [c["channel"] for c in cls._detect_available_configs()]
    assert all(c["interface"] == interface for c in cls._detect_available_configs())
    b.shutdown()
    b.shutdown()
    a.send(frame())  # nobody left to receive: not an error
    with pytest.raises(can.CanOperationError):
        b.send(frame())
    with pytest.raises(can.CanOperationError):
        b.recv(0)
    a.shutdown()
    assert channel not in [c["channel"] for c in cls._detect_available_configs()]
    with pytest.raises(can.CanOperationError):
        a.send(frame())
    late = open_bus(channel=channel)
    assert drain(late) == []  # nothing of the old channel's traffic is left over


def test_a_bounded_queue_refuses_a_frame_when_full(open_bus: Callable[..., can.BusABC]
                                                   ) -> None:
    a, small, big = open_bus(), open_bus(rx_queue_size=2), open_bus()
    a.send(frame(data=b"\x00"))
    a.send(frame(data=b"\x01"))
    with pytest.raises(can.CanOperationError, match="one or more recipients"):
        a.send(frame(data=b"\x02"), timeout=0)
    assert [m.data[0] for m in drain(small)] == [0, 1]
    assert [m.data[0] for m in drain(big)] == [0, 1, 2]  # the others got it


@pytest.mark.realtime
def test_a_sender_waits_for_room(open_bus: Callable[..., can.BusABC]) -> None:
    a, small = open_bus(), open_bus(rx_queue_size=1)
    a.send(frame(data=b"\x00"))
    errors: list[BaseException] = []

    def send() -> None:
        try:
            a.send(frame(data=b"\x01"), timeout=10.0)
        except BaseException as exc:  # reported below, in the test's thread
            errors.append(exc)

    t = threading.Thread(target=send)
    t.start()
    wait_until_blocked(t)
    got = small.recv(0)
    t.join(10.0)
    assert not t.is_alive() and not errors
    assert got is not None and got.data[0] == 0
    msg = small.recv(1.0)
    assert msg is not None and msg.data[0] == 1


def test_send_from_several_threads(open_bus: Callable[..., can.BusABC]) -> None:
    senders = [open_bus() for _ in range(2)]
    rx = open_bus()
    per_thread = 500
    start = threading.Barrier(4)

    def run(bus: can.BusABC, tid: int) -> None:
        start.wait()
        for k in range(per_thread):
            bus.send(frame(0x100 + tid, k.to_bytes(2, "little")))

    threads = [threading.Thread(target=run, args=(senders[i % 2], i)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30.0)
    got = drain(rx)
    assert len(got) == 4 * per_thread
    for tid in range(4):
        seq = [int.from_bytes(m.data, "little") for m in got if m.arbitration_id == 0x100 + tid]
        assert seq == list(range(per_thread))


# -- the copy ----------------------------------------------------------------------------


def test_a_receiver_never_sees_a_later_change_to_the_sent_message(
        open_bus: Callable[..., can.BusABC]) -> None:
    a, b = open_bus(), open_bus()
    msg = frame(0x190, b"\x01\x02\x03\x04")
    a.send(msg)
    msg.data[0] = 0xEE
    msg.arbitration_id = 0x210
    msg.dlc = 1
    msg.data = bytearray(b"\x09")
    a.send(msg)
    first, second = drain(b)
    assert (first.arbitration_id, bytes(first.data), first.dlc) == (0x190, b"\x01\x02\x03\x04", 4)
    assert (second.arbitration_id, bytes(second.data), second.dlc) == (0x210, b"\x09", 1)
    assert first.data is not msg.data and second.data is not msg.data


def test_receivers_do_not_share_a_frame(open_bus: Callable[..., can.BusABC]) -> None:
    a, b, c = open_bus(), open_bus(), open_bus()
    a.send(frame())
    (mb,), (mc,) = drain(b), drain(c)
    mb.data[0] = 0xEE
    assert mc.data[0] == 0x01 and mb is not mc


@pytest.mark.realtime
def test_a_periodic_task_that_modifies_its_message(open_bus: Callable[..., can.BusABC]) -> None:
    """python-can's periodic task changes one message before each send: every frame
    received must carry the bytes of its own send, however late it is read."""
    a, b = open_bus(), open_bus()
    msg = frame(0x080, b"\x00")
    n = 20

    def bump(m: can.Message) -> None:
        m.data[0] = (m.data[0] + 1) & 0xFF

    task = a.send_periodic(msg, 0.001, modifier_callback=bump)
    got: list[int] = []
    try:
        deadline = time.monotonic() + 20.0
        while len(got) < n and time.monotonic() < deadline:
            m = b.recv(1.0)
            if m is not None:
                got.append(m.data[0])
    finally:
        task.stop()
    assert got[:n] == list(range(got[0], got[0] + n))


# -- blocking --------------------------------------------------------------------------------


@pytest.mark.realtime
@pytest.mark.parametrize("timeout", [30.0, None])
def test_a_blocked_recv_is_woken_by_a_send(open_bus: Callable[..., can.BusABC],
                                           timeout: float | None) -> None:
    a, b = open_bus(), open_bus()
    got: list[can.Message | None] = []
    # a daemon: a lost wake-up fails the test instead of hanging it
    t = threading.Thread(target=lambda: got.append(b.recv(timeout)), daemon=True)
    t.start()
    wait_until_blocked(t)
    t0 = time.monotonic()
    a.send(frame(0x190))
    t.join(30.0)
    assert not t.is_alive()
    assert time.monotonic() - t0 < 10.0  # woken, not timed out
    assert len(got) == 1 and got[0] is not None and got[0].arbitration_id == 0x190


@pytest.mark.realtime
def test_a_waiting_recv_sleeps(open_bus: Callable[..., can.BusABC]) -> None:
    """A thread in ``recv(timeout)`` uses (nearly) no CPU: it waits on a lock, with the
    GIL released, so it does not starve a sender (which goes on sending meanwhile)."""
    a, b = open_bus(), open_bus(can_filters=[{"can_id": 0x7FF, "can_mask": 0x7FF}])
    cpu: list[float] = []

    def wait() -> None:
        t0 = time.thread_time()
        b.recv(0.3)  # filtered out: nothing it takes ever comes
        cpu.append(time.thread_time() - t0)

    t = threading.Thread(target=wait)
    t.start()
    sent = 0
    while t.is_alive():
        a.send(frame(0x190))
        sent += 1
        if sent % 100 == 0:
            time.sleep(0.001)
    assert sent > 0
    # the filter re-enters the wait at every frame sent; a spinning wait would use 0.3 s
    assert cpu[0] < 0.15


# -- the whole stack ---------------------------------------------------------------------


def lockstep_run(interface: str) -> tuple[list[tuple[Any, ...]], Any, dict[str, Any]]:
    """A 1 s lockstep run of the ``sim`` profile on ``interface``; returns every frame on
    the bus as a third bus on the channel saw it, the rig's truth and the statistics
    that do not depend on wall time."""
    from hil import app
    from hil.config import load_config

    channel = f"test-inproc-stack-{next(_channels)}"
    session = app.build(load_config("sim", {
        "run": {"clock": "lockstep", "duration": 1.0},
        "bus": {"interface": interface, "channel": channel, "ignore_config": True},
        "log": {"enabled": False},
    }))
    listener = can.Bus(interface=interface, channel=channel, ignore_config=True)
    try:
        assert session.rig is not None
        stats = app.run(session)
        truth = session.rig.truth()
        frames = [(m.arbitration_id, m.is_extended_id, m.dlc, bytes(m.data))
                  for m in drain(listener)]
    finally:
        listener.shutdown()
        session.close()
    wall = {"duration_s", "period_mean_us", "period_std_us", "cycles_per_s"}
    kept = {k: v for k, v in asdict(stats).items()
            if k not in wall and not k.endswith(("_p50_us", "_p99_us", "_max_us"))}
    return frames, truth, kept


def test_the_whole_stack_in_lockstep_is_bit_identical_on_both() -> None:
    frames_v, truth_v, stats_v = lockstep_run("virtual")
    frames_i, truth_i, stats_i = lockstep_run(INTERFACE)
    assert stats_v["cycles"] >= 1000 and stats_v["trip"] == ""
    assert len(frames_v) > 3 * stats_v["cycles"]
    assert frames_i == frames_v  # every SYNC, ENCODER, CURRENT_CMD, DRIVE_STATUS
    assert truth_i == truth_v
    assert stats_i == stats_v
