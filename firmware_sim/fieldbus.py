"""The simulated MK2 on its own clock, behind the pipe fieldbus of hal.sim.fieldbus.

    python -m firmware_sim.fieldbus SETPOINT_FD STATE_FD CONTROL_FD [--profile F] [--params JSON]
                                    [--initial-deg a,b,c,d,e] [--priority N]

Started by pickd for the `sim` backend, before the real-time process, and outliving it (as an
arm's controller outlives a crashed host): a real-time process that dies leaves it without
setpoints, and its own buffer or watchdog stops the arm. Every 1 ms: apply the control messages
and the setpoint records that have arrived (rows into the model's interpolation buffer, which
runs them on this clock and stops on their path when they run out; or a setpoint alone, which it
extrapolates until its watchdog), step the physics to now
(mk2spec.model, eq. 1 per link with its PID), send a state. It runs SCHED_FIFO when permitted
(the hardware it stands for has its own CPU) and exits when pickd does.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import signal
import socket
import sys
import time

import numpy as np

from firmware_sim.realtime import drop_realtime, take_realtime
from mk2spec.fieldbus import HALT_STEP_NS, SETPOINT_HEAD, SETPOINT_ROW_BYTES, pack_state
from mk2spec.model import Mk2Model, SimParams
from mk2spec.robot import default_profile, load_profile


def _die_with_parent() -> None:
    try:
        import ctypes

        ctypes.CDLL(None).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def serve(model: Mk2Model, setpoint_fd: int, state_fd: int, control: socket.socket) -> None:
    os.set_blocking(setpoint_fd, False)
    os.set_blocking(state_fd, False)
    control.setblocking(False)
    buf = bytearray()
    t0 = time.monotonic_ns()
    step_ns = int(round(model.dt * 1e9))
    next_ns = t0
    while True:
        next_ns += step_ns
        delay = (next_ns - time.monotonic_ns()) * 1e-9
        if delay > 0:
            time.sleep(delay)
        else:
            next_ns = time.monotonic_ns()  # late: no burst of steps to catch up, the physics does that
        while True:
            try:
                msg = pickle.loads(control.recv(65536))
            except (BlockingIOError, InterruptedError):
                break
            except (OSError, EOFError):
                return
            reply = None
            if msg[0] == "quit":
                return
            if msg[0] == "servo_on":
                model.servo_on, reply = True, True
            elif msg[0] == "reset":
                reply = model.reset()
            elif msg[0] == "protective_stop":
                if not model.protective_stop:
                    model.start_protective_stop(msg[1])
            elif msg[0] == "inject":
                inj = model.inject
                inj.blocked = set(msg[1].get("blocked", inj.blocked))
                inj.dead_encoder = set(msg[1].get("dead_encoder", inj.dead_encoder))
                inj.load_rad_s2 = {int(k): float(v) for k, v in msg[1].get("load_rad_s2", inj.load_rad_s2).items()}
                model.gripper.miss_next(*msg[1].get("gripper_miss", ()))
                if msg[1].get("gripper_fault"):
                    model.gripper.inject_fault(msg[1]["gripper_fault"])
                reply = True
            elif msg[0] == "gripper":  # a command from the tick: no answer, the state records carry it
                model.gripper.command(msg[1] == "close", model.t)  # at the last step's time, <= 1 ms ago
            elif msg[0] == "hello":
                reply = {"rate_hz": 1.0 / model.dt}
            if msg[0] in ("servo_on", "reset", "inject", "hello"):
                try:
                    control.send(pickle.dumps((msg[0], reply)))
                except OSError:
                    return
        try:
            while True:
                data = os.read(setpoint_fd, 65536)
                if not data:
                    break  # the host's end closed: no more setpoints (the watchdog acts)
                buf += data
                if len(data) < 65536:
                    break
        except BlockingIOError:
            pass
        used = 0
        d = model.profile.dof
        while len(buf) - used >= SETPOINT_HEAD.size:
            deadline_ns, first_ns, row_step_ns, n = SETPOINT_HEAD.unpack_from(buf, used)
            end = used + SETPOINT_HEAD.size + n * SETPOINT_ROW_BYTES
            if len(buf) < end:
                break  # the rest of this record is still on its way
            # bytes(): a view into buf would keep it from shrinking below
            rows = np.frombuffer(bytes(buf[used + SETPOINT_HEAD.size : end]), "<f8").reshape(n, 3 * d)
            used = end
            # A controller with a CPU of its own would have taken each record when it came; this
            # process may have been starved: catch the physics up to each record's tick first,
            # so neither the motion nor the watchdog sees a gap the host did not leave.
            model.advance_to((deadline_ns - t0) * 1e-9)
            if row_step_ns == HALT_STEP_NS:
                model.write_rows((first_ns - t0) * 1e-9, model.dt, rows[:0])  # the host is alive
                model.halt_on_path((first_ns - t0) * 1e-9)
            elif row_step_ns:
                model.write_rows((first_ns - t0) * 1e-9, row_step_ns * 1e-9, rows)
            elif n:
                model.set_setpoint(rows[0, :d], rows[0, d : 2 * d], rows[0, 2 * d :], stamp_s=(first_ns - t0) * 1e-9)
        if used:
            del buf[:used]
        now = time.monotonic_ns()
        model.advance_to((now - t0) * 1e-9)
        s = model.state()
        try:
            os.write(
                state_fd,
                pack_state(
                    now,
                    s.t_s,
                    s.position_rad,
                    s.velocity_rad_s,
                    s.reference_rad,
                    s.counts,
                    s.in_position,
                    s.moving,
                    s.protective_stop,
                    s.faults,
                    model.gripper.code,
                ),
            )
        except BlockingIOError:
            pass  # the host reads the newest only; a full pipe just means it is not reading now
        except OSError:
            return


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m firmware_sim.fieldbus")
    ap.add_argument("setpoint_fd", type=int)
    ap.add_argument("state_fd", type=int)
    ap.add_argument("control_fd", type=int)
    ap.add_argument("--profile")
    ap.add_argument("--params", default="{}", help="mk2spec.model.SimParams as JSON")
    ap.add_argument("--initial-deg")
    ap.add_argument("--priority", type=int, default=60)
    ap.add_argument("--cpu", type=int, help="run on this CPU only")
    args = ap.parse_args(argv)
    _die_with_parent()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if args.cpu is not None:
        os.sched_setaffinity(0, {args.cpu})
    profile = load_profile(args.profile) if args.profile else default_profile()
    params = SimParams(**json.loads(args.params))
    initial = None if not args.initial_deg else np.radians([float(v) for v in args.initial_deg.split(",")])
    model = Mk2Model(profile, params, initial)
    take_realtime(args.priority)  # after the slow start: never at the real-time priority (firmware_sim/__main__.py)
    try:
        serve(model, args.setpoint_fd, args.state_fd, socket.socket(fileno=args.control_fd))
    finally:
        drop_realtime()
    return 0


if __name__ == "__main__":
    sys.exit(main())
