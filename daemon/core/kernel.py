"""The certified distance kernel: the robot's capsules against the scene's convex obstacles,
spheres, clouds' occupied voxels (daemon.core.field_kernel) and each other, for many
configurations per call (compiled with numba).

Every distance it reports is a lower bound of the true one (never above python-fcl's), and it is
exact wherever it matters: between a segment (a capsule's axis) and a convex polytope the
distance is max over unit directions u of  min_x u.x - max_y u.y  (x on the segment, y in the
polytope; separating-plane duality), and any single u gives a lower bound. The kernel tries the
polytope's face normals first; when that already shows the pair farther than `exact_beyond_m`
it stops there (a far pair needs no exact value, only a valid one). Otherwise it also tries, for
every edge of the polytope, the direction between the closest points of the segment and that
edge: the true closest pair lies on a face (a face normal) or on an edge or vertex (that edge's
direction), so the maximum is the exact distance. Spheres and capsule pairs are exact in closed
form (point-segment and segment-segment distances).

Scene data are flat arrays built once per collision world (`KernelScene`); the robot's capsule
axes come from forward kinematics for a whole batch of configurations (`segments`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from daemon.core.field_kernel import flatten_fields, segment_cubes, segment_field
from daemon.core.swept import swept_edges, swept_planes, swept_vertices

_EPS = 1e-12
# A cloud constraint read exactly (field_kernel.segment_cubes) is lowered by this: fcl's GJK, the
# reference that re-certifies every path, is about a micrometre either way at the margin's edge.
CUBES_TOLERANCE_M = 2e-6


@njit(cache=True, fastmath=False)
def _closest_params(p0, d0, p1, d1):
    """Parameters s, t in [0, 1] of the closest points of segments p0 + s d0 and p1 + t d1."""
    r0 = p0[0] - p1[0]
    r1 = p0[1] - p1[1]
    r2 = p0[2] - p1[2]
    a = d0[0] * d0[0] + d0[1] * d0[1] + d0[2] * d0[2]
    e = d1[0] * d1[0] + d1[1] * d1[1] + d1[2] * d1[2]
    f = d1[0] * r0 + d1[1] * r1 + d1[2] * r2
    if a <= _EPS and e <= _EPS:
        return 0.0, 0.0
    if a <= _EPS:
        return 0.0, min(max(f / e, 0.0), 1.0)
    c = d0[0] * r0 + d0[1] * r1 + d0[2] * r2
    if e <= _EPS:
        return min(max(-c / a, 0.0), 1.0), 0.0
    b = d0[0] * d1[0] + d0[1] * d1[1] + d0[2] * d1[2]
    denom = a * e - b * b
    s = min(max((b * f - c * e) / denom, 0.0), 1.0) if denom > _EPS else 0.0
    t = (b * s + f) / e
    if t < 0.0:
        t = 0.0
        s = min(max(-c / a, 0.0), 1.0)
    elif t > 1.0:
        t = 1.0
        s = min(max((b - c) / a, 0.0), 1.0)
    return s, t


@njit(cache=True)
def _segment_segment(p0, d0, p1, d1) -> float:
    s, t = _closest_params(p0, d0, p1, d1)
    x = p0[0] + s * d0[0] - p1[0] - t * d1[0]
    y = p0[1] + s * d0[1] - p1[1] - t * d1[1]
    z = p0[2] + s * d0[2] - p1[2] - t * d1[2]
    return math.sqrt(x * x + y * y + z * z)


@njit(cache=True)
def _direction_bound(ux, uy, uz, a, b, verts, v0, v1) -> float:
    """min over the segment [a, b] of u.x minus the polytope's support in u (u need not be unit:
    the caller divides by |u|)."""
    sa = ux * a[0] + uy * a[1] + uz * a[2]
    sb = ux * b[0] + uy * b[1] + uz * b[2]
    lo = sa if sa < sb else sb
    h = -1e300
    for i in range(v0, v1):
        w = ux * verts[i, 0] + uy * verts[i, 1] + uz * verts[i, 2]
        if w > h:
            h = w
    return lo - h


@njit(cache=True)
def _segment_polytope(a, b, verts, v0, v1, planes, f0, f1, edges, e0, e1, exact_beyond) -> float:
    best = -1e300
    for f in range(f0, f1):
        n0, n1, n2, off = planes[f, 0], planes[f, 1], planes[f, 2], planes[f, 3]
        sa = n0 * a[0] + n1 * a[1] + n2 * a[2] - off
        sb = n0 * b[0] + n1 * b[1] + n2 * b[2] - off
        s = sa if sa < sb else sb
        if s > best:
            best = s
    if best > exact_beyond:
        return best
    d = np.empty(3)
    de = np.empty(3)
    pe = np.empty(3)
    d[0], d[1], d[2] = b[0] - a[0], b[1] - a[1], b[2] - a[2]
    for k in range(e0, e1):
        i, j = edges[k, 0], edges[k, 1]
        pe[0], pe[1], pe[2] = verts[i, 0], verts[i, 1], verts[i, 2]
        de[0], de[1], de[2] = verts[j, 0] - pe[0], verts[j, 1] - pe[1], verts[j, 2] - pe[2]
        s, t = _closest_params(a, d, pe, de)
        ux = a[0] + s * d[0] - pe[0] - t * de[0]
        uy = a[1] + s * d[1] - pe[1] - t * de[1]
        uz = a[2] + s * d[2] - pe[2] - t * de[2]
        norm = math.sqrt(ux * ux + uy * uy + uz * uz)
        if norm < 1e-12:
            continue
        val = _direction_bound(ux, uy, uz, a, b, verts, v0, v1) / norm
        if val > best:
            best = val
    return best


@njit(cache=True)
def _constraint_distance(m, a_all, b_all, geometry, exact_beyond, d0, d1) -> float:
    """The distance of constraint m (kind 0 capsule-polytope, 1 capsule-sphere, 2 capsule-capsule,
    3 capsule-cloud) for one configuration's capsule axes a_all, b_all (capsules, 3); d0, d1
    scratch (3,)."""
    cap_r, kind, cap, other, verts, vrange, planes, frange, edges, erange, spheres = geometry[:11]
    field_flat, field_occ, field_meta, exact_below = geometry[11:]
    k = cap[m]
    a = a_all[k]
    b = b_all[k]
    if kind[m] == 3:
        bound = segment_field(a, b, field_flat, field_meta, other[m], exact_beyond + cap_r[k]) - cap_r[k] - 1e-12
        if bound >= exact_below:
            return bound
        # Inside the margin by the field's bound: the cubes' own distance (less fcl's precision,
        # so that the reference that re-certifies never reads less than the certificate).
        exact = (
            segment_cubes(a, b, field_occ, field_meta, other[m], 2.0 * exact_below + cap_r[k])
            - cap_r[k]
            - CUBES_TOLERANCE_M
        )
        return max(bound, exact)
    if kind[m] == 0:
        o = other[m]
        dist = _segment_polytope(
            a,
            b,
            verts,
            vrange[o, 0],
            vrange[o, 1],
            planes,
            frange[o, 0],
            frange[o, 1],
            edges,
            erange[o, 0],
            erange[o, 1],
            exact_beyond + cap_r[k],
        )
        return dist - cap_r[k] - 1e-12  # float round-off: a lower bound stays one
    d0[0], d0[1], d0[2] = b[0] - a[0], b[1] - a[1], b[2] - a[2]
    if kind[m] == 1:
        o = other[m]
        d1[0], d1[1], d1[2] = 0.0, 0.0, 0.0
        return _segment_segment(a, d0, spheres[o, :3], d1) - cap_r[k] - spheres[o, 3] - 1e-12
    j = other[m]
    c = a_all[j]
    e = b_all[j]
    d1[0], d1[1], d1[2] = e[0] - c[0], e[1] - c[1], e[2] - c[2]
    return _segment_segment(a, d0, c, d1) - cap_r[k] - cap_r[j] - 1e-12


@njit(cache=True)
def _distances(seg_a, seg_b, geometry, exact_beyond, out):
    """out[n, m]: the distance of constraint m in configuration n."""
    d0 = np.empty(3)
    d1 = np.empty(3)
    for n in range(seg_a.shape[0]):
        for m in range(out.shape[1]):
            out[n, m] = _constraint_distance(m, seg_a[n], seg_b[n], geometry, exact_beyond, d0, d1)
    return out


@njit(cache=True)
def _certify(c0, c1, c2, beta, margin, need, min_step, early, chain, geometry, exact_beyond, lams, used, dists):
    """The grid certificate of the curve q(lam) = c0 + c1 lam + c2 lam^2, lam in [0, 1]
    (daemon.core.line_validator), depth first from lam = 0, lazily per constraint.

    An interval [l, r] is certified for constraint c when d_c(l) + d_c(r) - beta_c (r - l) >= need;
    a constraint certified on an interval is not evaluated again inside it; an interval with a
    constraint left is halved (until `min_step`), its midpoint evaluated for those constraints
    only. A sample inside `margin` for an evaluated constraint blocks the curve there; the part
    before it is then still certified, to report how far the curve is free, unless `early` (the
    answer is "blocked" at once, lambda_free the certified part so far).

    Returns (free, lambda_free, lambda_contact, contact constraint, its distance, samples): the
    samples are lams[:samples], used[s, c] whether constraint c was evaluated at sample s and
    dists[s, c] its distance: for every c, consecutive samples where it was evaluated are the
    ends of the intervals that certify it (the certificate a reference engine can check again).
    """
    rx, offset, cap_frame, cap_from, cap_to = chain
    n_con = beta.shape[0]
    dof = c0.shape[0]
    cap = lams.shape[0]
    q = np.empty((1, dof))
    seg_a = np.empty((1, cap_frame.shape[0], 3))
    seg_b = np.empty((1, cap_frame.shape[0], 3))
    d0 = np.empty(3)
    d1 = np.empty(3)
    depth = 64
    st_r = np.empty(depth, dtype=np.int64)  # pending intervals: right end's sample, active set
    st_act = np.empty((depth, n_con), dtype=np.bool_)
    act = np.ones(n_con, dtype=np.bool_)
    sp = 0
    n = 0
    for lam in (0.0, 1.0):
        for j in range(dof):
            q[0, j] = c0[j] + lam * (c1[j] + lam * c2[j])
        _segments(q, rx, offset, cap_frame, cap_from, cap_to, seg_a, seg_b)
        lams[n] = lam
        for m in range(n_con):
            used[n, m] = True
            dists[n, m] = _constraint_distance(m, seg_a[0], seg_b[0], geometry, exact_beyond, d0, d1)
        n += 1
    worst = -1
    for m in range(n_con):
        if dists[0, m] < margin and (worst < 0 or dists[0, m] < dists[0, worst]):
            worst = m
    if worst >= 0:
        return False, 0.0, 0.0, worst, dists[0, worst], n
    blocked = -1  # the first sample found inside the margin
    block_c = -1
    for m in range(n_con):
        if dists[1, m] < margin and (block_c < 0 or dists[1, m] < dists[1, block_c]):
            block_c = m
    if block_c >= 0:
        blocked = 1
    left, right = 0, 1
    while True:
        width = lams[right] - lams[left]
        any_left = False
        for m in range(n_con):
            if act[m]:
                if dists[left, m] + dists[right, m] - beta[m] * width >= need:
                    act[m] = False
                else:
                    any_left = True
        if not any_left:  # [left, right] certified
            if right == blocked:
                return False, lams[left], lams[blocked], block_c, dists[blocked, block_c], n
            if sp == 0:
                return True, 1.0, 1.0, -1, 0.0, n
            sp -= 1
            left, right = right, st_r[sp]
            act[:] = st_act[sp]
            continue
        if 0.5 * width < min_step or n >= cap or sp >= depth:  # cannot be certified: blocked at its start
            worst = -1
            for m in range(n_con):
                if act[m] and (worst < 0 or dists[left, m] < dists[left, worst]):
                    worst = m
            return False, lams[left], lams[left], worst, dists[left, worst], n
        mid = 0.5 * (lams[left] + lams[right])
        for j in range(dof):
            q[0, j] = c0[j] + mid * (c1[j] + mid * c2[j])
        _segments(q, rx, offset, cap_frame, cap_from, cap_to, seg_a, seg_b)
        lams[n] = mid
        low = -1
        for m in range(n_con):
            used[n, m] = act[m]
            if act[m]:
                d = _constraint_distance(m, seg_a[0], seg_b[0], geometry, exact_beyond, d0, d1)
                dists[n, m] = d
                if d < margin and (low < 0 or d < dists[n, low]):
                    low = m
        if low >= 0 and early:
            return False, lams[left], mid, low, dists[n, low], n + 1
        if low >= 0:  # blocked here: only what lies before it matters now
            blocked, block_c, sp = n, low, 0
        else:
            st_r[sp] = right
            st_act[sp] = act
            sp += 1
        right = n
        n += 1


@njit(cache=True)
def _segments(q, rx, offset, cap_frame, cap_from, cap_to, seg_a, seg_b):
    """Forward kinematics (modified DH, mk2spec.robot.kinematics) straight to the capsules'
    axes: frame i = frame i-1 . RotX(alpha) TransX(a) RotZ(theta) TransZ(d), `rx` the constant
    RotX(alpha) per joint, `offset` RotX(alpha) (a, 0, d)."""
    n_cfg, dof = q.shape
    rot = np.empty((dof + 1, 3, 3))
    pos = np.empty((dof + 1, 3))
    for n in range(n_cfg):
        for r in range(3):
            pos[0, r] = 0.0
            for c in range(3):
                rot[0, r, c] = 1.0 if r == c else 0.0
        for i in range(dof):
            ct, st = math.cos(q[n, i]), math.sin(q[n, i])
            for r in range(3):
                pos[i + 1, r] = (
                    pos[i, r] + rot[i, r, 0] * offset[i, 0] + rot[i, r, 1] * offset[i, 1] + rot[i, r, 2] * offset[i, 2]
                )
            for r in range(3):
                # local = rx[i] . RotZ(theta): columns (rx[:,0] ct + rx[:,1] st, -rx[:,0] st + rx[:,1] ct, rx[:,2])
                l0 = rx[i, r, 0] * ct + rx[i, r, 1] * st
                l1 = -rx[i, r, 0] * st + rx[i, r, 1] * ct
                l2 = rx[i, r, 2]
                rot[i + 1, r, 0] = l0  # the local rotation, for the product below
                rot[i + 1, r, 1] = l1
                rot[i + 1, r, 2] = l2
            # rot[i+1] = rot[i] . local (local held in rot[i+1])
            m00, m01, m02 = rot[i + 1, 0, 0], rot[i + 1, 0, 1], rot[i + 1, 0, 2]
            m10, m11, m12 = rot[i + 1, 1, 0], rot[i + 1, 1, 1], rot[i + 1, 1, 2]
            m20, m21, m22 = rot[i + 1, 2, 0], rot[i + 1, 2, 1], rot[i + 1, 2, 2]
            for r in range(3):
                a0, a1, a2 = rot[i, r, 0], rot[i, r, 1], rot[i, r, 2]
                rot[i + 1, r, 0] = a0 * m00 + a1 * m10 + a2 * m20
                rot[i + 1, r, 1] = a0 * m01 + a1 * m11 + a2 * m21
                rot[i + 1, r, 2] = a0 * m02 + a1 * m12 + a2 * m22
        for k in range(cap_frame.shape[0]):
            f = cap_frame[k]
            for r in range(3):
                seg_a[n, k, r] = (
                    pos[f, r]
                    + rot[f, r, 0] * cap_from[k, 0]
                    + rot[f, r, 1] * cap_from[k, 1]
                    + rot[f, r, 2] * cap_from[k, 2]
                )
                seg_b[n, k, r] = (
                    pos[f, r] + rot[f, r, 0] * cap_to[k, 0] + rot[f, r, 1] * cap_to[k, 1] + rot[f, r, 2] * cap_to[k, 2]
                )


def _polytope_of_solid(solid) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A swept convex polygon (a Prism or an Extrusion) as vertices, outward planes and edges."""
    ring, sweep = solid.ring_m(), solid.sweep_vector_m()
    return swept_vertices(ring, sweep), swept_planes(ring, sweep), swept_edges(len(ring))


