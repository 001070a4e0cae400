"""The simulated MK2 as hardware of its own: the HAL side of a fieldbus made of pipes.

The simulated controller (`python -m firmware_sim.fieldbus`) runs in its own process, on its own
1 kHz clock, like a drive with its own CPU: the physics is no part of the tick's work. Between
the two, three channels, each a kernel object (no lock both sides share):

- setpoints, HAL -> controller: records each tick (`mk2spec.fieldbus.SETPOINT_HEAD` and rows
  [q, q', q'']: the tick's setpoint and the look-ahead that follows it, of which hal.row_feed
  sends only what the controller's interpolation buffer does not hold yet), written without
  blocking;
- states, controller -> HAL: one fixed-size record per physics step (`STATE`); `read` drains the
  pipe and keeps the newest;
- control, both ways (a SOCK_SEQPACKET socket pair, one pickled message per packet): servo on,
  reset (answered), protective stop, the gripper's open and close (not answered: its state is
  in every state record), fault injection.

A controller that sends no state for `reply_timeout_s` (0.3 s) is a lost link (HardwareError), as
on the serial line; a setpoint pipe that stays full is too. The simulated controller shares the
machine's cores (a real one has its own CPU): without real-time privileges, beside CPU hogs, it
was seen starved for just over 0.1 s, so its timeout is the one the serial HIL tests use for it.
"""

from __future__ import annotations

import fcntl
import json
import os
import pickle
import socket
import subprocess
import sys
import time
from collections import deque

import numpy as np

from hal.base import Hardware, HardwareError, JointCommand, JointState
from hal.end_effector import EndEffector, GripperState
from hal.parts import SetpointSink
from hal.row_feed import RowFeed
from hal.sim import sim_params
from mk2spec.fieldbus import (
    DOF,
    HALT_STEP_NS,
    RECORD_ROWS_MAX,
    SETPOINT_HEAD,
    ST_IN_POSITION,
    ST_MOVING,
    STATE,
    unpack_faults,
)

PIPE_BYTES = 1 << 20  # the unprivileged maximum (fs.pipe-max-size) by default
# The simulated controller's boot: its process imports and builds its model, at normal priority,
# before it answers 'hello'. With other real-time processes on its CPU that was seen to take over
# the 2 s a request waits (docs/reliability.md); a real drive's boot is the same
# kind of wait, longer than any request's.
BOOT_TIMEOUT_S = 20.0
EARLIER_KEPT = 500  # the states sampled before the newest a read hands on: 0.5 s of them at 1 kHz


class FieldbusGripper(EndEffector):
    """The simulated controller's gripper: commands on the control socket, state in the records."""

    def __init__(self, hal: SimFieldbusHardware):
        self._hal = hal

    def open(self) -> None:
        self._hal._notify("gripper", "open")

    def close(self) -> None:
        self._hal._notify("gripper", "close")

    def read(self) -> GripperState:
        s = self._hal._state
        state = GripperState.OPEN if s is None else GripperState.from_code(s[-1])
        self.fault_reason = "GRIPPER" if state == GripperState.FAULT else None
        return state


BUFFER_S = 2.0  # the future the simulated drive holds at most (loop.span_s is at most this)


