"""Clearing a FAULT (`pickctl reset`): the hardware recovers first (link re-established,
controller fault cleared, which a moving arm refuses), then a fresh state must show the arm at
rest, and the arm is held where it really is (after a link loss, the last state is stale).

The HAL's `recover` may block for seconds on a serial link; it runs in a helper thread while the
tick keeps ticking without touching the HAL. That is the only other Python thread of the
real-time process besides the link's own readers, and it runs only in FAULT, with the arm at
rest."""

from __future__ import annotations

import threading
from typing import TYPE_CHECKING

from daemon.rt.outcomes import Refusal
from hal import HardwareError, Lifecycle

if TYPE_CHECKING:
    from daemon.rt.controller import RtController


class Reset:
    def __init__(self, ctrl: RtController):
        self._ctrl = ctrl
        self._recovering: threading.Thread | None = None
        self._recover_result: list[bool] = []
        self._reset_request: int | None = None

    @property
    def recovering(self) -> bool:
        return self._recovering is not None

    @property
    def pending(self) -> bool:
        """A reset was asked for and is not answered yet."""
        return self._reset_request is not None

    @property
    def hardware_busy(self) -> bool:
        """The HAL is the recovery helper's until it is back."""
        return self._recovering is not None and self._recovering.is_alive()

    def _answer(self, request_id: int | None, code: Refusal | None, reason: str | None = None) -> None:
        self._ctrl.event("reset", request_id=request_id, ok=code is None, reason=reason, code=code)

    def begin(self, request_id: int) -> None:
        """Clear a FAULT: the hardware recovers first (link re-established, controller fault cleared,
        which a moving arm refuses), then a fresh state must show the arm at rest, and the arm is held
        where it really is (after a link loss, the last state is stale)."""
        ctrl = self._ctrl
        if not ctrl.fault_reason:
            self._answer(request_id, None)
            return
        if ctrl.run is not None:
            self._answer(request_id, Refusal.NOT_AT_REST, "reset refused: the arm is not at rest")
            return
        if self._recovering is not None:
            self._answer(request_id, Refusal.RESET_UNDER_WAY, "reset refused: a reset is under way")
            return
        self._reset_request = request_id
        if ctrl.hal.lifecycle == Lifecycle.ERROR or (ctrl.last_state is not None and ctrl.last_state.faults):
            self._recover_result = []
            self._recovering = threading.Thread(
                target=lambda: self._recover_result.append(ctrl.hal.recover()), name="hal-recover", daemon=True
            )
            self._recovering.start()
        else:
            self._recover_result = [True]

    def finish(self, now_ns: int) -> None:
        ctrl = self._ctrl
        request, self._reset_request = self._reset_request, None
        ok = bool(self._recover_result and self._recover_result[0])
        self._recovering = None
        if not ok:
            reason = (
                "reset refused: the controller did not clear its fault "
                f"({ctrl.hal.error_reason or 'link or controller not ready'})"
            )
            self._answer(request, Refusal.NOT_CLEARED, reason)
            return
        try:
            ctrl.last_state = ctrl.hal.read(now_ns)
        except HardwareError as exc:
            self._answer(request, Refusal.HARDWARE, f"reset refused: {exc}")
            return
        if not ctrl.at_rest:
            self._answer(request, Refusal.NOT_AT_REST, "reset refused: the arm is not at rest")
            return
        ctrl.hold_rad = ctrl.last_state.position_rad.copy()
        ctrl.hal.guard.reset()
        ctrl.faults_seen.clear()
        ctrl.fault_reason = None
        ctrl.hal_seen = ()  # the recovered HAL's state goes out before the reset's answer
        ctrl.report_hal(now_ns)
        self._answer(request, None)
