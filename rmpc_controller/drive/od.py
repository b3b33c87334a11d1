"""The project's own object dictionary of an Elmo Gold-like CiA 402 wheel drive.

It covers exactly what the bridge and the simulated drive use (CiA 301 communication objects,
the CiA 402 objects of profile velocity mode), with the data types and access rights of the
standard. The master uses it for typed SDO access and PDO mapping unless an EDS file is given;
the simulated drive (:mod:`rmpc_controller.sim.drive_sim`) is built on it.

:func:`load_object_dictionary` reads a vendor EDS instead (e.g. Elmo's public Gold EDS) and
repairs its known gaps, so a simulated drive can also be built from such a file.
"""

from __future__ import annotations

from pathlib import Path

import canopen
from canopen import objectdictionary as odm
from canopen.objectdictionary import ODArray, ODRecord, ODVariable

#: Elmo Motion Control's CANopen vendor id (0x1018:1).
ELMO_VENDOR_ID = 0x9A
#: Product code of an Elmo Gold drive (0x1018:2), as in Elmo's Gold EDS.
ELMO_GOLD_PRODUCT_CODE = 0x00030923
#: Device type 0x1000: CiA 402 drive, servo / frequency-converter bits as the Gold reports.
DEVICE_TYPE_CIA402 = 0x00020192
#: CiA 402 0x6502 bit 2: profile velocity mode supported (bits 0..6: pp, vl, pv, tq, -, hm, ip).
SUPPORTED_MODES = 0x0000006D

N_PDO = 4  # RPDO1..4 and TPDO1..4, as in the Gold


def _var(name, index, subindex=0, data_type=odm.UNSIGNED32, access='rw', default=None,
         pdo=False, lo=None, hi=None):
    var = ODVariable(name, index, subindex)
    var.data_type = data_type
    var.access_type = access
    var.default = default
    var.pdo_mappable = pdo
    var.min = lo
    var.max = hi
    return var


def _record(name, index, members, array=False):
    obj = ODArray(name, index) if array else ODRecord(name, index)
    for member in members:
        obj.add_member(member)
    return obj