class SimFieldbusHardware(Hardware):
    backend = "sim"
    # the simulated drive's interpolation buffer (mk2spec.row_buffer): a stalled host does not stop the line
    setpoint_sink = SetpointSink(span_s=BUFFER_S)

    def __init__(
        self,
        profile,
        setpoint_fd: int,
        state_fd: int,
        control_fd: int,
        reply_timeout_s: float = 0.3,
        request_timeout_s: float = 2.0,
    ):
        super().__init__(profile)
        if profile.dof != DOF:
            raise ValueError(f"hal.sim: the fieldbus carries {DOF} axes, the profile has {profile.dof}")
        self.setpoint_fd, self.state_fd = setpoint_fd, state_fd
        self.control = socket.socket(fileno=os.dup(control_fd))  # its own: closed with the HAL
        self.reply_timeout_s, self.request_timeout_s = reply_timeout_s, request_timeout_s
        self._buf = bytearray()
        # the states sampled before the newest, the last EARLIER_KEPT of them
        self._earlier: deque[tuple[int, tuple[float, ...]]] = deque(maxlen=EARLIER_KEPT)
        self._state: tuple | None = None
        self.counts = {"setpoints": 0, "states": 0, "timeouts": 0}
        self._feed = RowFeed()  # what the controller's buffer holds
        self._halting = False  # the halt was sent: the drive brakes, then holds (JointCommand.halt)
        self._feed_step_ns = 0  # the rows' step (a halt's keep-alive records carry it)
        self.end_effector = FieldbusGripper(self)

    def _request(self, *msg, timeout_s: float | None = None):
        """A control request and its answer (not from the tick: configure, activate, recover)."""
        self.control.settimeout(self.request_timeout_s if timeout_s is None else timeout_s)
        try:
            self.control.send(pickle.dumps(msg))
            while True:
                reply = pickle.loads(self.control.recv(65536))
                if reply[0] == msg[0]:
                    return reply[1]
        except (OSError, EOFError, pickle.UnpicklingError) as exc:
            raise HardwareError(f"sim: the simulated controller does not answer {msg[0]!r} ({exc})") from None

    def _notify(self, *msg) -> None:
        """A control message without an answer (from the tick: never waits)."""
        try:
            self.control.send(pickle.dumps(msg), socket.MSG_DONTWAIT)
        except OSError as exc:
            raise HardwareError(f"sim: cannot reach the simulated controller ({exc})") from None

    def inject(self, **faults) -> None:
        """Fault injection in the simulated arm: blocked=[joint index], load_rad_s2={i: a}, dead_encoder=[i],
        gripper_miss=[True, ...] (the next closes miss), gripper_fault="reason"."""
        self._request("inject", faults)

    def _on_configure(self) -> None:
        os.set_blocking(self.setpoint_fd, False)
        os.set_blocking(self.state_fd, False)
        self._request("hello", timeout_s=max(self.request_timeout_s, BOOT_TIMEOUT_S))

    def _on_activate(self) -> None:
        self._request("servo_on")
        deadline = time.monotonic() + self.request_timeout_s
        while self._state is None and time.monotonic() < deadline:
            self._drain()
            time.sleep(0.002)
        if self._state is None:
            raise HardwareError("sim: no state from the simulated controller")

    def _on_deactivate(self) -> None:
        pass

    def _drain(self) -> None:
        while True:
            try:
                data = os.read(self.state_fd, 65536)
            except BlockingIOError:
                break
            if not data:
                raise HardwareError("sim: the simulated controller has gone (its state pipe closed)")
            self._buf += data
            if len(data) < 65536:
                break
        n = len(self._buf) // STATE.size
        if n:
            dof, earlier = DOF, self._earlier
            if self._state is not None:
                earlier.append((self._state[0], self._state[2 : 2 + dof]))
            for i in range(n - 1):  # what the controller sampled while this process was away
                s = STATE.unpack_from(self._buf, i * STATE.size)
                earlier.append((s[0], s[2 : 2 + dof]))
            self._state = STATE.unpack_from(self._buf, (n - 1) * STATE.size)
            self.counts["states"] += n
            del self._buf[: n * STATE.size]

    def _on_read(self, now_ns: int) -> JointState:
        self._drain()
        s = self._state
        age_s = (time.monotonic_ns() - s[0]) * 1e-9
        if age_s > self.reply_timeout_s:
            self.counts["timeouts"] += 1
            raise HardwareError(
                f"sim: no state from the simulated controller for {age_s:.3f} s (timeout {self.reply_timeout_s:.3f} s)"
            )
        n = DOF
        q = np.array(s[2 : 2 + n])
        v = np.array(s[2 + n : 2 + 2 * n])
        # What the controller followed when it measured q: the following error compares like with
        # like even when this state is a few milliseconds (or, starved, a hundred) old.
        ref = np.array(s[2 + 2 * n : 2 + 3 * n])
        counts = np.array(s[2 + 3 * n : 2 + 4 * n], dtype=np.int64)
        flags, bits = s[2 + 4 * n], s[3 + 4 * n]  # s[4 + 4 * n]: the gripper (FieldbusGripper)
        return JointState(
            now_ns,
            s[1],
            q,
            v,
            counts,
            bool(flags & ST_IN_POSITION),
            bool(flags & ST_MOVING),
            unpack_faults(bits),
            ref,
            sampled_ns=s[0],
            earlier=self._earlier,  # not copied: read within the tick that read it (the next read appends)
        )

    def _on_write(self, cmd: JointCommand) -> None:
        if cmd.halt:  # the drive brakes along its rows from this tick's (once), then holds there
            step = HALT_STEP_NS if not self._halting else self._feed_step_ns or 1
            self._halting = True
            self._feed.forget()  # the drive's rows end where it stops: the next window goes whole
            data = SETPOINT_HEAD.pack(cmd.stamp_ns, cmd.stamp_ns, step, 0)
        else:
            self._halting = False
            update = self._feed.update(cmd)
            self._feed_step_ns = update.step_ns or self._feed_step_ns
            rows = update.rows.astype("<f8", copy=False)
            data = b""
            for i in range(0, max(len(rows), 1), RECORD_ROWS_MAX):  # n = 0: one record, nothing new
                chunk = rows[i : i + RECORD_ROWS_MAX]
                first_ns = update.first_stamp_ns + i * update.step_ns
                data += SETPOINT_HEAD.pack(cmd.stamp_ns, first_ns, update.step_ns, len(chunk)) + chunk.tobytes()
        try:
            os.write(self.setpoint_fd, data)
        except BlockingIOError:
            raise HardwareError("sim: the simulated controller takes no setpoints (its pipe is full)") from None
        except OSError as exc:
            raise HardwareError(f"sim: the simulated controller has gone ({exc.strerror or exc})") from None
        self.counts["setpoints"] += 1

    def _on_error(self, reason: str) -> None:
        # Hold: the controller decelerates its reference to rest on its own.
        self._notify("protective_stop", "HOST_ERROR")

    def _on_recover(self) -> bool:
        if not self._request("reset"):
            return False
        self._feed.forget()  # the reset emptied the controller's buffer
        # States already in the pipe may have been measured before the reset (its fault still
        # latched): the first read after a recover must be one sent after the answer came.
        answered_ns = time.monotonic_ns()
        deadline = time.monotonic() + self.request_timeout_s
        while time.monotonic() < deadline:
            self._drain()
            if self._state is not None and self._state[0] > answered_ns:
                return True
            time.sleep(0.002)
        return False

    def _on_shutdown(self) -> None:
        try:
            self.control.close()
        except OSError:
            pass

    def stats(self) -> dict[str, int]:
        return dict(self.counts)


