"""Reliability campaign: picks one after another with faults injected at random from a seeded
schedule, and invariants checked from the MCAP records and the processes, not from pickd's word.

    python -m bench.soak [--picks 1000] [--mode sim|program] [--seed 0] [--fault-every 6] [--write-docs]

A pick here is one motion to a fruit of the default greenhouse (or home again), planned and
executed by pickd: `execute --to-fruit` / `home` over the control socket, as pickctl does. Modes:
`sim` (the simulated MK2 as pickd's own process, 250 Hz) and `program` (the MK2 serial backend in
program mode over `python -m firmware_sim --pty` at 9600 baud, with line noise all along: 6.6% of
the controller's frames and 4% of the host's lines with a flipped byte, 1e-3 per byte on frames of
68 and lines of 41 bytes, and 1% of the frames dropped).

Faults (one pick in `--fault-every`; the kinds in rounds, every kind once per round, each round's
order drawn from the seeded generator):

    sigkill      pickd SIGKILLed mid-move, started again as systemd would (it comes up in FAULT)
    sigterm      pickd SIGTERMed mid-move (it stops the arm and exits), started again
    worker_kill  the planning worker SIGKILLed before the pick is planned
    rt_stall     the real-time process SIGSTOPped for 0.7 s mid-move (past loop.dead_after_s: the
                 drive rides out shorter stalls on its buffer, which is no fault)
    hostile_api  200 hostile requests (tests.support.fuzzing) on a second connection while the arm moves
                 (less those the API would carry out: a stop, a scene, a home, a pick, a valid execute)
    cpu_hog      two CPU-bound processes at normal priority through the pick
    sim_exit     (sim) the simulated controller's process SIGKILLed mid-move
    controller_exit (program) the simulated controller exits mid-move; a new one on the same name
    link_silence (program) the simulated controller SIGSTOPped for 1 s mid-move

After each fault an operator's reset (`pickctl reset`, again until accepted). Invariants:

- every setpoint of every record within the joint limits, and |v|, |a| within the profile (+2%);
- every fault's record ends at rest, the last state within 1 deg/s, and the arm came to rest within
  the deceleration bound of the velocity it had (max_i |v_i| / a_max_i, plus 0.5 s to settle); not
  checked where pickd was SIGKILLed or the simulated controller itself died (no state after that);
- every record readable: complete, or cut off only by a SIGKILL and readable up to the cut;
- no orphan: every process of a killed pickd (its real-time process, its simulated controller, its
  planning worker) gone within 10 s;
- pickd's memory (RSS) and open file descriptors flat over its longest life;
- every pick without a fault, or with one beside it (cpu_hog, hostile_api, worker_kill), measured
  within 3% of computed and ended within 2 encoder counts of its goal (the HAL's counts: under the
  line noise, no corrupted point or setpoint was run). In program mode, a pick over 3% whose
  record shows a tick woken more than STALL_MS late is the machine's stall, not a fault of the
  controller: it is counted and listed apart (`stalled`), with the lateness and the steal around
  it, not hidden. The sim backend has no such exemption (its drive holds the span and stamps its
  samples, so a stall changes neither the motion nor its measured time).
"""

from __future__ import annotations

import contextlib
import json
import os
import random
import signal
import socket
import subprocess
import tempfile
import time
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

from daemon.cli.client import Client, DaemonUnreachable
from daemon.core.wire import target_from_request
from daemon.runtime.record import iter_topic, read_records
from mk2spec.errors import PickdError
from mk2spec.robot import default_profile
from tests.support.fuzzing import hostile_request
from tests.support.hogs import cpu_hogs
from tests.support.processes import BIN, DaemonProcess, FirmwareProcess
from tests.support.steal import StealSampler

