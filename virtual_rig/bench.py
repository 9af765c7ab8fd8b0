"""Timing of the virtual rig, for ``hil bench`` to report (medians, µs).

* :func:`physics_timings`: the plant alone per control period, several situations.
* :func:`rig_timings`: the rig's whole work per period (physics, encoder sample and
  counts, E2E codecs, drive state machine) with the bus transport replaced by a sink.
  Budget: <= 20 µs off the end stops (``rig_period``), CPython 3.11.
* :func:`exchange_timings`: a bare lockstep exchange over an in-process python-can bus
  (``virtual``, or the project's ``inproc``), SYNC → ENCODER → CURRENT_CMD, with where
  the time goes. Target: >= 20 000 cycles/s.

Each figure is the median over batches of the mean time per period or call, timed with
``time.perf_counter_ns``. No test asserts on them (the machine is shared and noisy).
"""

from __future__ import annotations

import math
import statistics
import time

import can

from drivers.frames import FrameTransmitter
from virtual_rig.disturbance import PaperScenario
from virtual_rig.plant import CartPolePlant
from virtual_rig.profiles import load_profile


def _time_case(
    plant: CartPolePlant,
    commands: list[float],
    period: float,
    batches: int,
    with_state: bool,
) -> float:
    per_batch = len(commands)
    samples: list[float] = []
    step = plant.step
    state = plant.state
    for _ in range(batches):
        start = time.perf_counter_ns()
        if with_state:
            for command in commands:
                step(period, command)
                state()
        else:
            for command in commands:
                step(period, command)
        samples.append((time.perf_counter_ns() - start) / per_batch / 1000.0)
    return statistics.median(samples)


