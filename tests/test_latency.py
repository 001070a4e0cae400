"""daemon/rt/latency.py: the PM QoS request of the real-time process."""

from daemon.rt.latency import CpuLatencyHold


def test_the_cpu_latency_request_is_held_while_the_object_lives_or_says_why_not(tmp_path):
    """/dev/cpu_dma_latency's protocol: a 32-bit value written to the open device, held until it is
    closed (a plain file stands in for the device here; a missing one is the reason given)."""
    dev = tmp_path / "cpu_dma_latency"
    dev.write_bytes(b"")
    hold = CpuLatencyHold(0, device=str(dev))
    assert hold.held and hold.describe == "held at 0 us" and dev.read_bytes() == b"\x00\x00\x00\x00"
    hold.release()
    assert not hold.held
    missing = CpuLatencyHold(0, device=str(tmp_path / "absent"))
    assert not missing.held and missing.describe == "not held (No such file or directory)"
