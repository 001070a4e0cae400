"""The compiled distance kernel against python-fcl (the reference) and against brute force."""

import math

import numpy as np
import pytest

from daemon.core.collision import CollisionWorld
from daemon.core.line_validator import Curve, MotionValidator
from daemon.core.scene import default_scene
from daemon.core.scenegen import greenhouse_scene, plant_scene


def _worlds(profile):
    scene = default_scene()
    yield CollisionWorld(profile, scene, fruit_obstacles=scene.fruits[1:], attached=scene.fruits[0])
    for seed in (1, 2):
        s = greenhouse_scene(seed)
        yield CollisionWorld(profile, s)
    s = plant_scene(3)
    yield CollisionWorld(profile, s, fruit_obstacles=s.fruits[1:], attached=s.fruits[0])


def _random_configs(profile, n, seed):
    rng = np.random.default_rng(seed)
    return rng.uniform(profile.position_min_rad, profile.position_max_rad, (n, profile.dof))


def test_never_above_fcl_and_exact_for_spheres_and_capsule_pairs(profile):
    """10^4 random configurations over four scenes: every distance a lower bound of fcl's; the
    closed-form kinds (spheres, capsule pairs) equal to it; the polytopes within 1 mm of it in at
    least 99% of the pairs closer than 5 cm (fcl's own GJK is off by millimetres on some capsule-box
    pairs, where brute force agrees with the kernel: the next test)."""
    total, close_poly, within = 0, 0, 0
    for w_i, world in enumerate(_worlds(profile)):
        q = _random_configs(profile, 2500, w_i)
        k = world.kernel_distances(q)
        f = np.array([world.distances(x) for x in q])
        total += len(q)
        hit = f < 0  # fcl reports a collision as -1: the kernel must see it too
        assert np.all(k[hit] < 1e-9)
        ok = ~hit
        assert np.all(k[ok] <= f[ok] + 1e-9)
        kind = world.kernel.kind[None, :].repeat(len(q), axis=0)
        exact = ok & (kind > 0)
        assert np.all(np.abs(k[exact] - f[exact]) < 1e-6)
        poly = ok & (kind == 0) & (f < 0.05)
        close_poly += int(poly.sum())
        within += int((np.abs(k[poly] - f[poly]) <= 1e-3).sum())
    assert total >= 10_000
    assert within >= 0.99 * close_poly, (within, close_poly)


def _distance_to_polytope(world, o, points):
    """Exact point distances to obstacle o (a vertical prism: polygon x interval, or a box)."""
    n_prisms = len(world.scene.prisms)
    if o < n_prisms:
        p = world.scene.prisms[o]
        ring = np.array(p.polygon_m)
        xy = points[:, :2]
        inside = np.ones(len(points), dtype=bool)
        d_xy = np.full(len(points), np.inf)
        for i in range(len(ring)):
            a, b = ring[i], ring[(i + 1) % len(ring)]
            e = b - a
            inside &= (e[0] * (xy[:, 1] - a[1]) - e[1] * (xy[:, 0] - a[0])) >= 0
            t = np.clip(((xy - a) @ e) / (e @ e), 0, 1)
            d_xy = np.minimum(d_xy, np.linalg.norm(xy - (a + t[:, None] * e), axis=1))
        d_xy[inside] = 0.0
        z = points[:, 2]
        d_z = np.maximum(np.maximum(p.z_min_m - z, z - p.z_max_m), 0.0)
        return np.hypot(d_xy, d_z)
    box = world.scene.boxes[o - n_prisms]
    yaw = math.radians(box.yaw_deg)
    c, s = math.cos(yaw), math.sin(yaw)
    local = (points - np.array(box.center_m)) @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    return np.linalg.norm(np.maximum(np.abs(local) - np.array(box.size_m) / 2, 0.0), axis=1)


def test_polytope_distances_are_exact_against_brute_force(profile):
    """Near pairs (< 5 cm), the segment sampled at 20 000 points: the kernel within 0.1 mm."""
    world = next(_worlds(profile))
    q = _random_configs(profile, 300, 42)
    k = world.kernel_distances(q)
    a, b = world.segments(q)
    lam = np.linspace(0, 1, 20001)[:, None]
    checked = 0
    for n in range(len(q)):
        for m, c in enumerate(world.constraints):
            if world.kernel.kind[m] != 0 or not 0 < k[n, m] < 0.05:
                continue
            pts = a[n, c.capsule] + lam * (b[n, c.capsule] - a[n, c.capsule])
            brute = _distance_to_polytope(world, c.other, pts).min() - world.kernel.cap_r[c.capsule]
            assert k[n, m] <= brute + 1e-9 and brute - k[n, m] < 1e-4, (n, m, k[n, m], brute)
            checked += 1
    assert checked >= 30


