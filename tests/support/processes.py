"""pickd and the simulated hardware as real processes, as the hardware-in-the-loop tests and the
reliability campaign (bench/soak.py) run them."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from daemon.cli.client import Client, DaemonUnreachable

BIN = Path(sys.executable).parent


class DaemonProcess:
    def __init__(self, tmp: Path, extra_args: list[str] | None = None, config: str | None = None):
        self.tmp = Path(tmp)
        self.socket = self.tmp / "pickd.sock"
        self.records = self.tmp / "records"
        self.log_path = self.tmp / "pickd.log"
        self.state = self.tmp / "state"
        args = [
            str(BIN / "pickd"),
            "--socket",
            str(self.socket),
            "--record-dir",
            str(self.records),
            "--state-dir",
            str(self.state),
        ]
        if config is not None:
            cfg = self.tmp / "pickd.toml"
            cfg.write_text(config)
            args += ["--config", str(cfg)]
        self._log = open(self.log_path, "ab")  # a restarted pickd (bench.soak) appends
        self.proc = subprocess.Popen(
            args + (extra_args or []),
            stdout=self._log,
            stderr=subprocess.STDOUT,
            env=dict(os.environ, PICKD_SOCKET=str(self.socket)),
        )
        deadline = time.monotonic() + 60
        while True:
            if self.proc.poll() is not None:
                raise RuntimeError(f"pickd exited with {self.proc.returncode}: {self.log_path.read_text()}")
            try:
                Client(self.socket, timeout_s=5).close()
                break
            except DaemonUnreachable:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.05)

    def rt_pid(self) -> int:
        """The real-time process's pid (it runs the tick and owns the HAL)."""
        with self.client() as c:
            return int(c.call("status")["loop"]["pid"])

    def client(self) -> Client:
        return Client(self.socket)

    def pickctl(self, *args: str, timeout: float = 120) -> subprocess.CompletedProcess:
        return subprocess.run(
            [str(BIN / "pickctl"), *args, "--socket", str(self.socket)], capture_output=True, text=True, timeout=timeout
        )

    def log_events(self) -> list[dict]:
        out = []
        for line in self.log_path.read_text().splitlines():
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                pass
        return out

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 30) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._log.close()
        return self.proc.returncode


def point_link(link: Path, device: str | None) -> None:
    """A stable device name, as udev's /dev/serial/by-id gives: `link` made to point at `device`
    in one step (a rename over it), or removed (None) as udev removes it with its device. Never a
    name left pointing at a freed /dev/pts/N: the next pty opened anywhere on the machine (a test
    on the other worker) takes that number, and a host reopening the stale name would talk to it."""
    if device is None:
        link.unlink(missing_ok=True)
        return
    fresh = link.with_name(link.name + ".new")
    fresh.unlink(missing_ok=True)
    fresh.symlink_to(device)
    os.replace(fresh, link)


class FirmwareProcess:
    """`python -m firmware_sim TRANSPORT FLAGS...` as a real process; `device` is the path it prints
    on its first line (`PTY /dev/pts/N`, `SLCAN /dev/pts/N`)."""

    def __init__(self, transport: str, kind: str, *flags: str):
        # Its stderr to a file, not a pipe nobody reads (a full pipe would block it mid-run): a
        # test's failure message can quote it (stderr_text) before `stop` removes it.
        self._err = tempfile.NamedTemporaryFile(prefix="firmware_sim-", suffix=".err", delete=False)
        self.stderr_path = Path(self._err.name)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "firmware_sim", transport, *flags],
            stdout=subprocess.PIPE,
            stderr=self._err,
            text=True,
        )
        printed, self.device = self.proc.stdout.readline().split()
        assert printed == kind and self.device.startswith("/dev/"), self.stderr_path.read_text()

    def stderr_text(self) -> str:
        return self.stderr_path.read_text(errors="replace") if self.stderr_path.exists() else ""

    def stop(self) -> None:
        self.proc.kill()
        self.proc.wait()
        self._err.close()
        self.stderr_path.unlink(missing_ok=True)


def wait_status(client, done, timeout_s: float = 20.0) -> dict:
    """pickd's status once `done(status)` holds (asserted within `timeout_s`)."""
    deadline = time.monotonic() + timeout_s
    while not done(st := client.call("status")):
        assert time.monotonic() < deadline, st
        time.sleep(0.02)
    return st


# The simulated firmware's transports with pickd's configuration for each (shipped defaults).
MK2_STREAM_CONFIG = '[hal]\nbackend = "mk2"\n[hal.mk2]\nurl = "{dev}"\nbaud = 115200\n[loop]\nrate_hz = 200\n'
CANOPEN_CONFIG = '[hal]\nbackend = "canopen"\n[hal.canopen]\ninterface = "slcan"\nchannel = "{dev}"\n'
MK2_PROGRAM_CONFIG = '[hal]\nbackend = "mk2"\n[hal.mk2]\nurl = "{dev}"\nbaud = 9600\nmode = "program"\n'
RIGS = {
    "mk2-stream": ("--pty", "PTY", MK2_STREAM_CONFIG),
    "canopen": ("--can-slcan", "SLCAN", CANOPEN_CONFIG),
    "mk2-program": ("--pty", "PTY", MK2_PROGRAM_CONFIG),
}


@contextlib.contextmanager
def pickd_on(tmp_path: Path, backend: str):
    """pickd on `backend` ("sim": its own simulated MK2; else a RIGS entry on firmware_sim),
    IDLE: (the daemon, a client)."""
    fw = None if backend == "sim" else FirmwareProcess(*RIGS[backend][:2])
    try:
        config = None if fw is None else RIGS[backend][2].format(dev=fw.device)
        d = DaemonProcess(tmp_path, config=config)
        try:
            with d.client() as c:
                wait_status(c, lambda s: s["state"] == "IDLE")
                yield d, c
        finally:
            d.stop()
    finally:
        if fw is not None:
            fw.stop()
