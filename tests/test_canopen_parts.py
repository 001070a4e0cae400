"""The CANopen master's parts on their own, without a bus: the SYNC ledger, the diagnosis of a
stop, the keeper of the cyclic exchange, and the SLCAN receive side on a real pty."""

import os
import threading
import time
from collections import Counter

import numpy as np
import pytest

from firmware_sim.serve import open_raw_pty
from hal.base import HardwareError
from hal.canopen.diagnosis import STOP_CAUSE_SYNCS, Diagnosis
from hal.canopen.keeper import CycleKeeper
from hal.canopen.setup import NodeLink
from hal.canopen.slcan import SlcanBus
from hal.canopen.sync_ledger import SAMPLE_RING, SyncLedger
from mk2spec import canopen as co

PERIOD_S = 0.004


def test_a_state_is_one_syncs_sample_of_every_axis_and_the_ring_forgets_what_it_overwrote():
    ledger = SyncLedger(dof=2, kept=10)
    ledger.sent(1, counter=1, counts=np.array([10, 20]), stamp_ns=0, velocity=np.zeros(2), acceleration=np.zeros(2))
    ledger.sent(
        2, counter=2, counts=np.array([11, 21]), stamp_ns=4_000_000, velocity=np.zeros(2), acceleration=np.zeros(2)
    )
    assert ledger.index_of(2) == 2 and ledger.index_of(3) is None
    ledger.sampled(1, 0, 10)
    ledger.sampled(1, 1, 20)
    ledger.sampled(2, 0, 11)  # axis 1's answer to SYNC 2 still on its way
    assert ledger.complete_sample(2) == 1 and ledger.counts_at(1).tolist() == [10, 20]
    ledger.sampled(2 + SAMPLE_RING, 1, 99)  # a row SAMPLE_RING SYNCs on overwrites SYNC 2's
    assert ledger.complete_sample(2) == 1
    assert ledger.stamp_ns(2) == 4_000_000 and ledger.target(2).tolist() == [11, 21]


def test_targets_older_than_the_kept_span_are_forgotten():
    ledger = SyncLedger(dof=1, kept=3)
    for i in range(1, 6):
        ledger.sent(i, counter=i, counts=np.array([i]), stamp_ns=i, velocity=np.zeros(1), acceleration=np.zeros(1))
    assert ledger.target(2) is None and ledger.target(3).tolist() == [3] and ledger.stamp_ns(1) is None


def test_the_reference_over_skipped_ticks_carries_the_target_on_with_its_feed_forward():
    """CSP: the drives follow the target sent before the SYNC; after a tick 3 periods late they went
    on along it (velocity 144 deg/s), so the reference does too (2.4 deg without it)."""
    rpc = np.array([np.radians(0.001)])
    v = np.radians([144.0])
    ledger = SyncLedger(dof=1, kept=10)
    ledger.sent(5, counter=5, counts=np.array([0]), stamp_ns=0, velocity=v, acceleration=np.zeros(1))
    ledger.sent(
        6, counter=9, counts=np.array([1]), stamp_ns=int(4 * PERIOD_S * 1e9), velocity=v, acceleration=np.zeros(1)
    )
    ref = ledger.reference(6, ip_mode=False, period_s=PERIOD_S, rad_per_count=rpc)
    assert np.degrees(ref[0]) == pytest.approx(144.0 * 3 * PERIOD_S)  # 1.728 deg: three skipped periods
    assert ledger.reference(6, ip_mode=True, period_s=PERIOD_S, rad_per_count=rpc)[0] == pytest.approx(rpc[0])
    assert ledger.reference(5, ip_mode=False, period_s=PERIOD_S, rad_per_count=rpc) is None  # nothing before it


def _node(label: str, sync: int, t: float = 0.0, heartbeat_t: float = 0.0, state_sw: int = 0x27) -> NodeLink:
    n = NodeLink(None, label)
    n.sync, n.t, n.heartbeat_t, n.statusword = sync, t, heartbeat_t, state_sw
    return n


def _diagnosis() -> Diagnosis:
    return Diagnosis(Counter(), lambda node_id: f"node {node_id} (joint {node_id})")


def test_a_nodes_own_emcy_names_it_and_a_stop_with_the_arm_alone_does_not():
    d = _diagnosis()
    d.emcy_received(2, co.EMCY_STOPPED_BY_ARM)
    assert not d.has_cause
    d.emcy_received(3, 0x2310)
    assert d.has_cause
    with pytest.raises(HardwareError, match=r"^canopen: EMCY from node 3 \(joint 3\): 0x2310 "):
        d.diagnose([], [_node("a", 10)], 10)
    assert d.emcy == []


def test_a_silent_node_is_named_once_the_others_answered_three_syncs_it_did_not():
    d = _diagnosis()
    quick_stop = 0x07  # QUICK STOP ACTIVE
    a, b = _node("node 1 (joint 1)", 20, state_sw=quick_stop), _node("node 2 (joint 2)", 18)
    d.diagnose([a], [a, b], 20)  # b is 2 behind: no cause yet
    b.sync = 16
    with pytest.raises(
        HardwareError, match=r"node 2 \(joint 2\) fell silent \(no TPDO for 4 SYNCs\); the others stopped"
    ):
        d.diagnose([a], [a, b], 20)


