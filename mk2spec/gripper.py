"""The simulated gripper: two fingers that close in `close_s` and open in `open_s`, with grasp
detection (closed on an object vs closed empty) and fault injection.

States and their wire codes (mk2spec.protocol's `gg` field, mk2spec.fieldbus's gripper byte):

    0 open   1 closing   2 holding (closed on an object)   3 empty (closed on nothing)
    4 opening   5 fault

A close from open (or while opening) takes close_s; whether it ends holding or empty is the
object's presence, which the simulation draws: `miss_rate` of the closes miss. An open from any
closed state takes open_s. A command that asks for the state already reached is a no-op. A fault
latches until reset (which leaves the fingers open).
"""

from __future__ import annotations

import random
from dataclasses import dataclass, field

GRIPPER_STATES = ("open", "closing", "holding", "empty", "opening", "fault")
GRIPPER_CODES = {name: code for code, name in enumerate(GRIPPER_STATES)}


@dataclass
class GripperModel:
    close_s: float = 0.25
    open_s: float = 0.15
    miss_rate: float = 0.0
    seed: int = 0
    state: str = "open"
    fault: str | None = None
    changed_s: float | None = None  # when the current state began (model time); None: never changed
    _until_s: float = 0.0
    _miss_next: list[bool] = field(default_factory=list)  # forced outcomes (tests): True = miss
    _rng: random.Random = field(init=False)

    def __post_init__(self) -> None:
        for name in ("close_s", "open_s"):
            value = getattr(self, name)
            if not 0 < value <= 10.0:
                raise ValueError(f"gripper {name}: expected a time in (0, 10] s, got {value!r}")
        if not 0.0 <= self.miss_rate <= 1.0:
            raise ValueError(f"gripper miss_rate: expected a fraction in [0, 1], got {self.miss_rate!r}")
        self._rng = random.Random(self.seed)

    @property
    def code(self) -> int:
        return GRIPPER_CODES[self.state]

    def command(self, close: bool, t_s: float) -> None:
        if self.state == "fault":
            return
        if close and self.state in ("open", "opening"):
            self.state, self._until_s, self.changed_s = "closing", t_s + self.close_s, t_s
        elif not close and self.state in ("closing", "holding", "empty"):
            self.state, self._until_s, self.changed_s = "opening", t_s + self.open_s, t_s

    def advance_to(self, t_s: float) -> None:
        if self.state in ("closing", "opening") and t_s >= self._until_s:
            self.changed_s = self._until_s
            if self.state == "opening":
                self.state = "open"
            else:
                miss = self._miss_next.pop(0) if self._miss_next else self._rng.random() < self.miss_rate
                self.state = "empty" if miss else "holding"

    def inject_fault(self, reason: str = "GRIPPER", t_s: float | None = None) -> None:
        self.state, self.fault = "fault", reason
        self.changed_s = t_s if t_s is not None else self.changed_s

    def miss_next(self, *outcomes: bool) -> None:
        """Force the outcome of the next closes (True: it misses)."""
        self._miss_next.extend(outcomes)

    def reset(self) -> None:
        if self.state == "fault":
            self.state, self.fault = "open", None