def build_object_dictionary(node_id: int) -> canopen.ObjectDictionary:
    """Build the project's object dictionary for a drive with the given node id.

    Parameters
    ----------
    node_id : int
        CANopen node id, 1..127 (node-id-relative COB-IDs are resolved with it).

    Returns
    -------
    canopen.ObjectDictionary
        A fresh dictionary (callers may change defaults without affecting others).

    Raises
    ------
    ValueError
        If ``node_id`` is outside 1..127.
    """
    if not isinstance(node_id, int) or not 1 <= node_id <= 127:
        raise ValueError(f'node_id (={node_id!r}) must be in [1...127].')
    od = canopen.ObjectDictionary()
    od.node_id = node_id
    u8, u16, u32 = odm.UNSIGNED8, odm.UNSIGNED16, odm.UNSIGNED32
    i8, i16, i32 = odm.INTEGER8, odm.INTEGER16, odm.INTEGER32
    # -- CiA 301 communication profile
    od.add_object(_var('Device type', 0x1000, data_type=u32, access='ro',
                       default=DEVICE_TYPE_CIA402))
    od.add_object(_var('Error register', 0x1001, data_type=u8, access='ro', default=0))
    od.add_object(_var('Communication cycle period', 0x1006, data_type=u32, default=0))
    od.add_object(_record('Consumer heartbeat time', 0x1016, [
        _var('Number of entries', 0x1016, 0, u8, 'ro', 1),
        _var('Consumer heartbeat time', 0x1016, 1, u32, 'rw', 0),
    ], array=True))
    od.add_object(_var('Producer heartbeat time', 0x1017, data_type=u16, default=0))
    od.add_object(_record('Identity object', 0x1018, [
        _var('Number of entries', 0x1018, 0, u8, 'ro', 4),
        _var('Vendor id', 0x1018, 1, u32, 'ro', ELMO_VENDOR_ID),
        _var('Product code', 0x1018, 2, u32, 'ro', ELMO_GOLD_PRODUCT_CODE),
        _var('Revision number', 0x1018, 3, u32, 'ro', 0x00010000),
        _var('Serial number', 0x1018, 4, u32, 'ro', 0),
    ]))
    for n in range(N_PDO):
        for com, mapping, base, kind in ((0x1400, 0x1600, 0x200, 'RPDO'),
                                         (0x1800, 0x1A00, 0x180, 'TPDO')):
            cob = base + 0x100 * n + node_id
            members = [
                _var('Highest sub-index supported', com + n, 0, u8, 'ro', 5 if kind == 'TPDO'
                     else 2),
                _var('COB-ID', com + n, 1, u32, 'rw', cob | (0 if n == 0 else 0x80000000)),
                _var('Transmission type', com + n, 2, u8, 'rw', 255),
            ]
            if kind == 'TPDO':
                members += [_var('Inhibit time', com + n, 3, u16, 'rw', 0),
                            _var('Event timer', com + n, 5, u16, 'rw', 0)]
            od.add_object(_record(f'{kind}{n + 1} communication parameter', com + n, members))
            entries = [_var('Number of entries', mapping + n, 0, u8, 'rw', 0, lo=0, hi=8)]
            entries += [_var(f'Mapping entry {k}', mapping + n, k, u32, 'rw', 0)
                        for k in range(1, 9)]
            od.add_object(_record(f'{kind}{n + 1} mapping parameter', mapping + n, entries))
    # -- CiA 402 drive profile
    od.add_object(_var('Abort connection option code', 0x6007, data_type=i16, default=1,
                       lo=0, hi=3))
    od.add_object(_var('Error code', 0x603F, data_type=u16, access='ro', default=0, pdo=True))
    od.add_object(_var('Controlword', 0x6040, data_type=u16, access='rw', default=0, pdo=True))
    od.add_object(_var('Statusword', 0x6041, data_type=u16, access='ro', default=0, pdo=True))
    od.add_object(_var('Quick stop option code', 0x605A, data_type=i16, default=2))
    od.add_object(_var('Modes of operation', 0x6060, data_type=i8, default=0, pdo=True))
    od.add_object(_var('Modes of operation display', 0x6061, data_type=i8, access='ro',
                       default=0, pdo=True))
    od.add_object(_var('Position actual value', 0x6064, data_type=i32, access='ro', default=0,
                       pdo=True))
    od.add_object(_var('Velocity actual value', 0x606C, data_type=i32, access='ro', default=0,
                       pdo=True))
    od.add_object(_var('Max torque', 0x6072, data_type=u16, default=1000))
    od.add_object(_var('Torque actual value', 0x6077, data_type=i16, access='ro', default=0,
                       pdo=True))
    od.add_object(_var('Profile acceleration', 0x6083, data_type=u32, default=2_000_000_000,
                       pdo=True))
    od.add_object(_var('Profile deceleration', 0x6084, data_type=u32, default=2_000_000_000,
                       pdo=True))
    od.add_object(_var('Quick stop deceleration', 0x6085, data_type=u32,
                       default=2_000_000_000, pdo=True))
    od.add_object(_var('Target velocity', 0x60FF, data_type=i32, default=0, pdo=True))
    od.add_object(_var('Supported drive modes', 0x6502, data_type=u32, access='ro',
                       default=SUPPORTED_MODES))
    return od


def load_object_dictionary(source: str | Path, node_id: int) -> canopen.ObjectDictionary:
    """Read an EDS/DCF file and repair the gaps known from vendor files.

    Elmo's public Gold EDS leaves sub-index 0 of the PDO mapping objects without a default
    and statusword / mode display / supported modes without one; this seeds them (0 entries,
    0, profile velocity supported) so that a :class:`canopen.LocalNode` built on the result
    can answer every object the bridge uses.

    Parameters
    ----------
    source : str or pathlib.Path
        Path of the EDS or DCF file.
    node_id : int
        Node id used to resolve ``$NODEID`` entries, 1..127.

    Returns
    -------
    canopen.ObjectDictionary
        The repaired dictionary.
    """
    od = canopen.import_od(str(source), node_id)
    for base in (0x1600, 0x1A00):
        for n in range(512):
            obj = od.get(base + n)
            if obj is None:
                continue
            sub0 = obj[0]
            if sub0.default is None:
                sub0.default = 0
            for sub in obj.values():
                if sub.default is None:
                    sub.default = 0
    for index, default in ((0x6041, 0), (0x6061, 0), (0x606C, 0), (0x6502, SUPPORTED_MODES)):
        var = od.get_variable(index)
        if var is not None and var.default is None:
            var.default = default
    return od
