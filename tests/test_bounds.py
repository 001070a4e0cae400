import numpy as np
import pytest

from daemon.core.collision import CollisionWorld
from mk2spec.robot.bounds import displacement_radii


def _segment_ends(world, q):
    rot, pos = world.kin.frames(q)
    out = []
    for cap in world.profile.capsules:
        f = cap.frame
        out.append([pos[:, f] + np.einsum("nij,j->ni", rot[:, f], e) for e in (cap.from_m, cap.to_m)])
    return out  # per capsule: [from (N, 3), to (N, 3)]


def test_radii_of_the_mk2(profile):
    rho = displacement_radii(profile)
    # Gripper (frame 5): its segment lies on the roll axis, so joint 5 cannot move it.
    assert rho[5, 4] == 0
    # Upper arm (frame 2) about joint 1: origin 2 is 0.20 m off the base axis, plus the 0.27 m arm.
    assert rho[2, 0] == pytest.approx(0.47)
    assert rho[5].tolist() == pytest.approx([0.97, 0.77, 0.50, 0.27, 0.0])  # gripper: arm + tool lengths
    assert np.all(rho[0] == 0)  # the base column never moves


def test_bound_holds_against_dense_sampling(profile, scene):
    """No capsule point moves farther than rho . |dq| along any straight line (sampled densely)."""
    world = CollisionWorld(profile, scene)
    rng = np.random.default_rng(11)
    lam = np.linspace(0, 1, 400)
    worst_ratio = 0.0
    for _ in range(200):
        qa = rng.uniform(profile.position_min_rad, profile.position_max_rad)
        delta = rng.uniform(-1, 1, 5) * rng.uniform(0.05, 1.5)
        qs = qa + lam[:, None] * delta
        beta = displacement_radii(profile) @ np.abs(delta)
        for k, (p0, p1) in enumerate(_segment_ends(world, qs)):
            moved = max(np.max(np.linalg.norm(p0 - p0[0], axis=1)), np.max(np.linalg.norm(p1 - p1[0], axis=1)))
            assert moved <= beta[k] + 1e-12
            if beta[k] > 0:
                worst_ratio = max(worst_ratio, moved / beta[k])
    assert worst_ratio > 0.5  # the bound is not vacuous: some motions come close to it


def test_distances_change_no_faster_than_the_bound(profile, scene):
    world = CollisionWorld(profile, scene)
    rng = np.random.default_rng(5)
    checked = 0
    for _ in range(30):
        qa = rng.uniform(profile.position_min_rad, profile.position_max_rad)
        delta = rng.uniform(-0.3, 0.3, 5)
        beta = world.rho @ np.abs(delta)
        d0 = world.distances(qa)
        for lam in np.linspace(0.1, 1.0, 10):
            d = world.distances(qa + lam * delta)
            both = (d0 > 0) & (d > 0)  # fcl reports penetration as -1, not a depth
            assert np.all(np.abs(d - d0)[both] <= lam * beta[both] + 1e-9)
            checked += int(both.sum())
    assert checked > 1000
