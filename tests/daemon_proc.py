"""pickd as a real process for hardware-in-the-loop tests (bench.processes, shared with the campaign)."""

from bench.processes import BIN, DaemonProcess, FirmwareProcess

__all__ = ["BIN", "DaemonProcess", "FirmwareProcess"]
