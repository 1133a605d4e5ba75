"""Conservation laws of the DEM step, and reorder invariance of the contact history.

References: with e_n = e_t = 1 and mu = 0 the contact law is conservative
(linear springs), so kinetic + elastic energy is constant up to the
integrator's O(dt^2) error; pair forces are equal and opposite (Newton's
third law), so a cluster away from walls keeps its total momentum to round-off.
"""
import numpy as np

from tests.support import GLASS, TABLE1, scene_from, started_model, track

R = 2.5e-4
ALL_WALLS = ["x-", "x+", "y-", "y+", "z-", "z+"]


def lattice(n_side, spacing, origin, rng, speed):
    g = np.arange(n_side) * spacing
    pos = np.array([[origin[0] + a, origin[1] + b, origin[2] + c] for a in g for b in g for c in g])
    vel = rng.normal(0.0, speed, size=pos.shape)
    return pos, vel


def test_elastic_gas_keeps_energy():
    """e_n = e_t = 1, mu = 0, no gravity, closed box: (KE + elastic) within 1% over 50 t_c.

    125 beads, random velocities (0.2 m/s rms per component) on a loose
    lattice, dt = t_c/20 (the default). Reference: energy conservation.
    """
    rng = np.random.default_rng(3)
    box = 0.004
    pos, vel = lattice(5, 0.7e-3, [0.6e-3] * 3, rng, 0.2)
    sc = scene_from(dict(size=[box] * 3, walls=ALL_WALLS, gravity=[0.0, 0.0, 0.0]),
                    dict(density=GLASS["density"], diameter=2 * R, positions=pos.tolist(),
                         velocities=vel.tolist()),
                    dict(k_n=100.0, e_n=1.0, e_t=1.0, friction=0.0), dict(end=1.0))
    m = started_model(sc)
    tc = sc.derived["t_c_pp"]
    steps = int(50 * tc / m.dt)
    e0 = m.dem.read_sums()
    energies = []
    for _ in range(20):
        for _ in range(steps // 20):
            m.step()
        s = m.dem.read_sums()
        energies.append(s["kinetic_energy"] + s["elastic_energy"])
    total0 = e0["kinetic_energy"] + e0["elastic_energy"]
    drift = np.max(np.abs(np.array(energies) / total0 - 1.0))
    # the beads must actually collide with each other: a bounce off a frictionless elastic wall
    # flips one velocity component and keeps the speed, a bead-bead collision exchanges energy,
    # so most beads must end with a speed other than their initial one
    v_end = m.dem.arrays()["velocity"]
    s0, s1 = np.linalg.norm(vel, axis=1), np.linalg.norm(v_end, axis=1)
    changed = np.mean(np.abs(s1 - s0) > 0.01 * s0)
    print(f"max relative energy drift {drift:.2e}, beads whose speed changed by > 1% {changed:.2f}")
    assert changed > 0.5
    assert drift < 0.01


def test_cluster_conserves_momentum():
    """Colliding cluster with friction far from any wall: total momentum constant to round-off.

    Reference: Newton's third law; the gathered pair forces are exact negatives
    of each other (same arithmetic with the sign flipped), so the only change
    is the floating-point summation error, bounded here by 1e-12 of sum m|v|. With the
    velocities stored in f32 (time.precision = "mixed") each of a step's two half kicks
    rounds each velocity by at most half an ulp: |dP| <= steps eps_f32 sum m|v|.
    """
    rng = np.random.default_rng(5)
    pos, vel = lattice(4, 0.52e-3, [1.2e-3] * 3, rng, 0.05)
    vel += (np.array([2.0e-3] * 3) - pos) * 20.0  # converge on the centre
    sc = scene_from(dict(size=[0.004] * 3, walls=ALL_WALLS, gravity=[0.0, 0.0, 0.0]),
                    dict(density=GLASS["density"], diameter=2 * R, positions=pos.tolist(),
                         velocities=vel.tolist()),
                    TABLE1, dict(end=1.0))
    m = started_model(sc)
    mass = m.dem.mass.to_numpy()[:64][np.argsort(m.dem.pid.to_numpy()[:64])]  # by pid, as track() returns v
    v0 = m.dem.arrays()["velocity"]
    p0 = (mass[:, None] * v0).sum(axis=0)
    scale = (mass * np.linalg.norm(v0, axis=1)).sum()
    steps = 400
    x, v, _, _ = track(m, steps, every=20)
    p = (mass[None, :, None] * v).sum(axis=1)
    assert np.all(x > R) and np.all(x < 0.004 - R), "the cluster touched a wall"
    rel = np.max(np.abs(p - p0)) / scale
    assert m.dem.max_overlap[None] > 0.0, "no contact happened"
    bound = 1e-12 if v.dtype == np.float64 else steps * float(np.finfo(v.dtype).eps)
    print(f"max |dP| / sum m|v| = {rel:.2e} (bound {bound:.2g})")
    assert rel < bound


def test_reordering_keeps_trajectories():
    """Reordering beads by cell mid-contact gives the same trajectories as never reordering.

    Forces are gathered per bead in an order fixed by geometry and particle id,
    and history is stored by particle id, so the results are identical bit for
    bit (we assert exact equality; the requirement is round-off).
    """
    rng = np.random.default_rng(7)
    pos, vel = lattice(4, 0.505e-3, [1.2e-3] * 3, rng, 0.05)
    order = rng.permutation(len(pos))  # start from a scrambled memory order
    pos, vel = pos[order], vel[order]
    runs = []
    for reorder in (1, 0):
        sc = scene_from(dict(size=[0.004] * 3, walls=ALL_WALLS, gravity=[0.0, 0.0, -9.81]),
                        dict(density=GLASS["density"], diameter=2 * R, positions=pos.tolist(),
                             velocities=vel.tolist()),
                        TABLE1, dict(end=1.0, reorder_steps=reorder))
        m = started_model(sc)
        snaps = []
        for k in range(300):
            m.step()
            if k % 50 == 49:
                a = m.dem.arrays(by_pid=True)
                snaps.append((a["position"], a["angular_velocity"]))
        runs.append((snaps, m.dem.pid.to_numpy()[:64].copy()))
    (a, pid_a), (b, pid_b) = runs
    assert not np.array_equal(pid_a, pid_b), "reordering did not change the memory order"
    for (xa, wa), (xb, wb) in zip(a, b):
        assert np.array_equal(xa, xb)
        assert np.array_equal(wa, wb)
