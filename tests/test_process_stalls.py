"""hal.process_stalls on a real process SIGSTOPped while it waits for a line its reader thread
has not read yet (the program-mode poller's case: the answer sits in the OS's buffer)."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hal.process_stalls import ProcessStalls

ROOT = Path(__file__).resolve().parents[1]

CHILD = r"""
import queue, sys, threading, time
from hal.process_stalls import get_across_stalls
lines = queue.Queue()
threading.Thread(target=lambda: [lines.put(l.strip()) for l in sys.stdin], daemon=True).start()
print("ready", flush=True)
t0 = time.monotonic()
try:
    got = get_across_stalls(lines, float(sys.argv[1]))
except queue.Empty:
    got = "EMPTY"
print(got, round(time.monotonic() - t0, 3), flush=True)
"""


def _waiter(timeout_s: float) -> subprocess.Popen:
    p = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(timeout_s)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    assert p.stdout.readline().strip() == "ready"
    time.sleep(0.05)  # into its wait (a stop before the wait began is no stall of it)
    return p


def _stalled(p: subprocess.Popen, stall_s: float, line: str | None) -> tuple[str, float]:
    os.kill(p.pid, signal.SIGSTOP)
    try:
        if line is not None:
            p.stdin.write(line + "\n")
            p.stdin.flush()
        time.sleep(stall_s)
    finally:
        os.kill(p.pid, signal.SIGCONT)
    out, _ = p.communicate(timeout=10)
    got, elapsed_s = out.split()
    return got, float(elapsed_s)


def test_a_line_sent_while_the_waiter_stood_still_is_read_not_timed_out():
    got, elapsed_s = _stalled(_waiter(0.3), 0.6, "answer")
    assert got == "answer", got
    assert elapsed_s >= 0.6, elapsed_s  # it was stopped all along, and its wait woke after


@pytest.mark.parametrize("stall_s", [0.0, 0.6])
def test_nothing_sent_is_a_timeout_after_one_more_wait_at_most(stall_s):
    p = _waiter(0.3)
    if stall_s:  # stopped 0.05 s into its wait: it woke 0.35 s late, and waited 0.3 s once more
        got, elapsed_s = _stalled(p, stall_s, None)
        assert got == "EMPTY" and 0.05 + stall_s + 0.3 - 0.02 <= elapsed_s <= 0.05 + stall_s + 0.3 + 0.5, elapsed_s
    else:
        out, _ = p.communicate(timeout=10)  # no line: the wait times out on its own
        got, elapsed_s = out.split()
        # not overslept: no second wait (0.2 s and more)
        assert got == "EMPTY" and 0.3 <= float(elapsed_s) < 0.3 + 0.3, elapsed_s


def test_a_stall_is_a_gap_between_reads_longer_than_the_gap():
    s = ProcessStalls(0.05)
    assert not s.read(1.0) and not s.read(1.04)
    assert s.read(1.2) and s.since == 1.2
    assert not s.read(1.21) and s.since == 1.2
