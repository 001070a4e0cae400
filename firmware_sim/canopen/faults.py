"""Fault injection for the simulated CANopen arm: a schedule of faults, each at a time counted from
the arm's first motion (the first target that moves it), so a fault lands mid-move.

Kinds (`KIND[:NODE]@SECONDS[+DURATION]` on the command line):

    heartbeat:N   node N falls silent (no heartbeat, no TPDO, no SDO answer) for DURATION s, then
                  reboots; its drive loses power, so the arm stops
    emcy:N        node N's drive faults (continuous over-current): EMCY 0x2310, FAULT, the arm stops
    reboot:N      node N reboots at once (boot-up message, pre-operational, drive disabled)
    bus-off       the bus passes no frame for DURATION s (a shorted bus, an adapter gone bus-off);
                  the drives see no SYNC and quick-stop on their watchdog
    gripper       the gripper's drive faults: EMCY 0x5000
"""

from __future__ import annotations

import re
from dataclasses import dataclass

KINDS = ("heartbeat", "emcy", "reboot", "bus-off", "gripper")
_SPEC = re.compile(r"\A(?P<kind>[a-z-]+)(?::(?P<node>\d+))?@(?P<at>[0-9.]+)(?:\+(?P<dur>[0-9.]+))?\Z")


@dataclass(frozen=True)
class CanFault:
    kind: str
    at_s: float  # after the first motion
    node: int | None = None
    duration_s: float = 0.5

    @classmethod
    def parse(cls, text: str) -> CanFault:
        """`KIND[:NODE]@SECONDS[+DURATION]`; a ValueError names what is wrong."""
        m = _SPEC.match(text.strip())
        if not m:
            raise ValueError(f"--can-fault {text!r}: expected KIND[:NODE]@SECONDS[+DURATION], e.g. emcy:3@0.4")
        kind = m["kind"]
        if kind not in KINDS:
            raise ValueError(f"--can-fault {text!r}: unknown kind {kind!r} (known: {', '.join(KINDS)})")
        node = int(m["node"]) if m["node"] else None
        if kind in ("heartbeat", "emcy", "reboot") and node is None:
            raise ValueError(f"--can-fault {text!r}: {kind} needs a node id (e.g. {kind}:3@0.4)")
        return cls(kind, float(m["at"]), node, float(m["dur"]) if m["dur"] else 0.5)
