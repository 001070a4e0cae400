"""A short reliability campaign in CI (issue #16): bench.soak's picks with every kind of fault,
invariants from the records and the processes. The full campaign and its figures:
docs/reliability.md."""

from __future__ import annotations

import pytest

from tests.support.soak import FAULTS, run

# Alone (after the two-worker run): the program soak's line noise beside another rig once ended a
# clean pick in LATE POINT (docs/reliability.md); the sim soak on the two workers took 66 s instead
# of 33 s (CI at 1654349), the whole run no shorter.
pytestmark = [pytest.mark.soak, pytest.mark.alone]


# One round of faults per mode (fault_every 2: each kind once, a clean pick between); the rounds
# after the first repeat the same kinds in another order, which bench.soak's campaign does.
@pytest.mark.long
@pytest.mark.parametrize("mode, picks", [("sim", 14), ("program", 16)])
def test_a_short_soak_with_every_kind_of_fault(tmp_path, mode, picks):
    r = run(picks, mode, seed=7, fault_every=2, work=tmp_path / mode)
    assert r["violations"] == [], r["violations"]
    # A machine's stall (a tick > 10 ms late in the record) may stretch a pick, but not most of them:
    # the loop itself slow or blocking would stall every pick.
    assert len(r["stalled"]) <= max(1, r["done"] // 5), r["stalled"]
    for kind in FAULTS[mode]:
        assert r["injected"].get(kind, 0) >= 1, (kind, r["injected"])
        assert r["survived"].get(kind, 0) == r["injected"][kind], (kind, r)
    assert r["orphans"] == 0 and r["records"] >= picks - 2
    if mode == "sim":  # the stop invariant did run (program mode: a lost link leaves no state after the fault)
        assert r["stops_checked"] >= 1 and 0 < r["stop_s_max"] < 2.0, r
    assert r["done"] >= picks // 2 - 2 and r["error_max"] <= 0.03