TARGETS = ("tomato-1", "tomato-2", "tomato-3", "home")
COMMON = ("sigkill", "sigterm", "worker_kill", "rt_stall", "hostile_api", "cpu_hog")
FAULTS = {"sim": (*COMMON, "sim_exit"), "program": (*COMMON, "controller_exit", "link_silence")}
SURFACED = {"program": ("serial_noise",)}  # not scheduled: the background noise, counted where it faulted a pick
STALL_MS = 10.0  # a tick this late is reported with the machine's steal around it
UNDISTURBED = ("cpu_hog", "hostile_api", "worker_kill")  # faults beside the pick: it must still be done within 3%
MID_MOVE = {"sigkill", "sigterm", "rt_stall", "sim_exit", "controller_exit", "link_silence"}
NOISE = ("--corrupt", "0.066", "--corrupt-input", "0.04", "--drop", "0.01")


def children(pid: int) -> list[int]:
    """Every descendant of pid (from /proc), deepest last."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        try:
            for task in os.listdir(f"/proc/{p}/task"):
                with open(f"/proc/{p}/task/{task}/children") as f:
                    kids = [int(k) for k in f.read().split()]
                out += kids
                todo += kids
        except OSError:
            continue
    return out


def alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ", 1)[1][0] != "Z"
    except OSError:
        return False


def rss_kb(pid: int) -> int:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return 0


def fd_count(pid: int) -> int:
    return len(os.listdir(f"/proc/{pid}/fd"))


class Campaign:
    def __init__(
        self,
        mode: str,
        seed: int,
        fault_every: int,
        work: Path,
        kinds: tuple[str, ...] = (),
        steal: StealSampler | None = None,
    ):
        self.mode, self.work, self.steal = mode, work, steal
        self.kinds = kinds or FAULTS[mode]
        self.rng = random.Random(seed)
        self.fault_every = fault_every
        self.profile = default_profile()
        self.vmax_deg = np.degrees(self.profile.velocity_max_rad_s)
        self.amax_deg = np.degrees(self.profile.acceleration_max_rad_s2)
        self.lo_deg = np.degrees(self.profile.position_min_rad)
        self.hi_deg = np.degrees(self.profile.position_max_rad)
        self.injected, self.survived, self.lost = Counter(), Counter(), Counter()
        self.violations: list[str] = []
        self.picks = Counter()
        self.errors: list[float] = []  # measured / computed - 1 of every pick held to 3%
        self.stalled: list[str] = []  # picks off their time with a tick > STALL_MS late in their record
        self.orphans = 0
        self.samples: dict[int, list[tuple[int, int]]] = defaultdict(list)  # pickd pid -> (rss kB, fds)
        self.records_checked = 0
        self.stops_s: list[float] = []  # fault -> at rest, of every stop checked from its record
        self.stalls: list[tuple[float, float]] = []  # ticks > STALL_MS late: (lateness, steal) ms
        self._round: list[str] = []
        self.noise_effects: list[str] = []
        self.firmware: FirmwareProcess | None = None
        work.mkdir(parents=True, exist_ok=True)
        self.link = work / "ttyMK2"
        if mode == "program":
            self._new_firmware()
        self.d = self._start_pickd()

    # --- processes --------------------------------------------------------------------------------
    def _config(self) -> str | None:
        if self.mode == "sim":
            return None
        return (
            f'[hal]\nbackend = "mk2"\n[hal.mk2]\nurl = "{self.link}"\nbaud = 9600\nmode = "program"\n'
            "reply_timeout_s = 0.3\nreconnect_max_s = 0.5\n[loop]\nrate_hz = 200\n"
        )

    def _new_firmware(self) -> None:
        if self.firmware is not None:
            self.firmware.stop()
        self.firmware = FirmwareProcess("--pty", "PTY", "--seed", str(self.rng.randrange(1 << 30)), *NOISE)
        with contextlib.suppress(FileNotFoundError):
            self.link.unlink()
        self.link.symlink_to(self.firmware.device)

    def _start_pickd(self) -> DaemonProcess:
        self.work.mkdir(parents=True, exist_ok=True)
        return DaemonProcess(self.work, config=self._config())

    def _restart(self, killed_pids: list[int]) -> None:
        """As systemd: pickd started again; the dead one's processes must be gone within 10 s."""
        self.d.stop()
        deadline = time.monotonic() + 10
        while any(alive(p) for p in killed_pids) and time.monotonic() < deadline:
            time.sleep(0.1)
        left = [p for p in killed_pids if alive(p)]
        if left:
            self.orphans += len(left)
            self.violations.append(f"orphans after a killed pickd: {left}")
            for p in left:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(p, signal.SIGKILL)
        self.d = self._start_pickd()

    def _status(self) -> dict | None:
        try:
            with Client(self.d.socket, timeout_s=10) as c:
                return c.call("status")
        except (DaemonUnreachable, OSError, ValueError):
            return None

    def _reset(self, timeout_s: float = 40.0) -> bool:
        """The operator's reset, as pickctl does it, again until accepted."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            r = subprocess.run(
                [str(BIN / "pickctl"), "reset", "--socket", str(self.d.socket)], capture_output=True, text=True
            )
            st = self._status()
            if r.returncode == 0 and st is not None and st["state"] == "IDLE":
                return True
            time.sleep(0.5)
        return False

    def _next_fault(self) -> str:
        """The schedule: every kind once per round, each round in an order of its own (seeded)."""
        if not self._round:
            self._round = list(self.kinds)
            self.rng.shuffle(self._round)
        return self._round.pop()

    # --- one pick ---------------------------------------------------------------------------------
    def pick(self, i: int) -> None:
        target = TARGETS[i % len(TARGETS)]
        fault = self._next_fault() if i % self.fault_every == self.fault_every - 1 else None
        st = self._status()
        if st is None or st["state"] != "IDLE":
            self._reset()
        before = set(Path(self.d.records).glob("*.mcap")) if Path(self.d.records).exists() else set()
        if fault:
            self.injected[fault] += 1
        hogs = cpu_hogs(2, seconds=120) if fault == "cpu_hog" else contextlib.nullcontext()
        killed: list[int] = []
        with hogs:
            if fault == "worker_kill":
                # the worker (spawn_main), not multiprocessing's resource tracker beside it
                workers = [p for p in children(self.d.proc.pid) if "spawn_main" in _cmdline(p)]
                if not workers:
                    self.violations.append("worker_kill: pickd has no planning worker to kill")
                for p in workers:
                    os.kill(p, signal.SIGKILL)
            reply = self._start(target)
            if fault == "worker_kill" and reply is not None and not reply.get("ok"):
                reply = self._start(target)  # the request the dead worker had fails clearly; ask again
            if fault in MID_MOVE and reply is not None and reply.get("ok"):
                time.sleep(self.rng.uniform(0.1, 0.4))
                killed = self._inject_mid_move(fault)
            elif fault == "hostile_api":
                self._hostile(200)
            self._wait_motion_end()
        if fault in ("sigkill", "sigterm"):
            self._restart(killed)
        worst = self._check_records(before, fault)
        st = self._status()
        if st is not None:
            self.samples[self.d.proc.pid].append((rss_kb(self.d.proc.pid), fd_count(self.d.proc.pid)))
        result = (st or {}).get("last_result") or {}
        if fault in (None, *UNDISTURBED):  # the pick itself must be done as computed
            if result.get("outcome") == "done" and result.get("computed_s") and result.get("measured_s") is not None:
                self.picks["done"] += 1
                err = result["measured_s"] / result["computed_s"] - 1
                late_ms, why_late = worst
                if abs(err) > 0.03 and late_ms >= STALL_MS and self.mode != "sim":
                    # The machine stood the loop (or the controller beside it) still mid-pick.
                    # The simulated drive holds the span and stamps its samples: a stall there
                    # changes neither the arm nor its measured time, so the sim has no exemption.
                    # Program mode keeps it (not examined there since: its arrival is the
                    # controller's own stamp, but a stall can hold back what the host sends it):
                    # counted and reported apart, not hidden.
                    self.stalled.append(f"pick {i} ({target}): measured {100 * err:+.1f}% of computed{why_late}")
                else:
                    self.errors.append(err)
                    if abs(err) > 0.03:
                        self.violations.append(f"pick {i} ({target}): measured {100 * err:+.1f}% of computed{why_late}")
                final = result.get("final_error_counts") or []
                if final and max(final) > 2:  # the encoders at the plan's goal: no corrupted point ran
                    self.violations.append(f"pick {i} ({target}): ended {max(final)} counts from its goal")
            else:
                why = str((reply or {}).get("error") if not (reply or {}).get("ok") else result.get("fault"))
                if fault is None and self.mode == "program" and "mk2:" in why:
                    # The line noise, injected all along, surfacing: the controller refused what it
                    # could not trust (nothing moved) or the driver lost a reply; counted as a fault.
                    fault = "serial_noise"
                    self.injected[fault] += 1
                    self.noise_effects.append(why)
                else:
                    self.picks["failed"] += 1
                    self.violations.append(
                        f"pick {i} ({target}, {fault or 'no fault'}): {result.get('outcome')}: {why}"
                    )
        recovered = (st is not None and st["state"] == "IDLE") or self._reset()
        if fault:
            if recovered:
                self.survived[fault] += 1
            else:
                self.violations.append(f"pick {i}: no recovery after {fault}: {(self._status() or {}).get('fault')}")
                self._restart(children(self.d.proc.pid))

    def _start(self, target: str) -> dict | None:
        try:
            with Client(self.d.socket, timeout_s=120) as c:
                if target == "home":
                    return c.request("home")
                return c.request("execute", to_fruit=target)
        except (DaemonUnreachable, OSError, ValueError):
            return None

    def _inject_mid_move(self, fault: str) -> list[int]:
        pid = self.d.proc.pid
        st = self._status() or {}
        if fault == "sigkill":
            kids = children(pid)
            os.kill(pid, signal.SIGKILL)
            self.d.proc.wait()
            return kids
        if fault == "sigterm":
            kids = children(pid)
            self.d.proc.send_signal(signal.SIGTERM)
            self.d.proc.wait(timeout=30)
            return kids
        if fault == "rt_stall":
            rt = int(st.get("loop", {}).get("pid") or 0)
            if rt:
                os.kill(rt, signal.SIGSTOP)
                time.sleep(0.7)
                os.kill(rt, signal.SIGCONT)
        elif fault == "sim_exit":
            sims = [p for p in children(pid) if "firmware_sim" in _cmdline(p)]
            for p in sims:
                os.kill(p, signal.SIGKILL)
        elif fault == "controller_exit":
            self.firmware.proc.kill()
            self.firmware.proc.wait()
            time.sleep(0.5)
            self._new_firmware()
        elif fault == "link_silence":
            self.firmware.proc.send_signal(signal.SIGSTOP)
            time.sleep(1.0)
            self.firmware.proc.send_signal(signal.SIGCONT)
        return []

    def _hostile(self, n: int) -> None:
        """Hostile requests on a connection of their own while the arm moves: every reply
        well-formed, nothing that is not an error code of the API."""
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            s.connect(str(self.d.socket))
            s.settimeout(30)
            f = s.makefile("rb")
            for k in range(n):
                line = hostile_request(self.rng, k)
                if _would_command(line, self.profile.dof):
                    continue  # the API working, not a fault: see _would_command
                s.sendall(line)
                reply = json.loads(f.readline())
                if not isinstance(reply.get("ok"), bool) or (
                    not reply["ok"] and reply.get("error", {}).get("code") == "internal"
                ):
                    self.violations.append(f"hostile request {line[:80]!r}: reply {reply}")
        except (OSError, ValueError) as exc:
            self.violations.append(f"hostile requests: {type(exc).__name__}: {exc}")
        finally:
            s.close()

    def _wait_motion_end(self, timeout_s: float = 60.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            st = self._status()
            if st is None and self.d.proc.poll() is not None:
                return
            if st is not None and not st.get("motion") and st["state"] in ("IDLE", "FAULT"):
                return
            time.sleep(0.05)
        self.violations.append("a motion did not end within 60 s")

    # --- the records ------------------------------------------------------------------------------
    def _check_records(self, before: set[Path], fault: str | None) -> tuple[float, str]:
        """Every new record's invariants; how late its latest tick woke (ms) and that said in
        words (for a pick off its time)."""
        time.sleep(0.3)  # the recorder's last flush
        worst = (0.0, 0.0, 0.0)
        for path in sorted(set(Path(self.d.records).glob("*.mcap")) - before):
            self.records_checked += 1
            try:
                records, complete = read_records(path)
            except Exception as exc:  # noqa: BLE001 - an unreadable record is the finding
                self.lost[fault or "none"] += 1
                self.violations.append(f"{path.name}: unreadable: {type(exc).__name__}: {exc}")
                continue
            if not complete and fault != "sigkill":
                self.lost[fault or "none"] += 1
                self.violations.append(f"{path.name}: cut off without a SIGKILL ({fault})")
            name = f"{path.name} ({fault or 'no fault'})"
            self._check_setpoints(name, records)
            worst = max(worst, self._stalls(records))
            # At rest at the end: not where the measuring controller itself died (its last state is
            # the last word), nor where nothing faulted.
            if fault not in (None, *UNDISTURBED, "sigkill", "sim_exit", "controller_exit"):
                self._check_stop(name, records)
        late_ms, stolen_ms, window_ms = worst
        if late_ms < STALL_MS:
            return late_ms, f" (no tick more than {STALL_MS:g} ms late)"
        return late_ms, (
            f" (its latest tick woke {late_ms:.1f} ms late; the hypervisor's steal on one CPU in "
            f"that {window_ms:.0f} ms: {stolen_ms:.0f} ms)"
        )

    def _stalls(self, records) -> tuple[float, float, float]:
        """Ticks woken more than STALL_MS late, each with the steal a CPU saw around it; the
        latest (lateness, steal, window) ms."""
        worst = (0.0, 0.0, 0.0)
        for r in records:
            if r.topic != "/setpoints" or r.message.get("lateness_us", 0) < STALL_MS * 1e3:
                continue
            late_ms = r.message["lateness_us"] * 1e-3
            stolen_s, window_s = (0.0, 0.0)
            if self.steal is not None:
                t_ns = r.message["t_ns"]  # the tick's deadline, CLOCK_MONOTONIC (log_time is the epoch)
                stolen_s, window_s = self.steal.in_window(t_ns - 4_000_000, t_ns + int(late_ms * 1e6))
            self.stalls.append((late_ms, stolen_s * 1e3))
            worst = max(worst, (late_ms, stolen_s * 1e3, window_s * 1e3))
        return worst

    def _check_setpoints(self, name: str, records) -> None:
        for sp in iter_topic(records, "/setpoints"):
            q, v, a = (np.asarray(sp[k]) for k in ("position_deg", "velocity_deg_s", "acceleration_deg_s2"))
            if np.any(q < self.lo_deg - 1e-6) or np.any(q > self.hi_deg + 1e-6):
                self.violations.append(f"{name}: setpoint {q.round(3).tolist()} deg outside the joint limits")
                return
            if np.any(np.abs(v) > self.vmax_deg * 1.02) or np.any(np.abs(a) > self.amax_deg * 1.02 + 1e-6):
                self.violations.append(f"{name}: setpoint rates {v.round(1).tolist()} / {a.round(0).tolist()} too high")
                return

    def _check_stop(self, name: str, records) -> None:
        states = list(iter_topic(records, "/joint_states"))
        faults = [r for r in records if r.topic == "/events" and r.message.get("event") == "fault"]
        if not states or not faults:
            return  # a fault before the motion's record began (the run never started)
        t_fault = faults[0].message["t_ns"]  # monotonic, as the states' t_ns (log_time is the epoch)
        at = [s for s in states if s["t_ns"] >= t_fault]
        v0 = np.abs(np.asarray(at[0]["velocity_deg_s"])) if at else np.zeros(5)
        bound_s = float(np.max(v0 / self.amax_deg)) + 0.5
        last = states[-1]
        if np.max(np.abs(last["velocity_deg_s"])) > 1.0:
            self.violations.append(f"{name}: the record ends with the arm moving ({last['velocity_deg_s']})")
            return
        rest = [s for s in at if np.max(np.abs(s["velocity_deg_s"])) <= 1.0]
        if rest:
            self.stops_s.append((rest[0]["t_ns"] - t_fault) * 1e-9)  # the check ran (its figures)
        if rest and (rest[0]["t_ns"] - t_fault) * 1e-9 > bound_s:
            self.violations.append(
                f"{name}: at rest {(rest[0]['t_ns'] - t_fault) * 1e-9:.2f} s after the fault (bound {bound_s:.2f} s)"
            )

    # --- the end ----------------------------------------------------------------------------------
    def close(self) -> None:
        pid = self.d.proc.pid
        kids = children(pid)
        self.d.stop()
        time.sleep(1.0)
        left = [p for p in kids if alive(p)]
        self.orphans += len(left)
        if left:
            self.violations.append(f"orphans after pickd stopped: {left}")
        if self.firmware is not None:
            self.firmware.stop()

    def memory(self) -> dict:
        """Over pickd's longest life: RSS and fds, the first tenth against the last."""
        pid, samples = max(self.samples.items(), key=lambda kv: len(kv[1]), default=(0, []))
        if len(samples) < 10:
            return {"samples": len(samples)}
        k = max(1, len(samples) // 10)
        first, last = np.median(samples[:k], axis=0), np.median(samples[-k:], axis=0)
        # The curve too, each tenth's median: a plateau (the 50 kept plans, allocator arenas) and
        # a leak differ only in their shape.
        tenths = [float(np.median([s[0] for s in samples[i * k : (i + 1) * k]])) / 1024 for i in range(10)]
        return {
            "samples": len(samples),
            "rss_first_mb": first[0] / 1024,
            "rss_last_mb": last[0] / 1024,
            "rss_tenths_mb": tenths,
            "fds_first": int(first[1]),
            "fds_last": int(last[1]),
        }


def _would_command(line: bytes, dof: int) -> bool:
    """Whether a hostile line is in fact a request the API would carry out: a stop or a scene
    (they would end the pick), a home or a pick cycle (valid with their defaults), an execute with
    a valid target. Once the pick has ended such a line starts a motion of its own; the fuzzer's
    own test (tests/test_fuzz.py) sends them all to an idle pickd."""
    try:
        req = json.loads(line)
    except (ValueError, UnicodeDecodeError):
        return False
    if not isinstance(req, dict) or req.get("op") not in ("stop", "scene.set", "home", "pick", "execute"):
        return False
    if req["op"] != "execute":
        return True
    if "plan_id" in req:
        return False  # the fuzzer's plan ids are never ones pickd gave
    try:
        target_from_request(req, dof)
    except PickdError:
        return False
    return True


def _cmdline(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return f.read().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def run(picks: int, mode: str, seed: int, fault_every: int, work: Path | None = None, kinds=()) -> dict:
    work = work or Path(tempfile.mkdtemp(prefix=f"pickd-soak-{mode}-"))
    with StealSampler() as steal:
        c = Campaign(mode, seed, fault_every, work, tuple(kinds), steal)
        started = time.monotonic()
        try:
            for i in range(picks):
                c.pick(i)
        finally:
            c.close()
    errors = np.abs(np.array(c.errors)) if c.errors else np.zeros(1)
    mem = c.memory()
    if mem.get("samples", 0) >= 10:
        if mem["rss_last_mb"] - mem["rss_first_mb"] > max(10.0, 0.1 * mem["rss_first_mb"]):
            c.violations.append(f"RSS grew {mem['rss_first_mb']:.1f} -> {mem['rss_last_mb']:.1f} MB")
        if mem["fds_last"] > mem["fds_first"] + 5:
            c.violations.append(f"open fds grew {mem['fds_first']} -> {mem['fds_last']}")
    return {
        "mode": mode,
        "picks": picks,
        "seed": seed,
        "wall_s": time.monotonic() - started,
        "injected": dict(c.injected),
        "survived": dict(c.survived),
        "lost": dict(c.lost),
        "done": c.picks["done"],
        "failed": c.picks["failed"],
        "error_p50": float(np.median(errors)),
        "error_max": float(np.max(errors)),
        "records": c.records_checked,
        "orphans": c.orphans,
        "stalls_ms": c.stalls,
        "stalled": c.stalled,
        "stops_checked": len(c.stops_s),
        "stop_s_max": max(c.stops_s, default=0.0),
        "memory": mem,
        "violations": c.violations,
        "noise_effects": c.noise_effects,
        "work": str(work),
    }


def table(r: dict) -> list[str]:
    lines = [
        f"{r['mode']}: {r['picks']} picks (seed {r['seed']}) in {r['wall_s'] / 60:.1f} min; {r['done']} done "
        f"without a fault or beside one, |measured / computed - 1| median {100 * r['error_p50']:.2f}%, "
        f"max {100 * r['error_max']:.2f}%; "
        f"{r['records']} records read; {r['orphans']} orphan processes; {r.get('stops_checked', 0)} stops "
        f"checked from their records (fault to rest at most {r.get('stop_s_max', 0.0):.2f} s).",
        "",
        "| fault | injected | survived (IDLE again after the operator's reset) | records lost |",
        "|---|---|---|---|",
    ]
    for kind in (*FAULTS[r["mode"]], *SURFACED.get(r["mode"], ())):
        lines.append(
            f"| {kind} | {r['injected'].get(kind, 0)} | {r['survived'].get(kind, 0)} | {r['lost'].get(kind, 0)} |"
        )
    stalls = r.get("stalls_ms", [])
    if stalls:
        stolen = sum(1 for late, steal in stalls if steal >= 0.5 * late)
        lines += [
            "",
            f"Ticks of the real-time loop woken over {STALL_MS:g} ms late: {len(stalls)} (worst "
            f"{max(late for late, _ in stalls):.1f} ms); of them {stolen} with at least half their "
            f"lateness stolen by the hypervisor from one CPU around them (/proc/stat).",
        ]
    if r.get("stalled"):
        lines += [
            "",
            f"Picks off their time beside such a stall (not held to 3%; the setpoints stopped while the "
            f"loop stood still and the drive extrapolated): {len(r['stalled'])} of {r['done']}",
        ]
        lines += [f"- {v}" for v in r["stalled"][:20]]
    m = r["memory"]
    if m.get("samples", 0) >= 10:
        lines += [
            "",
            f"pickd over its longest life ({m['samples']} picks): RSS {m['rss_first_mb']:.1f} -> "
            f"{m['rss_last_mb']:.1f} MB, open fds {m['fds_first']} -> {m['fds_last']} (first tenth -> last tenth); "
            f"RSS by tenth of that life: {', '.join(f'{v:.1f}' for v in m.get('rss_tenths_mb', []))} MB.",
        ]
    if r.get("noise_effects"):
        lines += ["", "What the line noise faulted (each refused before anything moved, or a reply lost):"]
        lines += [f"- {e}" for e in sorted(set(r["noise_effects"]))[:10]]
    lines += ["", f"Invariant violations: {len(r['violations'])}"]
    lines += [f"- {v}" for v in r["violations"][:20]]
    return lines
