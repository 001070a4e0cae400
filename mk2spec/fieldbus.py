"""The records of the sim backend's fieldbus (hal.sim.fieldbus <-> firmware_sim.fieldbus): one
fixed-size setpoint record per tick, one fixed-size state record per physics step."""

from __future__ import annotations

import struct

DOF = 5
SETPOINT = struct.Struct(f"<q{3 * DOF}d")
SETPOINT_STAMP = struct.Struct("<q")  # SETPOINT's head (the HAL packs the vectors with numpy)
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
