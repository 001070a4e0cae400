"""The records of the sim backend's fieldbus (hal.sim.fieldbus <-> firmware_sim.fieldbus): one
setpoint record per tick, one fixed-size state record per physics step.

A setpoint record: SETPOINT_HEAD (the tick's deadline, the step between look-ahead rows, their
number n), then 1 + n rows of 3 DOF little-endian doubles [q, q', q'']: the setpoint valid at the
deadline, then the n that follow it (row j at deadline + j * step), which the controller's buffer
follows if the next record is late."""

from __future__ import annotations

import struct

DOF = 5
SETPOINT_HEAD = struct.Struct("<qqH")  # stamp_ns, step_ns, look-ahead rows (the rows: numpy)
SETPOINT_ROW_BYTES = 3 * DOF * 8
AHEAD_ROWS_MAX = 64  # a record is at most 64 rows of look-ahead (a controller's buffer is finite)
# sent_ns, t_s, q, v, the reference the controller followed at t_s, counts, flags, fault bits,
# the gripper's state (mk2spec.gripper code)
STATE = struct.Struct(f"<qd{3 * DOF}d{DOF}qBBB")
ST_IN_POSITION, ST_MOVING, ST_PROTECTIVE_STOP = 1, 2, 4
FAULT_NAMES = ("WATCHDOG", "HOST_ERROR")  # bit i: FAULT_NAMES[i]; any other fault reads as FAULT


def pack_state(
    sent_ns: int,
    t_s: float,
    q,
    v,
    ref,
    counts,
    in_position: bool,
    moving: bool,
    protective_stop: bool,
    faults,
    gripper: int = 0,
) -> bytes:
    bits = 0
    for name in faults:
        bits |= 1 << FAULT_NAMES.index(name) if name in FAULT_NAMES else 0x80
    flags = (
        (ST_IN_POSITION if in_position else 0)
        | (ST_MOVING if moving else 0)
        | (ST_PROTECTIVE_STOP if protective_stop else 0)
    )
    return STATE.pack(sent_ns, t_s, *q, *v, *ref, *(int(c) for c in counts), flags, bits, gripper)


def unpack_faults(bits: int) -> tuple[str, ...]:
    if not bits:
        return ()
    names = tuple(name for i, name in enumerate(FAULT_NAMES) if bits & (1 << i))
    return names + (("FAULT",) if bits & 0x80 else ())
