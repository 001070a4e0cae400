"""The master's ledger of the cyclic exchange: what was sent with each SYNC (the targets, the
tick's stamp and feed-forward) and what every axis's TPDO answered to it, so a state is one SYNC's
sample of every axis, compared with what the drives followed at that SYNC.

SYNCs are numbered by their index since the stream began; the counter a SYNC carries (1..240,
the loop's tick count) names its index for the TPDOs that echo it (0x2002)."""

from __future__ import annotations

import numpy as np

SAMPLE_RING = 64  # the last SYNCs' TPDO positions, per axis


class SyncLedger:
    def __init__(self, dof: int, kept: int) -> None:
        # As many SYNCs kept as the TPDO timeout spans: a state that old still pairs with the target
        # it answers (stale positions against stale targets), so the timeout names it, not a
        # following error.
        self._kept = kept
        self._targets: dict[int, np.ndarray] = {}  # sync index -> the counts sent with it
        # sync index -> (its tick's stamp ns, the velocity and acceleration feed-forward sent with it)
        self._motion: dict[int, tuple[int, np.ndarray, np.ndarray]] = {}
        self._index_of_counter: dict[int, int] = {}
        # written by the receive thread (one row per SYNC index, one column per axis), read by the tick
        self._ring_counts = np.zeros((SAMPLE_RING, dof), dtype=np.int64)
        self._ring_index = np.full((SAMPLE_RING, dof), -1, dtype=np.int64)

    def restart(self, sync_index: int, counts: np.ndarray) -> None:
        """A new stream (set-up): the drives hold `counts` at `sync_index`; nothing else sent."""
        self._targets = {sync_index: counts}
        self._motion = {}

    def sent(self, sync_index: int, counter: int, counts: np.ndarray, stamp_ns: int, velocity, acceleration) -> None:
        """The SYNC `sync_index` (carrying `counter`) goes out with these targets: noted before it
        is sent (a TPDO answering it may come back before the send returns)."""
        self._targets[sync_index] = counts
        self._motion[sync_index] = (stamp_ns, velocity, acceleration)
        self._targets.pop(sync_index - self._kept, None)
        self._motion.pop(sync_index - self._kept, None)
        self._index_of_counter[counter] = sync_index  # unique over 240 SYNCs, ~1 s

    def index_of(self, counter: int) -> int | None:
        """The SYNC index a TPDO's echoed counter names (None: one not sent in this stream)."""
        return self._index_of_counter.get(counter)

    def sampled(self, index: int, axis: int, position_counts: int) -> None:
        """An axis's TPDO answered SYNC `index` with this position (the receive thread)."""
        row = index % SAMPLE_RING
        self._ring_counts[row, axis] = position_counts
        self._ring_index[row, axis] = index

    def complete_sample(self, newest: int) -> int | None:
        """The newest SYNC index, from `newest` back over a few, that every axis's TPDO answered."""
        for index in range(newest, max(newest - 8, -1), -1):
            if (self._ring_index[index % SAMPLE_RING] == index).all():
                return index
        return None

    def counts_at(self, index: int) -> np.ndarray:
        """Every axis's position at SYNC `index` (one complete_sample named)."""
        return self._ring_counts[index % SAMPLE_RING].copy()

    def stamp_ns(self, index: int) -> int | None:
        """The stamp of the tick that sent SYNC `index`, if it is still kept."""
        sent = self._motion.get(index)
        return None if sent is None else sent[0]

    def target(self, index: int) -> np.ndarray | None:
        return self._targets.get(index)

    def reference(self, index: int, ip_mode: bool, period_s: float, rad_per_count) -> np.ndarray | None:
        """What the drives followed at SYNC `index`, to compare its TPDOs' positions with. In
        interpolated position mode, the row of the SYNC's own tick (the drive's buffer held it). In
        CSP, the target sent before it (a CSP drive applies each target one period on); where the
        loop skipped ticks between the two (a late tick: the SYNC counter jumps by the gap), the
        drives went on along that target's motion for the periods skipped (firmware_sim.stream:
        they extrapolate over the gap the counter shows), so the target is carried on with its
        velocity and acceleration feed-forward over them. Without that, a late tick showed as a
        following error of the skipped periods times the speed (2.4 deg at 144 deg/s, 3 periods)."""
        if ip_mode:
            counts = self._targets.get(index)
            return None if counts is None else counts * rad_per_count
        counts = self._targets.get(index - 1)
        if counts is None:
            return None
        ref = counts * rad_per_count
        before, after = self._motion.get(index - 1), self._motion.get(index)
        if before is not None and after is not None:
            skipped_s = (after[0] - before[0]) * 1e-9 - period_s
            if skipped_s > 0.5 * period_s:
                ref = ref + before[1] * skipped_s + 0.5 * before[2] * skipped_s * skipped_s
        return ref
