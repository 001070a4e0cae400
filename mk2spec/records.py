"""Position records to interpolation rows: what a drive in interpolated position mode makes of the
positions a host stamps onto its clock (CiA 402's 0x60C1 data records; the MK2 stream's buffered
frames).

A record is the joints' positions at one stamp; records lie `record_step_s` apart. The drive's
buffer (mk2spec.row_buffer) wants rows [q, q', q''] that it carries forward with their velocity and
acceleration. Positions alone suffice for the paper's profiles, which are piecewise quadratic in
time (eqs. 11-12, 15-18):

- rows one record apart (`sub = 1`): the parabola through each record and its neighbours,

      q'_k = (p_{k+1} - p_{k-1}) / 2h,   q''_k = (p_{k+1} - 2 p_k + p_{k-1}) / h^2,

  exact on a quadratic piece, and carried forward from p_k it lands on p_{k+1};
- rows `sub` to a record (records further apart than the drive's rows, to save the line's bytes):
  the cubic Hermite segment between records k and k+1 with the same central differences as its
  tangents (Catmull-Rom), sampled at the rows. It reproduces a quadratic exactly; where an
  acceleration switch falls between records its error is at most 0.041 |jump of q''| h^2
  (0.01 deg for a 600 deg/s^2 jump at h = 20 ms).

Ends: before the first record the positions are continued linearly (the drive's first row has no
acceleration); after the last, the last difference is kept, so a tail of equal records (the arm
held at its goal) is a row at rest, which the buffer holds, and a tail still moving is one the
buffer brakes from (mk2spec.row_buffer).
"""

from __future__ import annotations

import numpy as np


def _padded(p: np.ndarray, before: np.ndarray | None) -> np.ndarray:
    """p with one record before (`before`, else continued linearly) and one after (continued
    linearly, so the last difference holds)."""
    if p.shape[0] == 1:
        head = p[0] if before is None else before
        return np.vstack((head, p, p[-1]))
    head = 2.0 * p[0] - p[1] if before is None else before
    return np.vstack((head, p, 2.0 * p[-1] - p[-2]))


def rows_from_records(
    positions_rad: np.ndarray, record_step_s: float, sub: int = 1, before_rad: np.ndarray | None = None
) -> np.ndarray:
    """Rows [q, q', q''] (rad, rad/s, rad/s^2), `record_step_s / sub` apart, from the first record
    to the last (the last record's own row included): (n - 1) * sub + 1 rows for n records.
    `before_rad`: the record before the first, where the drive holds it."""
    p = np.asarray(positions_rad, dtype=float)
    if p.ndim != 2 or p.shape[0] == 0:
        raise ValueError(f"records: expected an (n, dof) array of positions, got shape {p.shape}")
    if not record_step_s > 0 or sub < 1:
        raise ValueError(f"records: step {record_step_s} s, {sub} rows per record: both must be positive")
    h = record_step_s
    x = _padded(p, before_rad)
    tangent = (x[2:] - x[:-2]) / (2.0 * h)  # at every record
    if sub == 1:
        curvature = (x[2:] - 2.0 * x[1:-1] + x[:-2]) / (h * h)
        return np.hstack((p, tangent, curvature))
    n, d = p.shape
    s = np.arange(sub) / sub  # the rows' places within a segment, 0 <= s < 1
    h00, h10, h01, h11 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2
    d00, d10, d01, d11 = 6 * s**2 - 6 * s, 3 * s**2 - 4 * s + 1, -6 * s**2 + 6 * s, 3 * s**2 - 2 * s
    c00, c10, c01, c11 = 12 * s - 6, 6 * s - 4, -12 * s + 6, 6 * s - 2
    p0, p1 = p[:-1, None, :], p[1:, None, :]
    m0, m1 = tangent[:-1, None, :] * h, tangent[1:, None, :] * h

    def mix(a, b, c, e):
        return a[None, :, None] * p0 + b[None, :, None] * m0 + c[None, :, None] * p1 + e[None, :, None] * m1

    q = mix(h00, h10, h01, h11)
    dq = mix(d00, d10, d01, d11) / h
    ddq = mix(c00, c10, c01, c11) / (h * h)
    rows = np.concatenate((q, dq, ddq), axis=2).reshape((n - 1) * sub, 3 * d)
    last = np.concatenate((p[-1], tangent[-1], np.zeros(d)))
    return np.vstack((rows, last))