def test_the_kernels_line_checks_agree_with_fcls(profile):
    world = next(_worlds(profile))
    kernel, fcl = MotionValidator(world), MotionValidator(world, "fcl")
    rng = np.random.default_rng(5)
    n, blocked = 0, 0
    for _ in range(400):
        a = rng.uniform(profile.position_min_rad, profile.position_max_rad)
        b = np.clip(a + rng.uniform(-0.6, 0.6, profile.dof), profile.position_min_rad, profile.position_max_rad)
        if not world.is_valid(a):
            continue
        ck, cf = kernel.check(a, b), fcl.check(a, b)
        assert ck.free == cf.free, (a, b, ck, cf)
        if not ck.free:
            blocked += 1
            assert ck.lambda_free <= ck.lambda_contact
        n += 1
    assert n > 100 and blocked > 10


@pytest.mark.parametrize("engine", ["kernel", "fcl"])
def test_an_unknown_engine_is_refused_and_known_ones_run(profile, engine):
    world = next(_worlds(profile))
    assert MotionValidator(world, engine).check(profile.home_rad, profile.home_rad + 0.05).evaluations >= 1
    with pytest.raises(ValueError, match="engine: 'gpu' is not kernel or fcl"):
        MotionValidator(world, "gpu")


def _free_lines(profile, world, kernel, rng, n):
    out = []
    while len(out) < n:
        a = rng.uniform(profile.position_min_rad, profile.position_max_rad)
        b = np.clip(a + rng.uniform(-0.6, 0.6, profile.dof), profile.position_min_rad, profile.position_max_rad)
        if world.is_valid(a) and kernel.check(a, b).free:
            out.append(Curve.line(a, b))
    return out


def test_fcl_confirms_the_kernels_certificates_with_fewer_distances_than_its_own_grid(profile):
    """The kernel certifies lazily (a constraint certified on an interval is not evaluated inside
    it); fcl re-checks exactly that certificate with its own distances: every free line's
    certificate holds with fcl's, and it needs a fraction of the distances fcl's own grid takes."""
    world = next(_worlds(profile))
    kernel, fcl = MotionValidator(world), MotionValidator(world, "fcl", tolerance_m=1e-5)
    rng = np.random.default_rng(11)
    lazy = full = 0
    for curve in _free_lines(profile, world, kernel, rng, 40):
        check, lams, used = kernel.certificate(curve)
        assert check.free and lams[0] == 0.0 and lams[1] == 1.0 and used[:2].all()
        n0 = world.n_distance_calls
        assert fcl.confirm(curve, lams, used).free
        lazy += world.n_distance_calls - n0
        n0 = world.n_distance_calls
        assert fcl.check_curve(curve).free
        full += world.n_distance_calls - n0
        # far constraints: evaluated at the two ends only
        assert (used.sum(axis=0) == 2).any()
    assert lazy < 0.5 * full, (lazy, full)


def test_a_certificate_with_too_few_samples_or_too_little_clearance_is_refused(profile):
    """confirm checks the bound itself: the kernel's samples without their midpoints, or a
    margin the samples do not keep, fail with the constraint that breaks."""
    world = CollisionWorld(profile, default_scene())
    kernel, fcl = MotionValidator(world), MotionValidator(world, "fcl", tolerance_m=1e-5)
    rng = np.random.default_rng(12)
    thinned = 0
    for curve in _free_lines(profile, world, kernel, rng, 40):
        _, lams, used = kernel.certificate(curve)
        if len(lams) <= 2:
            continue
        res = fcl.confirm(curve, lams[:2], used[:2])  # the two ends alone: no interior certificate
        assert not res.free and res.contact is not None
        thinned += 1
    assert thinned >= 5
    strict = MotionValidator(CollisionWorld(profile, default_scene(), margin_m=0.5), "fcl")
    res = strict.confirm(curve, lams, used)
    assert not res.free and "inside the 500 mm safety margin" in res.contact.describe()


def test_extrusions_a_generated_plants_true_stems_and_leaves_are_bounded_by_fcls_distances(profile):
    """A generated plant as its true parts (daemon.core.plantgen: tilted hexagonal tubes and 1 mm
    leaves): 3000 random configurations, every kernel distance at most fcl's, within 1 mm of it for
    99% of the pairs closer than 5 cm; and a prism given as an extrusion reads the same distances."""
    from daemon.core.plantgen import tomato_plant
    from daemon.core.scene import Extrusion, Scene

    world = CollisionWorld(profile, tomato_plant(4, (0.62, 0.02)).true_scene())
    q = _random_configs(profile, 3000, 7)
    k = world.kernel_distances(q)
    f = np.array([world.distances(x) for x in q])
    hit = f < 0
    assert np.all(k[hit] < 1e-9) and np.all(k[~hit] <= f[~hit] + 1e-9)
    close = ~hit & (f < 0.05)
    assert close.sum() > 500 and (np.abs(k[close] - f[close]) <= 1e-3).mean() >= 0.99
    prisms = default_scene()
    as_extrusions = Scene(
        "same",
        extrusions=tuple(
            Extrusion(p.name, tuple(map(tuple, p.ring_m())), tuple(p.sweep_vector_m())) for p in prisms.prisms
        ),
    )
    q = _random_configs(profile, 500, 8)
    a = CollisionWorld(profile, Scene("prisms", prisms.prisms)).kernel_distances(q)
    b = CollisionWorld(profile, as_extrusions).kernel_distances(q)
    assert np.allclose(a, b, rtol=0, atol=1e-12)
