"""Serial link benchmark over a real pseudo-terminal: round-trip latency and sustained stream rate
(stream mode), poll round trip and upload rate (program mode).

    python -m bench.link [--seconds 3] [--only serial|can] [--write-docs]

For each baud rate, `python -m firmware_sim --pty --baud B` paces both directions of the line at B
(8N1), and pyserial talks to it as the driver does: round trip = a setpoint frame out until the
state frame answering it is parsed; sustained rate = state frames per second with the host keeping
up to 8 setpoints in flight, against the protocol's budget (docs/mk2-protocol.md). Program mode:
a poll (Q) until its P frame is parsed, and SETPV lines with 4 in flight, as the driver uploads a
segment.

CAN (the canopen backend, 250 Hz): the bus load of one SYNC period's frames (five drives and the
gripper: an RPDO and a TPDO each, and the SYNC) at 500 kbit/s and 1 Mbit/s, worst-case stuffing;
and, over `python -m firmware_sim --can-slcan --bitrate B` with python-can's slcan interface as
pickd uses it (hal.canopen), the SYNC-to-state round trip (the SYNC sent until every axis's TPDO
answering it is decoded) and the host's work per tick (write: six RPDOs and the SYNC; read).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time

import numpy as np
import serial

from hal.mk2.uploader import UPLOAD_WINDOW
from mk2spec import protocol as wire

BAUDS = (9600, 115200, 1_000_000)
WINDOW = 8  # setpoints in flight


def _firmware(baud: int, commands=(b"NOECHO\r", b"HOME\r", b"STREAM 200\r")):
    proc = subprocess.Popen(
        [sys.executable, "-m", "firmware_sim", "--pty", "--baud", str(baud)], stdout=subprocess.PIPE, text=True
    )
    device = proc.stdout.readline().split()[1]
    port = serial.Serial(device, baud, timeout=0.5)
    for cmd in commands:
        port.write(cmd)
        time.sleep(0.05 + 200 / baud)
    port.reset_input_buffer()
    return proc, port


def _states(port, splitter, buf):
    data = port.read(1)
    if data and port.in_waiting:
        data += port.read(port.in_waiting)
    for line in splitter.feed(data):
        msg = wire.parse_controller_line(line)
        if isinstance(msg, wire.StateFrame):
            buf.append((time.monotonic(), msg.seq))


def measure(baud: int, seconds: float) -> dict:
    proc, port = _firmware(baud)
    counts = (0, -160000, 144000, 120000, 0)
    splitter = wire.LineSplitter()
    try:
        rtt = []
        for k in range(30 if baud < 20000 else 200):
            got: list = []
            t0 = time.monotonic()
            port.write(wire.SetpointFrame(k & 0xFF, counts).encode())
            while not any(s == (k & 0xFF) for _, s in got) and time.monotonic() - t0 < 2.0:
                _states(port, splitter, got)
            rtt.append(time.monotonic() - t0)
            time.sleep(0.01)
        sent, got = 0, []
        t0 = time.monotonic()
        while time.monotonic() - t0 < seconds:
            if sent - len(got) < WINDOW:
                port.write(wire.SetpointFrame(sent & 0xFF, counts).encode())
                sent += 1
            _states(port, splitter, got)
        rate = len(got) / (time.monotonic() - t0)
    finally:
        port.close()
        proc.kill()
        proc.wait()
    return {
        "baud": baud,
        "rtt_med_ms": 1e3 * np.median(rtt),
        "rtt_p99_ms": 1e3 * np.percentile(rtt, 99),
        "rate_hz": rate,
        "budget_hz": wire.max_stream_rate_hz(baud, 1.0),
    }


class _Replies:
    """Parsed controller lines, kept when one read brings several."""

    def __init__(self, port):
        self.port, self.splitter, self.pending = port, wire.LineSplitter(), []

    def until(self, want, timeout_s: float = 2.0) -> float:
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            while self.pending:
                if isinstance(wire.parse_controller_line(self.pending.pop(0)), want):
                    return time.monotonic() - t0
            data = self.port.read(1)
            if data and self.port.in_waiting:
                data += self.port.read(self.port.in_waiting)
            self.pending += self.splitter.feed(data)
        raise RuntimeError(f"no {want.__name__} within {timeout_s} s")


def measure_program(baud: int, points: int = 40) -> dict:
    proc, port = _firmware(baud, (b"NOECHO\r", b"HOME\r", f"DIMP A {points}\r".encode()))
    replies = _Replies(port)
    try:
        polls = []
        for _ in range(20 if baud < 20000 else 100):
            port.write(wire.Poll().encode())
            polls.append(replies.until(wire.ProgramState))
            time.sleep(0.01)
        counts = (0, -160000, 144000, 120000, 0)
        line_bytes = len(wire.setpv("A", points, counts).encode())
        t0 = time.monotonic()
        sent = 0
        for answered in range(points):  # as the driver uploads: UPLOAD_WINDOW lines in flight
            while sent < points and sent - answered < UPLOAD_WINDOW:
                port.write(wire.setpv("A", sent + 1, counts).encode())
                sent += 1
            replies.until(wire.Prompt)
        per_point = (time.monotonic() - t0) / points
    finally:
        port.close()
        proc.kill()
        proc.wait()
    return {
        "baud": baud,
        "poll_med_ms": 1e3 * np.median(polls),
        "poll_p99_ms": 1e3 * np.percentile(polls, 99),
        "point_ms": 1e3 * per_point,
        "line_bytes": line_bytes,
        "poll_limit_hz": wire.max_poll_rate_hz(baud, 1.0),
    }


CAN_BITRATES = (500_000, 1_000_000)
CAN_RATE_HZ = 250.0


def measure_can(bitrate: int, seconds: float, rate_hz: float = CAN_RATE_HZ) -> dict:
    """The canopen backend over the SLCAN pty at `bitrate` and `rate_hz`: round trips and the host's
    tick work."""
    from hal import JointCommand, open_hardware
    from mk2spec.robot import default_profile

    proc = subprocess.Popen(
        [sys.executable, "-m", "firmware_sim", "--can-slcan", "--bitrate", str(bitrate)],
        stdout=subprocess.PIPE,
        text=True,
    )
    device = proc.stdout.readline().split()[1]
    profile = default_profile()
    try:
        hw = open_hardware(
            "canopen", profile, {"interface": "slcan", "channel": device, "bitrate": bitrate, "rate_hz": rate_hz}
        )
        hw.configure()
        hw.activate()
        q = hw.read(time.monotonic_ns()).position_rad
        zero = np.zeros(profile.dof)
        period_ns = int(1e9 / rate_hz)
        # Each TPDO's arrival, with the index of the SYNC it answers (its 0x2002 counter, as the driver pairs it).
        arrivals: list[list[tuple[int, float]]] = [[] for _ in hw.axes]
        for j, ax in enumerate(hw.axes):
            ax.node.tpdo[1].add_callback(lambda pdo, j=j: arrivals[j].append((hw.axes[j].sync, time.monotonic())))
        sent: dict[int, float] = {}
        work = []
        t0 = time.monotonic_ns()
        frames0 = hw.stats().get("frames_received", 0)
        k = 0
        while time.monotonic_ns() - t0 < seconds * 1e9:
            k += 1
            deadline = t0 + k * period_ns
            while time.monotonic_ns() < deadline:
                time.sleep(0.0002)
            a = time.perf_counter()
            sent[hw._sync_index + 1] = time.monotonic()  # the write's SYNC carries the next index
            hw.write(JointCommand(q, zero, zero, deadline))
            hw.read(deadline)
            work.append(time.perf_counter() - a)
        time.sleep(0.05)
        first: list[dict[int, float]] = [{} for _ in hw.axes]
        for j, log in enumerate(arrivals):
            for index, t in log:
                first[j].setdefault(index, t)
        rtt = [max(f[i] for f in first) - t for i, t in sent.items() if all(i in f for f in first)]
        elapsed = (time.monotonic_ns() - t0) * 1e-9
        frames = hw.stats().get("frames_received", 0) - frames0
        hw.shutdown()
    finally:
        proc.kill()
        proc.wait()
    rtt_ms, work_us = np.array(rtt) * 1e3, np.array(work) * 1e6
    return {
        "bitrate": bitrate,
        "rate_hz": rate_hz,
        "load": hw.s.bus_load(),
        "cycles": k,
        "answered": len(rtt) / len(sent),
        "rtt_med_ms": float(np.median(rtt_ms)),
        "rtt_p99_ms": float(np.percentile(rtt_ms, 99)),
        "work_med_us": float(np.median(work_us)),
        "work_p99_us": float(np.percentile(work_us, 99)),
        "rx_frames_s": frames / elapsed,
    }


def can_lines(seconds: float) -> list[str]:
    from hal.canopen.settings import MAX_BUS_LOAD, CanopenSettings, cycle_bits
    from mk2spec import canopen as co

    bits = cycle_bits(5, True)
    lines = [
        f"CAN, five drives and the gripper: {bits} bits per SYNC period worst case (7 PDOs of 6 bytes, "
        f"{co.frame_bits(6)} bits each, the axes' 5 TPDOs of 7, {co.frame_bits(7)} bits, and a 1-byte SYNC, "
        f"{co.frame_bits(1)} bits). At {CAN_RATE_HZ:g} Hz: "
        + ", ".join(
            f"{100 * CanopenSettings(bitrate=b, rate_hz=CAN_RATE_HZ).bus_load():.0f}% of {b // 1000} kbit/s"
            for b in CAN_BITRATES
        )
        + f" (pickd refuses a cycle above {100 * MAX_BUS_LOAD:.0f}%: the answers must be back within the period).",
        "",
        "| bit rate | SYNC rate | bus load (worst case) | SYNC-to-state round trip median / p99 (ms) | "
        "SYNCs answered by every axis | host work per tick median / p99 (us) | frames received per s |",
        "|---|---|---|---|---|---|---|",
    ]
    for bitrate in CAN_BITRATES:
        rate = CAN_RATE_HZ
        while CanopenSettings(bitrate=bitrate, rate_hz=rate).bus_load() > MAX_BUS_LOAD:
            rate -= 50.0
        r = measure_can(bitrate, seconds, rate)
        lines.append(
            f"| {r['bitrate'] // 1000} kbit/s | {r['rate_hz']:g} Hz | {100 * r['load']:.0f}% | "
            f"{r['rtt_med_ms']:.2f} / {r['rtt_p99_ms']:.2f} | "
            f"{100 * r['answered']:.1f}% of {r['cycles']} | {r['work_med_us']:.0f} / {r['work_p99_us']:.0f} | "
            f"{r['rx_frames_s']:.0f} |"
        )
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--only", choices=("serial", "can"), default=None)
    ap.add_argument("--write-docs", action="store_true")
    args = ap.parse_args()
    if args.only == "can":
        print("\n".join(can_lines(args.seconds)))
        return
    rows = [measure(b, args.seconds) for b in BAUDS]
    lines = [
        "| baud | round trip median / p99 (ms) | sustained state frames/s | line limit (100% of the downlink) | "
        "bytes on the wire per round trip |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['baud']} | {r['rtt_med_ms']:.1f} / {r['rtt_p99_ms']:.1f} | {r['rate_hz']:.0f} | "
            f"{r['budget_hz']:.0f} | {wire.SETPOINT_BYTES} + {wire.STATE_BYTES} |"
        )
    prog = [measure_program(b) for b in BAUDS]
    lines += [
        "",
        "Program mode:",
        "",
        "| baud | poll round trip median / p99 (ms) | poll line limit (Hz) | upload, ms per "
        "point (SETPV, 4 in flight) | a 0.6 s segment at 40 ms per point (16 points) |",
        "|---|---|---|---|---|",
    ]
    for r in prog:
        lines.append(
            f"| {r['baud']} | {r['poll_med_ms']:.1f} / {r['poll_p99_ms']:.1f} | {r['poll_limit_hz']:.0f} | "
            f"{r['point_ms']:.1f} ({r['line_bytes']} + 10 bytes) | {16 * r['point_ms'] / 1000:.2f} s |"
        )
    if args.only is None:
        lines += ["", *can_lines(args.seconds)]
    from bench.docs import publish

    publish("link", f"python -m bench.link --seconds {args.seconds:g} --write-docs", "\n".join(lines), args.write_docs)


if __name__ == "__main__":
    main()