def test_without_a_cause_the_stop_is_reported_after_the_syncs_it_waits():
    d = _diagnosis()
    a = _node("node 1 (joint 1)", 10, state_sw=0x07)
    for sync in range(10, 10 + STOP_CAUSE_SYNCS):
        a.sync = sync
        d.diagnose([a], [a], sync)
    a.sync = 10 + STOP_CAUSE_SYNCS
    with pytest.raises(HardwareError, match=r"the drives stopped the arm \(QUICK STOP ACTIVE\); no node named a cause"):
        d.diagnose([a], [a], a.sync)


def test_liveness_counts_from_the_hosts_stall_and_tells_a_silent_bus_from_one_lost_heartbeat():
    d = _diagnosis()
    now = 100.0
    a, b = (
        _node("node 1 (joint 1)", 0, t=now - 0.01, heartbeat_t=now - 0.2),
        _node("node 2 (joint 2)", 0, t=now - 0.01, heartbeat_t=now),
    )
    d.check_alive(now, [a, b], [a, b], since=now - 0.05, reply_timeout_s=0.1, heartbeat_timeout_s=0.15)  # stalled host
    with pytest.raises(
        HardwareError, match=r"heartbeat of node 1 \(joint 1\) lost: none for 0.200 s \(consumer time 0.15 s\)"
    ):
        d.check_alive(now, [a, b], [a, b], since=0.0, reply_timeout_s=0.1, heartbeat_timeout_s=0.15)
    a.t = b.t = now - 0.3
    with pytest.raises(HardwareError, match=r"bus silent: no frame from any node for 0.300 s"):
        d.check_alive(now, [a, b], [a, b], since=0.0, reply_timeout_s=0.1, heartbeat_timeout_s=0.15)
    assert d.counts["bus_silent"] == 1 and d.counts["heartbeats_lost"] == 1


def test_a_bus_off_is_the_bus_even_when_the_first_axis_times_out_before_the_last_frame_is_old():
    """The TPDOs of one SYNC arrive over a few ms (in bursts on a loaded host): at the instant the
    first axis passes the reply timeout the others' last frames are younger, yet none answered a
    later SYNC than it did. That is the bus, not node 1; a node silent alone is node 1."""
    d = _diagnosis()
    now, last_sync = 100.0, 40
    axes = [_node(f"node {i} (joint {i})", 0, t=now - 0.101 + 0.003 * (i - 1), heartbeat_t=now) for i in range(1, 4)]
    for i, ax in enumerate(axes):
        ax.sync = last_sync - (i == 2)  # the last axis's TPDO of that SYNC was lost with the bus
    with pytest.raises(HardwareError, match=r"bus silent: no frame from any node for 0.095 s"):
        d.check_alive(now, axes, axes, since=0.0, reply_timeout_s=0.1, heartbeat_timeout_s=0.15)
    for ax in axes[1:]:  # node 1 fell silent alone: the others answered 25 SYNCs after its last
        ax.sync, ax.t = last_sync + 25, now - 0.002
    with pytest.raises(HardwareError, match=r"no TPDO from node 1 \(joint 1\) for 0.101 s \(timeout 0.1 s\)"):
        d.check_alive(now, axes, axes, since=0.0, reply_timeout_s=0.1, heartbeat_timeout_s=0.15)
    assert d.counts["bus_silent"] == 1 and d.counts["timeouts"] == 1


def test_a_keeper_started_again_leaves_one_running_and_a_stopped_one_sends_no_more():
    sent: list[int] = []
    lock = threading.Lock()

    def cycle(stopped):
        with lock:
            if not stopped.is_set():
                sent.append(threading.get_ident())

    keeper = CycleKeeper(250.0, cycle)
    keeper.start()
    keeper.start()
    time.sleep(0.1)
    with lock:
        recent = sent[-10:]
    keepers = [t for t in threading.enumerate() if t.name == "canopen-keeper"]
    assert keeper.running and len(recent) == 10 and len(set(recent)) == 1 and len(keepers) == 1  # the first ended
    keeper.stop()
    with lock:
        n = len(sent)
    time.sleep(0.05)
    assert not keeper.running and len(sent) == n


def test_a_line_from_the_adapter_that_is_no_frame_is_dropped_and_told_and_the_frames_around_it_count():
    """On a real pty, the test as the adapter: a frame cut short (python-can's parse raised
    IndexError on it, which ended the receive thread) and two joined (ValueError) between good ones."""
    master, slave, name = open_raw_pty()
    garbled: list[str] = []
    bus = SlcanBus(name, tty_baudrate=115200, bitrate=1_000_000, sleep_after_open=0, on_garbled=garbled.append)
    try:
        os.write(master, b"t1812270A\rt18\rt1812270t18227\rt1812270C\r")
        got = [bus.recv(0.5) for _ in range(2)]
        assert [bytes(m.data) for m in got] == [b"\x27\x0a", b"\x27\x0c"]
        assert all(m.arbitration_id == 0x181 for m in got)
        assert len(garbled) == 2 and "index out of range" in garbled[0] and "hex" in garbled[1], garbled
    finally:
        bus.shutdown()
        os.close(master)
        os.close(slave)
