"""The host's side of the drive's buffer (hal.row_feed): only what the drive does not hold yet."""

import numpy as np

from hal import JointCommand
from hal.row_feed import RowFeed

STEP_NS = 4_000_000


def _rows(n, offset=0.0):
    rows = np.zeros((n, 15))
    rows[:, 0] = offset + np.arange(n) * 0.01
    rows[:, 5] = 2.5
    return rows


def _cmd(rows, k, ahead):
    """Tick k of a motion whose rows are `rows`: its setpoint and `ahead` rows after it."""
    r = rows[k]
    return JointCommand(r[:5], r[5:10], r[10:], k * STEP_NS, rows[k + 1 : k + 1 + ahead], STEP_NS)


def test_a_motion_running_as_planned_sends_one_new_row_a_tick():
    rows, feed = _rows(100), RowFeed()
    first = feed.update(_cmd(rows, 0, 10))
    assert first.first_stamp_ns == 0 and first.step_ns == STEP_NS and np.array_equal(first.rows, rows[:11])
    second = feed.update(_cmd(rows, 1, 10))
    assert second.first_stamp_ns == 11 * STEP_NS and np.array_equal(second.rows, rows[11:12])
    later = feed.update(_cmd(rows, 5, 10))  # three ticks skipped (a stall): their rows, now due
    assert later.first_stamp_ns == 12 * STEP_NS and np.array_equal(later.rows, rows[12:16])
    sent = [feed.update(_cmd(rows, k, 10)) for k in range(6, 96)]
    assert all(len(u.rows) == 1 for u in sent[:84]) and sent[83].first_stamp_ns == 99 * STEP_NS
    assert not any(len(u.rows) for u in sent[84:])  # the window shrinks at the end: nothing new past it


def test_a_change_of_mind_replaces_the_drives_rows_from_where_it_differs():
    rows, feed = _rows(100), RowFeed()
    feed.update(_cmd(rows, 0, 10))
    other = rows.copy()
    other[4:, 0] += 0.5  # a new motion from row 4 on
    update = feed.update(_cmd(other, 1, 10))
    assert update.first_stamp_ns == 4 * STEP_NS and np.array_equal(update.rows, other[4:12])


def test_a_setpoint_without_look_ahead_goes_alone_and_the_next_window_goes_whole():
    rows, feed = _rows(100), RowFeed()
    feed.update(_cmd(rows, 0, 10))
    alone = feed.update(JointCommand(rows[1, :5], rows[1, 5:10], rows[1, 10:], STEP_NS))
    assert alone.step_ns == 0 and alone.rows.shape == (1, 15)
    whole = feed.update(_cmd(rows, 2, 10))
    assert whole.first_stamp_ns == 2 * STEP_NS and len(whole.rows) == 11
    feed.forget()  # the drive was reset
    assert len(feed.update(_cmd(rows, 3, 10)).rows) == 11