def _polytope_of_box(box) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    yaw = math.radians(box.yaw_deg)
    c, s = math.cos(yaw), math.sin(yaw)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    half = np.array(box.size_m) / 2
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
    verts = (signs * half) @ rot.T + np.array(box.center_m)
    planes = []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            normal = sign * rot[:, axis]
            planes.append(np.append(normal, normal @ np.array(box.center_m) + half[axis]))
    edges = [(i, j) for i in range(8) for j in range(i + 1, 8) if np.sum(signs[i] != signs[j]) == 1]
    return verts, np.array(planes), np.array(edges, dtype=np.int64)


def _arg(a) -> np.ndarray:
    """A kernel's array argument as the one type its compiled code was made for: float64, C order,
    writable. numba compiles anew for each type it meets, a read-only array among them (the
    profile's home pose is one): a second compile inside a plan cost it ~2 s of its budget."""
    return np.require(a, dtype=float, requirements=("C", "W"))


class KernelScene:
    """A collision world's obstacles and constraints as the kernel's flat arrays."""

    def __init__(self, world, exact_beyond_m: float = 0.05):
        polys = [_polytope_of_solid(p) for p in world.scene.solids] + [_polytope_of_box(b) for b in world.scene.boxes]
        self.exact_beyond_m = float(exact_beyond_m)
        verts, planes, edges, vrange, frange, erange = [], [], [], [], [], []
        nv = nf = ne = 0
        for v, p, e in polys:
            vrange.append((nv, nv + len(v)))
            frange.append((nf, nf + len(p)))
            erange.append((ne, ne + len(e)))
            verts.append(v)
            planes.append(p)
            edges.append(e + nv)
            nv, nf, ne = nv + len(v), nf + len(p), ne + len(e)
        self.verts = np.vstack(verts) if verts else np.zeros((0, 3))
        self.planes = np.vstack(planes) if planes else np.zeros((0, 4))
        self.edges = np.vstack(edges) if edges else np.zeros((0, 2), dtype=np.int64)
        self.vrange = np.array(vrange, dtype=np.int64).reshape(-1, 2)
        self.frange = np.array(frange, dtype=np.int64).reshape(-1, 2)
        self.erange = np.array(erange, dtype=np.int64).reshape(-1, 2)
        n_poly = len(polys)
        fruits = world.fruit_obstacles
        n_spheres = len(fruits)
        self.field_flat, self.field_occ, self.field_meta = flatten_fields(world.scene.clouds)
        self.spheres = (
            np.array([[*f.position_m, f.radius_m] for f in fruits], dtype=float) if fruits else np.zeros((0, 4))
        )
        kind, cap, other = [], [], []
        for c in world.constraints:
            cap.append(c.capsule)
            if c.self_pair:
                kind.append(2)
                other.append(c.other)
            elif c.other < n_poly:
                kind.append(0)
                other.append(c.other)
            elif c.other < n_poly + n_spheres:
                kind.append(1)
                other.append(c.other - n_poly)
            else:
                kind.append(3)
                other.append(c.other - n_poly - n_spheres)
        self.kind = np.array(kind, dtype=np.int64)
        self.cap = np.array(cap, dtype=np.int64)
        self.other = np.array(other, dtype=np.int64)
        caps = world.profile.capsules
        self.cap_r = np.array([c.radius_m for c in caps], dtype=float)
        self._rx = np.ascontiguousarray(world.kin._rx)
        self._offset = np.ascontiguousarray(world.kin._offset)
        self._frame = np.array([c.frame for c in caps], dtype=np.int64)
        self._from = np.array([c.from_m for c in caps], dtype=float)
        self._to = np.array([c.to_m for c in caps], dtype=float)
        self._chain = (self._rx, self._offset, self._frame, self._from, self._to)
        self._geometry = (
            self.cap_r,
            self.kind,
            self.cap,
            self.other,
            self.verts,
            self.vrange,
            self.planes,
            self.frange,
            self.edges,
            self.erange,
            self.spheres,
            self.field_flat,
            self.field_occ,
            self.field_meta,
            float(world.margin_m),  # below it, a cloud's distance is the cubes' exact one
        )
        # The certifier's buffers: a line halved down to 1/4096 everywhere has 4097 samples.
        self._lams = np.empty(4097)
        self._used = np.empty((4097, len(self.kind)), dtype=np.bool_)
        self._dists = np.empty((4097, len(self.kind)))

    def segments(self, q_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The capsules' axes (N, capsules, 3) for configurations (N, dof), compiled."""
        q = _arg(np.atleast_2d(q_rad))
        a = np.empty((q.shape[0], len(self._frame), 3))
        b = np.empty_like(a)
        _segments(q, self._rx, self._offset, self._frame, self._from, self._to, a, b)
        return a, b

    def distances_at(self, q_rad: np.ndarray) -> np.ndarray:
        """(N, constraints) lower bounds of the distances at configurations (N, dof)."""
        return self.distances(*self.segments(q_rad))

    def distances(self, seg_a: np.ndarray, seg_b: np.ndarray) -> np.ndarray:
        """(N, constraints) lower bounds of the distances, capsule axes (N, capsules, 3) given."""
        out = np.empty((seg_a.shape[0], self.kind.shape[0]))
        return _distances(_arg(seg_a), _arg(seg_b), self._geometry, self.exact_beyond_m, out)

    def last_distances(self, n: int) -> np.ndarray:
        """The distances the last `certify` read, (n samples, constraints), in its samples' order
        (meaningful where its `used` is set); a view the next call overwrites."""
        return self._dists[:n]

    def certify(self, c0, c1, c2, beta, margin_m: float, need_m: float, min_step: float, early: bool = False):
        """The certificate of q(lam) = c0 + c1 lam + c2 lam^2 (`_certify`): (free, lambda_free,
        lambda_contact, contact constraint, its distance, lams, used, dists); the last three are
        views of buffers the next call overwrites."""
        free, lam_free, lam_contact, worst, dist, n = _certify(
            _arg(c0),
            _arg(c1),
            _arg(c2),
            _arg(beta),
            margin_m,
            need_m,
            min_step,
            early,
            self._chain,
            self._geometry,
            self.exact_beyond_m,
            self._lams,
            self._used,
            self._dists,
        )
        return free, lam_free, lam_contact, worst, dist, self._lams[:n], self._used[:n], self._dists[:n]