class SimulatedController:
    """The simulated MK2's process (firmware_sim.fieldbus), started by pickd for the `sim` backend.

    `hal_settings` and `pass_fds` are what the real-time process needs to open SimFieldbusHardware
    on it; pickd keeps its own copies of those ends, so a real-time process that dies can be
    replaced and find the arm where the controller stopped it."""

    def __init__(self, profile_path: str | None, settings: dict, priority: int = 60, cpu: int | None = None):
        settings = dict(settings)
        initial = settings.pop("initial_deg", None)
        sim_params(settings)  # bad settings fail here, before anything starts
        sp_r, sp_w = os.pipe()
        st_r, st_w = os.pipe()
        # Setpoints: room for ~3 s of records with their look-ahead (64 KiB by default: ~0.2 s).
        # States: the controller writes one a millisecond and drops the *newest* when the pipe is
        # full, so a host that stalled past the default's 0.36 s would read only states that old
        # and take a live link for a lost one; 1 MiB holds 5.8 s.
        for fd in (sp_w, st_w):
            try:
                fcntl.fcntl(fd, fcntl.F_SETPIPE_SZ, PIPE_BYTES)
            except OSError:
                pass  # above /proc/sys/fs/pipe-max-size: the default, a shorter stall fills it
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        cmd = [
            sys.executable,
            "-m",
            "firmware_sim.fieldbus",
            str(sp_r),
            str(st_w),
            str(theirs.fileno()),
            "--params",
            json.dumps(settings),
            "--priority",
            str(priority),
        ]
        if profile_path:
            cmd += ["--profile", str(profile_path)]
        if cpu is not None:  # beside the real-time process, on its CPU: a drive's own CPU, as near as we get
            cmd += ["--cpu", str(cpu)]
        if initial is not None:
            cmd.append("--initial-deg=" + ",".join(str(float(v)) for v in initial))  # "=": a value may be negative
        self.proc = subprocess.Popen(cmd, pass_fds=(sp_r, st_w, theirs.fileno()), stdin=subprocess.DEVNULL)
        os.close(sp_r)
        os.close(st_w)
        theirs.close()
        self._control = ours
        self.hal_settings = {"setpoint_fd": sp_w, "state_fd": st_r, "control_fd": ours.fileno()}
        self.pass_fds = (sp_w, st_r, ours.fileno())

    def close(self, timeout_s: float = 5.0) -> None:
        try:
            self._control.send(pickle.dumps(("quit",)))
        except OSError:
            pass
        try:
            self.proc.wait(timeout=timeout_s)
        except Exception:  # noqa: BLE001 - it must not outlive pickd
            self.proc.kill()
            self.proc.wait()
        for fd in self.pass_fds[:2]:
            try:
                os.close(fd)
            except OSError:
                pass
        self._control.close()
