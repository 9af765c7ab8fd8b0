"""The shipped EDS files against drivers/cia402_map.py: every object the map names, with
its type, access and PDO mapping, the defaults the map states, and the default PDO
mapping (COB-IDs, transmission types, mapped objects), as ``canopen.import_od`` reads
them - so the dictionary the rig serves and the facts the host uses cannot disagree."""

from __future__ import annotations

import canopen
import pytest
from canopen.objectdictionary import ODVariable

from drivers import cia402_map as m
from virtual_rig.nodes.canopen_node import bundled_eds

DRIVE_OBJECTS = [m.DEVICE_TYPE, m.ERROR_REGISTER, m.CONSUMER_HEARTBEAT,
                 m.PRODUCER_HEARTBEAT, m.IDENTITY_VENDOR, m.IDENTITY_PRODUCT,
                 m.IDENTITY_REVISION, m.IDENTITY_SERIAL, m.ABORT_CONNECTION, m.CONTROLWORD,
                 m.STATUSWORD, m.QUICK_STOP_OPTION, m.MODES_OF_OPERATION, m.MODES_DISPLAY,
                 m.POSITION_ACTUAL, m.TARGET_TORQUE, m.RATED_TORQUE, m.TORQUE_ACTUAL]
ENCODER_OBJECTS = [m.DEVICE_TYPE, m.ERROR_REGISTER, m.PRODUCER_HEARTBEAT,
                   m.IDENTITY_VENDOR, m.IDENTITY_PRODUCT, m.IDENTITY_REVISION,
                   m.IDENTITY_SERIAL, m.MEASURING_UNITS_PER_REV, m.POSITION_VALUE]
DRIVE_DEFAULTS = {
    (0x1000, 0): m.DRIVE_DEVICE_TYPE,
    (0x1016, 1): m.consumer_heartbeat_value(m.HOST_HEARTBEAT_ID, m.DRIVE_CONSUMER_HEARTBEAT_MS),
    (0x1017, 0): m.NODE_HEARTBEAT_MS,
    (0x1018, 1): m.VENDOR_ID, (0x1018, 2): m.DRIVE_PRODUCT_CODE,
    (0x1018, 3): m.REVISION, (0x1018, 4): m.SERIAL,
    (0x6007, 0): m.ABORT_CONNECTION_QUICK_STOP,
    (0x605A, 0): m.QUICK_STOP_RAMP,
    (0x6060, 0): m.MODE_CST, (0x6061, 0): m.MODE_CST,
}
ENCODER_DEFAULTS = {
    (0x1000, 0): m.ENCODER_DEVICE_TYPE,
    (0x1017, 0): m.NODE_HEARTBEAT_MS,
    (0x1018, 1): m.VENDOR_ID, (0x1018, 2): m.ENCODER_PRODUCT_CODE,
    (0x1018, 3): m.REVISION, (0x1018, 4): m.SERIAL,
}
CASES = [
    ("pendulum-drive.eds", m.DRIVE_NODE_ID, DRIVE_OBJECTS, DRIVE_DEFAULTS, m.drive_pdos),
    ("pendulum-encoder.eds", m.ENCODER_NODE_ID, ENCODER_OBJECTS, ENCODER_DEFAULTS,
     m.encoder_pdos),
]
_ACCESS = {"ro": "ro", "rw": "rw", "wo": "wo", "const": "const"}


def variable(od: canopen.ObjectDictionary, index: int, subindex: int) -> ODVariable:
    obj = od[index]
    var = obj if isinstance(obj, ODVariable) else obj[subindex]
    assert isinstance(var, ODVariable)
    return var


@pytest.mark.parametrize(("eds", "node_id", "objects", "defaults", "pdos"), CASES,
                         ids=[c[0] for c in CASES])
def test_every_object_of_the_map_is_in_the_eds_as_the_map_says(
        eds: str, node_id: int, objects: list[m.OdEntry], defaults: dict[tuple[int, int], int],
        pdos: object) -> None:
    od = canopen.import_od(str(bundled_eds(eds)), node_id)
    for entry in objects:
        var = variable(od, entry.index, entry.subindex)
        where = f"{eds} 0x{entry.index:04X}:{entry.subindex}"
        assert var.name == entry.name, where
        assert var.data_type == entry.data_type, where
        assert var.access_type == _ACCESS[entry.access], where
        assert var.pdo_mappable == entry.pdo, where
    for (index, subindex), value in defaults.items():
        assert variable(od, index, subindex).default == value, f"{eds} 0x{index:04X}:{subindex}"


@pytest.mark.parametrize(("eds", "node_id", "objects", "defaults", "pdos"), CASES,
                         ids=[c[0] for c in CASES])
def test_the_default_pdo_mapping_is_the_maps(
        eds: str, node_id: int, objects: list[m.OdEntry], defaults: dict[tuple[int, int], int],
        pdos: object) -> None:
    od = canopen.import_od(str(bundled_eds(eds)), node_id)
    specs = pdos(node_id)  # type: ignore[operator]
    comm_indices = sorted(i for i in od.indices if 0x1400 <= i <= 0x15FF or 0x1800 <= i <= 0x19FF)
    assert comm_indices == sorted(s.comm_index for s in specs)  # no PDO the map lacks
    for spec in specs:
        assert variable(od, spec.comm_index, 1).default == spec.cob_id
        assert variable(od, spec.comm_index, 2).default == spec.transmission_type
        count = variable(od, spec.map_index, 0).default
        mapped = tuple(variable(od, spec.map_index, i).default for i in range(1, count + 1))
        assert mapped == spec.mapping_values
        for entry in spec.entries:
            assert variable(od, entry.index, entry.subindex).pdo_mappable


def test_a_node_id_other_than_the_default_moves_the_cob_ids() -> None:
    od = canopen.import_od(str(bundled_eds("pendulum-drive.eds")), 5)
    assert [variable(od, s.comm_index, 1).default for s in m.drive_pdos(5)] == \
        [0x205, 0x185, 0x285]
