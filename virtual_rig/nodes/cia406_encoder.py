"""The CiA 406 encoder node: the pendulum's angle encoder as a CANopen slave.

Its dictionary is ``virtual_rig/eds/pendulum-encoder.eds``; NMT, SDO and heartbeat are
``canopen_node.py``'s. On every SYNC in OPERATIONAL it samples the plant's true angle at
the SYNC's rig time through the rig protocol encoder's own sensor model
(:meth:`~virtual_rig.nodes.encoder.EncoderNode.counts`: the profile's noise, sign,
offset and quantisation; composed here, not copied) and sends TPDO1, the position value
0x6004 as CiA 406 has it for a single-turn encoder: the count modulo one revolution,
``0 .. 0x6001 - 1`` (0x6001 = ``[sensors] counts_per_rev``). The host unwraps.

A sample the sensor model marks as an angle error (a diverged, non-finite plant) sends
position value 0 and, once until a good sample returns, EMCY 0x7305 (position sensor;
EMCY 0x0000 when it does).
"""

from __future__ import annotations

from pathlib import Path

from drivers.cia402_map import ENCODER_NODE_ID, EmcyCode, NmtState
from drivers.protocol import EncoderStatus
from virtual_rig.nodes.canopen_node import CanopenNode, bundled_eds, pdo_maps, transmit_sync
from virtual_rig.nodes.encoder import EncoderNode, Sampler
from virtual_rig.profiles.schema import SensorParams

_ANGLE_ERROR = int(EncoderStatus.ANGLE_ERROR)


class Cia406EncoderNode(CanopenNode):
    """The pendulum's CiA 406 encoder (module docstring).

    Args:
        sensors: the profile's sensor model.
        sample: returns the plant's true (θ, x_c) at the present rig time.
        seed: seed of the sensor noise.
        node_id: CANopen node ID.
        eds: the dictionary (default: the shipped ``pendulum-encoder.eds``).

    Attributes:
        samples: TPDO1 frames sent.
        sensor_error: the last sample was an angle error.
    """

    name = "encoder"

    def __init__(self, sensors: SensorParams, sample: Sampler, *, seed: int = 0,
                 node_id: int = ENCODER_NODE_ID, eds: str | Path | None = None) -> None:
        super().__init__(node_id, eds or bundled_eds("pendulum-encoder.eds"))
        # the rig protocol encoder's sensor model, never attached to the bus
        self.sensor = EncoderNode(sensors, sample, seed=seed)
        self._sample = sample
        self._cpr = sensors.counts_per_rev
        self.commission(0x6001, 0, self._cpr)
        self.samples = 0
        self.sensor_error = False
        self._position = 0
        self.node.add_read_callback(self._on_read)  # type: ignore[no-untyped-call]

    def on_sync(self, t: float) -> None:
        """Sample now and send TPDO1 (if mapped and synchronous)."""
        theta, x = self._sample()
        status, angle, _ = self.sensor.counts(theta, x)
        error = bool(status & _ANGLE_ERROR)
        self._position = 0 if error else angle % self._cpr
        if error != self.sensor_error:
            self.sensor_error = error
            if self.nmt_state is NmtState.OPERATIONAL:
                code = EmcyCode.POSITION_SENSOR if error else EmcyCode.NO_ERROR
                self.node.emcy.send(int(code), 0x01 if error else 0x00)
        if transmit_sync(pdo_maps(self.node.tpdo).get(1), self._value_now):
            self.samples += 1

    def _value_now(self, index: int, subindex: int) -> int | None:
        """0x6004, the last sample; 0x1001, generic error while the sample is bad."""
        if index == 0x6004:
            return self._position
        if index == 0x1001:
            return 0x01 if self.sensor_error else 0x00
        return None

    def _on_read(self, index: int, subindex: int, od: object) -> int | None:
        return self._value_now(index, subindex)