def physics_timings(
    *, period: float = 1e-3, periods_per_batch: int = 200, batches: int = 50
) -> dict[str, float]:
    """Median µs of physics work per control period, for several situations.

    Args:
        period: control period, s.
        periods_per_batch: periods timed together (one perf_counter_ns pair per batch).
        batches: number of batches; the median over them is reported.

    Returns:
        ``rig_free``: the ``rig`` profile off the end stops (the budgeted case);
        ``rig_free_with_truth``: the same plus building the ``RigState`` record;
        ``rig_scenario2``: with the paper's scenario 2 disturbance on;
        ``paper``: the ``paper`` profile (ideal actuator, no friction);
        ``rig_in_contact``: pressed against an end stop (locally refined sub-steps);
        ``substeps_per_period``: RK4 sub-steps per period off the stops.
    """
    rig = load_profile("rig")
    paper = load_profile("paper")
    # ±2.35 N at 1.6 Hz with the pole hanging: the cart moves a few cm, far from the stops.
    commands = [0.05 * math.cos(0.01 * k) for k in range(periods_per_batch)]
    warmup = 200

    def free(profile_name: str, scenario: PaperScenario | None = None) -> CartPolePlant:
        plant = CartPolePlant(rig if profile_name == "rig" else paper)
        plant.set_scenario(scenario)
        plant.reset(theta=math.pi - 0.3)
        for command in commands[:warmup]:
            plant.step(period, command)
        return plant

    results: dict[str, float] = {}
    results["rig_free"] = _time_case(free("rig"), commands, period, batches, False)
    results["rig_free_with_truth"] = _time_case(free("rig"), commands, period, batches, True)
    results["rig_scenario2"] = _time_case(
        free("rig", PaperScenario.scenario_2()), commands, period, batches, False
    )
    results["paper"] = _time_case(free("paper"), [50 * c for c in commands], period, batches, False)

    pressed = CartPolePlant(rig)
    pressed.reset(theta=math.pi, x=rig.track.x_max)
    push = [1.0] * periods_per_batch  # 47 N into the +x stop, below the I²t fold-back
    for command in push[:warmup]:
        pressed.step(period, command)
    results["rig_in_contact"] = _time_case(pressed, push, period, max(5, batches // 5), False)
    results["substeps_per_period"] = float(math.ceil(period / rig.integrator.max_substep - 1e-9))
    return results




# -- the rig on the bus ---------------------------------------------------------------------


class _SinkBus(can.BusABC):
    """A bus that takes every frame and delivers none: the rig's work without transport."""

    def __init__(self) -> None:
        super().__init__(channel="sink")
        self.sent = 0

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent += 1

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return None, False


def _host_frames(n: int) -> tuple[list[can.Message], list[can.Message]]:
    """SYNC and CURRENT_CMD frames for n cycles: shutdown, switch on, then enable
    operation with a slow ±0.05 A cosine (the pendulum hangs, the cart moves a few cm)."""
    tx = FrameTransmitter()
    syncs = [tx.sync(k) for k in range(n)]
    cmds = []
    for k in range(n):
        enable = k >= 3
        current = round(50 * math.cos(0.01 * k)) if enable else 0
        cmds.append(tx.current_cmd(enable, False, False, current, switch_on=k >= 2)[0])
    return syncs, cmds


def _median_us(samples: list[int], per: int) -> float:
    return statistics.median(samples) / per / 1000.0


def rig_timings(
    *, periods_per_batch: int = 200, batches: int = 30, warmup: int = 200
) -> dict[str, float]:
    """Median µs of the rig's own work per 1 ms period, bus transport excluded.

    One period = handling one SYNC (physics of the period in two pieces at
    ``command_delay``, truth-free, encoder sample, counts, ENCODER encode) and one
    CURRENT_CMD (E2E check, drive state machine, delayed command). Frames are handed to
    :meth:`VirtualRig.handle` and sent into a sink, so python-can costs nothing here.

    Returns:
        ``rig_period``: ``rig`` profile off the end stops (the budgeted case, <= 20 µs);
        ``rig_period_sync`` / ``rig_period_cmd``: its two halves;
        ``rig_period_paper``: the ``paper`` profile (no delay, ideal actuator);
        ``physics_only``: ``CartPolePlant.step`` for the same period, for reference.
    """
    from virtual_rig.rig import VirtualRig

    n = warmup + periods_per_batch * batches
    syncs, cmds = _host_frames(n)
    results: dict[str, float] = {}
    for name in ("rig", "paper"):
        rig = VirtualRig(_SinkBus(), name, initial=(math.pi - 0.3, 0.0, 0.0, 0.0), own_bus=True)
        handle = rig.handle
        for k in range(warmup):
            handle(syncs[k])
            handle(cmds[k])
        whole: list[int] = []
        sync_part: list[int] = []
        cmd_part: list[int] = []
        clock = time.perf_counter_ns
        for b in range(batches):
            lo = warmup + b * periods_per_batch
            hi = lo + periods_per_batch
            start = clock()
            for k in range(lo, hi):
                handle(syncs[k])
                handle(cmds[k])
            whole.append(clock() - start)
        results[f"rig_period{'' if name == 'rig' else '_paper'}"] = _median_us(
            whole, periods_per_batch
        )
        if name == "rig":
            rig2 = VirtualRig(
                _SinkBus(), name, initial=(math.pi - 0.3, 0.0, 0.0, 0.0), own_bus=True
            )
            for k in range(warmup):
                rig2.handle(syncs[k])
                rig2.handle(cmds[k])
            for b in range(batches):
                lo = warmup + b * periods_per_batch
                s_ns = c_ns = 0
                for k in range(lo, lo + periods_per_batch):
                    t0 = clock()
                    rig2.handle(syncs[k])
                    t1 = clock()
                    rig2.handle(cmds[k])
                    t2 = clock()
                    s_ns += t1 - t0
                    c_ns += t2 - t1
                sync_part.append(s_ns)
                cmd_part.append(c_ns)
            results["rig_period_sync"] = _median_us(sync_part, periods_per_batch)
            results["rig_period_cmd"] = _median_us(cmd_part, periods_per_batch)
            rig2.close()
        rig.close()
    plant = CartPolePlant(load_profile("rig"))
    plant.reset(theta=math.pi - 0.3)
    commands = [0.05 * math.cos(0.01 * k) for k in range(periods_per_batch)]
    results["physics_only"] = _time_case(plant, commands, 1e-3, batches, False)
    return results


def exchange_timings(
    *, cycles: int = 3000, repeats: int = 7, interface: str = "virtual"
) -> dict[str, float]:
    """A bare lockstep exchange over an in-process python-can bus, and where time goes.

    Each cycle: the host sends SYNC, calls ``rig.service()`` (the rig steps the period's
    physics, samples, answers ENCODER), receives and judges ENCODER, sends CURRENT_CMD
    (handled by the rig at its next ``service``; the ``_each_send`` variant calls
    ``service`` after the command as well).

    Args:
        cycles: cycles per timed run.
        repeats: timed runs; the median is reported.
        interface: the python-can interface of both ends: ``virtual`` (python-can's) or
            ``inproc`` (:mod:`drivers.inproc_bus`).

    Returns:
        ``cycles_per_s`` and ``cycle_us`` (median over ``repeats`` runs of ``cycles``),
        ``cycles_per_s_service_each_send``; the per-cycle phases measured in a separate,
        instrumented run: ``host_send_sync_us``, ``rig_service_us`` (everything the rig
        does in the cycle: receiving SYNC and CURRENT_CMD, physics, encoder, sending
        ENCODER), ``host_recv_encoder_us`` (recv and E2E judge), ``host_send_cmd_us``
        (encode and send); and the python-can primitives on this machine:
        ``bus_send_us`` (one ``send`` to one receiver, with its copy of the frame:
        ``virtual``'s deepcopy, ``inproc``'s snapshot),
        ``bus_recv_us`` (``recv(0)`` of a waiting frame), ``bus_recv_empty_us``
        (``recv(0)`` of an empty queue), ``deepcopy_us``; ``bus_only_cycle_us`` and
        ``bus_only_cycles_per_s``: the same frames per cycle (3 sends, 5 ``recv(0)``)
        with no work at either end, i.e. what the bus alone costs;
        ``rig_work_us``: the rig's own part (``rig_timings()['rig_period']``).
    """
    import copy
    import itertools

    from drivers.frames import FrameReceiver
    from virtual_rig.rig import VirtualRig

    channel_ids = itertools.count()

    def setup() -> tuple[can.BusABC, VirtualRig]:
        channel = f"virtual_rig-bench-{id(setup)}-{next(channel_ids)}"
        host = can.Bus(interface=interface, channel=channel, ignore_config=True)
        rig_bus = can.Bus(interface=interface, channel=channel, ignore_config=True)
        rig = VirtualRig(rig_bus, "rig", initial=(math.pi - 0.3, 0.0, 0.0, 0.0), own_bus=True)
        return host, rig

    syncs, cmds = _host_frames(cycles)
    clock = time.perf_counter_ns

    def plain(each_send: bool) -> float:
        host, rig = setup()
        rx = FrameReceiver(["ENCODER", "DRIVE_STATUS", "ESTOP_DRIVE"])
        send, recv, service, receive = host.send, host.recv, rig.service, rx.receive
        try:
            start = clock()
            for k in range(cycles):
                send(syncs[k])
                service()
                msg = recv(0)
                while msg is not None:
                    receive(msg)
                    msg = recv(0)
                send(cmds[k])
                if each_send:
                    service()
            elapsed = clock() - start
        finally:
            host.shutdown()
            rig.close()
        if rx.health.rejected or rx.health.stream("ENCODER").good != cycles:
            raise AssertionError(f"bench exchange lost frames: {rx.health.as_dict()}")
        return elapsed / cycles / 1000.0

    cycle_us = statistics.median(plain(False) for _ in range(repeats))
    each_us = statistics.median(plain(True) for _ in range(repeats))

    host, rig = setup()
    rx = FrameReceiver(["ENCODER", "DRIVE_STATUS", "ESTOP_DRIVE"])
    phase = [0, 0, 0, 0]
    try:
        for k in range(cycles):
            t0 = clock()
            host.send(syncs[k])
            t1 = clock()
            rig.service()
            t2 = clock()
            msg = host.recv(0)
            while msg is not None:
                rx.receive(msg)
                msg = host.recv(0)
            t3 = clock()
            host.send(cmds[k])
            t4 = clock()
            phase[0] += t1 - t0
            phase[1] += t2 - t1
            phase[2] += t3 - t2
            phase[3] += t4 - t3
    finally:
        host.shutdown()
        rig.close()

    # The same frame pattern with no work at either end: what the bus alone costs.
    host, rig = setup()
    rig_bus = rig.bus
    encoder_frame = FrameTransmitter().encoder(0, 0, 0, 0)[0]
    bus_only: list[float] = []
    try:
        for _ in range(repeats):
            start = clock()
            for k in range(cycles):
                host.send(syncs[k])
                msg = rig_bus.recv(0)  # CURRENT_CMD of the last cycle, then SYNC, then empty
                while msg is not None:
                    msg = rig_bus.recv(0)
                rig_bus.send(encoder_frame)
                msg = host.recv(0)  # ENCODER, then empty
                while msg is not None:
                    msg = host.recv(0)
                host.send(cmds[k])
            bus_only.append((clock() - start) / cycles / 1000.0)
    finally:
        host.shutdown()
        rig.close()

    prim = f"virtual_rig-bench-prim-{id(setup)}"
    a = can.Bus(interface=interface, channel=prim, ignore_config=True)
    b = can.Bus(interface=interface, channel=prim, ignore_config=True)
    try:
        msg = syncs[0]
        n = 5000
        start = clock()
        for _ in range(n):
            a.send(msg)
        send_ns = clock() - start
        start = clock()
        for _ in range(n):
            b.recv(0)
        recv_ns = clock() - start
        start = clock()
        for _ in range(n):
            b.recv(0)
        empty_ns = clock() - start
        start = clock()
        for _ in range(n):
            copy.deepcopy(msg)
        copy_ns = clock() - start
    finally:
        a.shutdown()
        b.shutdown()

    return {
        "cycles_per_s": 1e6 / cycle_us,
        "cycle_us": cycle_us,
        "cycles_per_s_service_each_send": 1e6 / each_us,
        "host_send_sync_us": phase[0] / cycles / 1000.0,
        "rig_service_us": phase[1] / cycles / 1000.0,
        "host_recv_encoder_us": phase[2] / cycles / 1000.0,
        "host_send_cmd_us": phase[3] / cycles / 1000.0,
        "bus_only_cycle_us": statistics.median(bus_only),
        "bus_only_cycles_per_s": 1e6 / statistics.median(bus_only),
        "bus_send_us": send_ns / n / 1000.0,
        "bus_recv_us": recv_ns / n / 1000.0,
        "bus_recv_empty_us": empty_ns / n / 1000.0,
        "deepcopy_us": copy_ns / n / 1000.0,
        "rig_work_us": rig_timings(periods_per_batch=200, batches=10)["rig_period"],
    }
