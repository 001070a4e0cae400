"""What the CANopen master (hal.canopen) and the simulated drives (firmware_sim.canopen) share: the
EDS files, the node ids, the objects and bits of CiA 301 / CiA 402 this arm uses, the EMCY codes of
its faults, and the gripper's units. docs/can.md is the prose of this module.

Axes: one CiA 402 servo drive per MK2 joint (node ids 1-5), in interpolated position mode (its
buffer holds the future: a host stall does not reach the arm) or, on drives without it, cyclic
synchronous position mode, positions in the link-side encoder counts of the robot profile (the same counts as the serial
protocol). Gripper: node 6, a CiA 402 drive for the two fingers in profile position mode, its
positions the finger opening in micrometres.
"""

from __future__ import annotations

from importlib import resources

AXIS_EDS = "mk2_axis.eds"
GRIPPER_EDS = "gripper.eds"
AXIS_NODE_IDS = (1, 2, 3, 4, 5)
GRIPPER_NODE_ID = 6
DEVICE_TYPE_402_SERVO = 0x00020192  # 0x1000: profile 402 (0x0192), servo drive (0x02 in bits 16-23)


def eds_path(name: str) -> str:
    """The path of a shipped EDS file (mk2spec/eds/)."""
    return str(resources.files("mk2spec") / "eds" / name)


def frame_bits(data_bytes: int) -> int:
    """A classic CAN frame with an 11-bit id on the wire, worst case: 44 bits of frame, 8 per data
    byte, the stuff bits of the 34 + 8n stuffed bits (at most one in four after the first) and the
    3-bit intermission."""
    return 44 + 8 * data_bytes + (34 + 8 * data_bytes - 1) // 4 + 3


# --- objects --------------------------------------------------------------------------------------
DEVICE_TYPE = 0x1000
CYCLE_PERIOD_US = 0x1006
HEARTBEAT_PRODUCER_MS = 0x1017
SYNC_COUNTER_OVERFLOW = 0x1019
SYNC_WATCHDOG_PERIODS = 0x2000  # manufacturer: SYNC periods without SYNC or target before a quick stop
FINGER_STROKE_UM = 0x2001  # gripper, manufacturer: the fully open finger opening
SAMPLE_SYNC_COUNTER = 0x2002  # axes, manufacturer: the counter of the SYNC the TPDO's position was sampled at
IP_FILL_RECORDS = 0x2003  # axes, manufacturer: records the interpolation buffer holds beyond now (TPDO)
IP_RECORD_SYNC = 0x2004  # axes, manufacturer: the counter of the SYNC tick a data record belongs to (RPDO)
ERROR_CODE = 0x603F
CONTROLWORD = 0x6040
STATUSWORD = 0x6041
MODES_OF_OPERATION = 0x6060
MODES_DISPLAY = 0x6061
POSITION_ACTUAL = 0x6064
TARGET_POSITION = 0x607A
SOFTWARE_POSITION_LIMIT = 0x607D
IP_SUBMODE = 0x60C0  # interpolation sub-mode select
HALT_OPTION = 0x605D  # halt option code: what controlword bit 8 does
IP_DATA_RECORD = 0x60C1  # interpolation data record: sub 1, the target position (counts)
IP_TIME_PERIOD = 0x60C2  # interpolation time period: sub 1 value, sub 2 index (value x 10^index s)
IP_DATA_CONFIG = 0x60C4  # interpolation data configuration (subs below)
IP_CONFIG_MAX_SIZE, IP_CONFIG_ACTUAL_SIZE, IP_CONFIG_ORGANISATION = 1, 2, 3
IP_CONFIG_POSITION, IP_CONFIG_RECORD_SIZE, IP_CONFIG_CLEAR = 4, 5, 6
SUPPORTED_DRIVE_MODES = 0x6502
MODE_PROFILE_POSITION = 1
MODE_IP = 7
MODE_CSP = 8
SUPPORTS_PP, SUPPORTS_IP, SUPPORTS_CSP = 1 << 0, 1 << 6, 1 << 7  # bits of 0x6502
# Sub-mode (manufacturer, negative): Catmull-Rom through the records, exact on quadratic pieces.
IP_SUBMODE_CATMULL_ROM = -1
# 0x605D, manufacturer-specific (negative): in interpolated position mode, brake along the buffer's
# own path at the arm's bound, to rest, and hold while bit 8 stays set (mk2spec.row_buffer's halt);
# statusword bit 10 (target reached) once at rest. The operator's stop on a drive holding the future.
HALT_ON_PATH = -1
IP_ORGANISATION_RING = 1  # records written at their tick's place (0x2004), the future replaced from there
SYNC_COUNTER_MAX = 240  # 0x1019: the counter counts 1..240
# A record's tick is read from its SYNC counter within [now - behind, now - behind + 240): records
# may lie up to IP_AHEAD_TICKS ahead (0.8 s at 250 Hz), the sink's span (hal.canopen) less.
IP_BEHIND_TICKS = 40
IP_AHEAD_TICKS = SYNC_COUNTER_MAX - IP_BEHIND_TICKS

