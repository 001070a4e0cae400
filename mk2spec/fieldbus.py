"""The records of the sim backend's fieldbus (hal.sim.fieldbus <-> firmware_sim.fieldbus): setpoint
records each tick, one fixed-size state record per physics step.

A setpoint record: SETPOINT_HEAD (the tick's deadline, the stamp of the first row, the step between
rows, their number n), then n rows of 3 DOF little-endian doubles [q, q', q'']. With a step, the
rows go into the controller's interpolation buffer (mk2spec.row_buffer), replacing what it held
from the first stamp on (hal.row_feed sends only what is new; n = 0: nothing new, the host is
alive). Without one (step 0, n = 1), the row is a setpoint alone, valid at the deadline, which the
controller extrapolates until the next (its watchdog counting). With step HALT_STEP_NS (n = 0),
the host's halt (an operator's stop, a pause): the controller brakes along the rows it holds from
the row stamped first_stamp on, to rest, and holds there (RowBuffer.halt); the host sends it once
and then records with no rows (alive) until its next motion."""

from __future__ import annotations

import struct

DOF = 5
SETPOINT_HEAD = struct.Struct("<qqqH")  # deadline_ns, first_stamp_ns, step_ns, rows (the rows: numpy)
SETPOINT_ROW_BYTES = 3 * DOF * 8
RECORD_ROWS_MAX = 64  # rows in one record; more go in the records after it
HALT_STEP_NS = -1  # a record's step that asks for the halt (no rows)
# sent_ns, t_s, q, v, the reference the controller followed at t_s, counts, flags, fault bits,
# the gripper's state (mk2spec.gripper code)
STATE = struct.Struct(f"<qd{3 * DOF}d{DOF}qBBB")
ST_IN_POSITION, ST_MOVING, ST_PROTECTIVE_STOP = 1, 2, 4
FAULT_NAMES = ("WATCHDOG", "HOST_ERROR", "UNDERRUN")  # bit i: FAULT_NAMES[i]; any other fault reads as FAULT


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