# --- controlword (CiA 402) -------------------------------------------------------------------------
CW_DISABLE_VOLTAGE = 0x0000
CW_QUICK_STOP = 0x0002
CW_SHUTDOWN = 0x0006
CW_SWITCH_ON = 0x0007
CW_ENABLE_OPERATION = 0x000F
CW_FAULT_RESET = 0x0080
CW_ENABLE_IP = 0x0010  # interpolated position: 1 = follow the buffer (0: hold)
CW_HALT = 0x0100  # bit 8: halt. Interpolated position (0x605D = HALT_ON_PATH): brake along the buffer
CW_NEW_SET_POINT = 0x0010  # profile position: a rising edge takes the new target
CW_CHANGE_IMMEDIATELY = 0x0020  # profile position: the new target replaces the running one

# --- statusword (CiA 402) --------------------------------------------------------------------------
SW_READY_TO_SWITCH_ON = 0x0001
SW_SWITCHED_ON = 0x0002
SW_OPERATION_ENABLED = 0x0004
SW_FAULT = 0x0008
SW_VOLTAGE_ENABLED = 0x0010
SW_QUICK_STOP = 0x0020  # 0: a quick stop is active
SW_SWITCH_ON_DISABLED = 0x0040
SW_WARNING = 0x0080
SW_REMOTE = 0x0200
SW_TARGET_REACHED = 0x0400
SW_INTERNAL_LIMIT = 0x0800
SW_SET_POINT_ACK = 0x1000  # profile position: the new target was taken
SW_TARGET_IGNORED = 0x1000  # cyclic synchronous position: 1 = the drive follows the targets
SW_IP_ACTIVE = 0x1000  # interpolated position: 1 = following the buffer
SW_FOLLOWING_ERROR = 0x2000

# The states' statusword patterns: (mask, value), as CiA 402 (and canopen's State402) define them.
STATE_PATTERNS = {
    "NOT READY TO SWITCH ON": (0x4F, 0x00),
    "SWITCH ON DISABLED": (0x4F, 0x40),
    "READY TO SWITCH ON": (0x6F, 0x21),
    "SWITCHED ON": (0x6F, 0x23),
    "OPERATION ENABLED": (0x6F, 0x27),
    "QUICK STOP ACTIVE": (0x6F, 0x07),
    "FAULT REACTION ACTIVE": (0x4F, 0x0F),
    "FAULT": (0x4F, 0x08),
}


def state_of(statusword: int) -> str:
    for name, (mask, value) in STATE_PATTERNS.items():
        if statusword & mask == value:
            return name
    return "UNKNOWN"


# --- EMCY error codes (CiA 301 / CiA 402) ------------------------------------------------------------
EMCY_NO_ERROR = 0x0000
EMCY_OVER_CURRENT = 0x2310  # continuous over-current: the injected drive fault
EMCY_GRIPPER = 0x5000  # device hardware: the gripper's injected fault
EMCY_HEARTBEAT = 0x8130  # life guard or heartbeat error
EMCY_BUS_OFF_RECOVERED = 0x8140
EMCY_RPDO_TIMEOUT = 0x8250  # no SYNC or no target for the watchdog's periods: the drive quick-stopped
EMCY_STOPPED_BY_ARM = 0xFF00  # manufacturer: another axis faulted, this one stopped with the arm
EMCY_IP_UNDERRUN = 0xFF10  # manufacturer: the interpolation buffer ran dry while moving

EMCY_NAMES = {
    EMCY_OVER_CURRENT: "continuous over-current",
    EMCY_GRIPPER: "gripper hardware fault",
    EMCY_HEARTBEAT: "heartbeat error",
    EMCY_BUS_OFF_RECOVERED: "recovered from bus off",
    EMCY_RPDO_TIMEOUT: "no SYNC or target within the watchdog (quick stop)",
    EMCY_STOPPED_BY_ARM: "stopped with the arm (another node faulted)",
    EMCY_IP_UNDERRUN: "UNDERRUN: the interpolation buffer ran dry, the arm stopped on its path",
}


def emcy_name(code: int) -> str:
    return EMCY_NAMES.get(code, "unknown error")


# --- the gripper ------------------------------------------------------------------------------------
FINGERS_OPEN_UM = 100_000  # the target of an open
FINGERS_CLOSED_UM = 0  # the target of a close: the fingers stop earlier on an object
OBJECT_WIDTH_UM = 70_000  # where the simulated fingers stop on a fruit (a 35 mm radius)
EMPTY_BELOW_UM = 5_000  # a close that ends below this opening closed on nothing
