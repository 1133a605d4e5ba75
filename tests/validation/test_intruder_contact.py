"""The intruder's contacts with the walls and the beads (no gas).

References:
- rebound: the linear spring-dashpot's restitution coefficient is e_n by construction of eta_n
  (docs/numerics.md; laws.py integrates it at second order in dt), so a sphere hitting a wall
  head-on with no gravity leaves with e_n times its speed; tolerance 1% (the issue's).
- Newton's third law: every bead-intruder force enters the bead with one sign and the
  intruder's sum with the other, so with no gravity and no walls the total momentum of the
  beads and the intruder is constant; tolerance 1e-12 of the momentum scale (round-off).
- rest on a bed: a resting body's net force vanishes (Newton's second law), so the contact
  force on an intruder at rest on a bed balances its weight, F_contact,z = m g; tolerance 1%
  of m g over the last 5 ms, with |V| < 1 cm/s (the issue's rest criterion).
"""

import numpy as np
import pytest

from tests.support import GLASS, started_model
from dpib_taichi.scene import toml_text
from dpib_taichi.scene.load import load_scene


def _scene(**sections):
    data = dict(name="intruder", **sections)
    return load_scene(text=toml_text.dumps(data), name="intruder")


def _run(m, steps, every=1):
    rows = []
    for s in range(steps):
        m.step()
        if (s + 1) % every == 0:
            rows.append(m.body.state())
    return rows


@pytest.mark.parametrize("e_n", [0.5, 0.9])
def test_intruder_rebounds_from_the_floor_with_e_n(e_n):
    """A 1 cm glass sphere at 0.5 m/s onto the floor (wall k_n = 1e4 N/m), no gravity: V_out/V_in = e_n
    within 1%; the contact lasts t_c = pi/sqrt(k/m - (eta/2m)^2) within 2%."""
    D, rho, v0 = 0.01, 2500.0, 0.5
    sc = _scene(domain=dict(size=[0.02, 0.02, 0.02], gravity=[0.0, 0.0, 0.0]),
                particles=dict(**GLASS, positions=[[0.002, 0.002, 0.018]]),
                contact=dict(k_n=100.0, e_n=0.9, e_t=0.33, friction=0.0,
                             wall=dict(k_n=1.0e4, e_n=e_n, e_t=0.33, friction=0.0)),
                intruder=dict(diameter=D, density=rho, position=[0.01, 0.01, 0.5 * D + 2e-4], velocity=v0),
                time=dict(end=0.02, dem_steps_per_collision=50))
    m = started_model(sc)
    law, mI = sc.derived["law_pw"], sc.derived["intruder_mass"]
    tc = law.t_c(mI)
    steps = int((2e-4 / v0 + 1.5 * tc) / m.dt)
    rows = _run(m, steps)
    v = np.array([r["velocity"][2] for r in rows])
    fz = np.array([r["force_contact"][2] for r in rows])
    assert v[0] == pytest.approx(-v0, rel=1e-12)
    assert v[-1] > 0.0 and fz[-1] == 0.0
    assert v[-1] / v0 == pytest.approx(e_n, rel=0.01)
    t_contact = np.count_nonzero(fz != 0.0) * m.dt
    assert t_contact == pytest.approx(tc, rel=0.02)


def test_newton_third_law_intruder_into_a_bead_cluster():
    """Intruder shot through a loose cluster of beads, no gravity, no walls: total momentum
    (beads + intruder) constant to round-off while the contacts act."""
    rng = np.random.default_rng(3)
    d = GLASS["diameter"]
    grid = np.stack(np.meshgrid(*[np.arange(5)] * 3, indexing="ij"), -1).reshape(-1, 3)
    pos = 0.004 + grid * 1.02 * d + rng.uniform(-0.005, 0.005, grid.shape) * d
    D = 0.002
    sc = _scene(domain=dict(size=[0.012, 0.012, 0.012], gravity=[0.0, 0.0, 0.0], walls=[]),
                particles=dict(**GLASS, positions=pos.tolist()),
                contact=dict(k_n=100.0, e_n=0.7, e_t=0.33, friction=0.3),
                intruder=dict(diameter=D, density=7800.0, position=[0.005, 0.005, 0.009], velocity=[0.05, 0.05, -0.5]),
                time=dict(end=0.01))
    m = started_model(sc)
    mI = sc.derived["intruder_mass"]

    def momentum():
        return m.dem.read_sums()["momentum"] + mI * m.body.state()["velocity"]

    p0 = momentum()
    scale = mI * 0.5
    touched = 0.0
    for _ in range(40):
        _run(m, 50)
        touched = max(touched, float(np.linalg.norm(m.body.state()["force_contact"])))
        np.testing.assert_allclose(momentum(), p0, rtol=0, atol=1e-12 * scale)
    assert touched > 0.0  # the intruder did hit beads


def test_intruder_comes_to_rest_on_a_bed_and_its_weight_is_carried():
    """Beads (e_n 0.5) and a 2 mm glass intruder above them fall together; by the end the intruder
    rests (|V| < 1 cm/s) and the bed carries its weight: mean F_contact,z = m g within 1%, and
    F_contact equals the sum of the reactions of the beads it touches to round-off (Newton's
    third law; the wall-free cluster test checks it through the total momentum)."""
    D = 0.002
    sc = _scene(domain=dict(size=[0.005, 0.005, 0.008]),
                particles=dict(**GLASS, count=300, seed=1),
                contact=dict(k_n=100.0, e_n=0.5, e_t=0.33, friction=0.3),
                intruder=dict(diameter=D, density=2500.0, position=[0.0025, 0.0025, 0.0065]),
                time=dict(end=0.2))
    m = started_model(sc)
    mI, g = sc.derived["intruder_mass"], 9.81
    every = 20
    rows = _run(m, int(0.2 / m.dt), every)
    tail = rows[-int(0.005 / (every * m.dt)):]
    speed = max(float(np.linalg.norm(r["velocity"])) for r in tail)
    fz = np.mean([r["force_contact"][2] for r in tail])
    assert speed < 0.01
    assert fz == pytest.approx(mI * g, rel=0.01)
    # carried by the beads, not the floor: its lowest point is clear of the floor's contact reach
    assert rows[-1]["position"][2] - 0.5 * D > 0.1 * GLASS["diameter"]
    # and F_contact is the beads' reaction (-F of each bead in contact, as the beads' own force
    # loop wrote it), summed: equal to round-off (the sums differ only in their order)
    on = m.dem.c_on.to_numpy()[:m.dem.n[None]] != 0
    reaction = m.dem.c_f.to_numpy()[:m.dem.n[None]][on].sum(axis=0)
    f_c = m.body.state()["force_contact"]
    assert on.sum() >= 3
    np.testing.assert_allclose(f_c, reaction, rtol=0, atol=1e-12 * mI * g)


def test_contact_sum_in_several_levels(monkeypatch):
    """The intruder's contact sum in levels of blocks (the GPU's form, on any arch; here blocks
    of 4 and 4 on 125 beads: 32, then 8 partial sums, then one thread), in the cluster shot of
    the test above. References: the direct sum over the beads in contact of their reactions c_f
    (numpy, to 1e-13 of the summed magnitudes: the order differs) at every 50th step, and the
    total momentum, constant to round-off as there."""
    from dpib_taichi import model as model_mod
    from dpib_taichi.physics.dem import constants
    monkeypatch.setattr(constants, "REDUCE_BLOCKS_CPU", (4, 4))
    monkeypatch.setattr(constants, "REDUCE_BLOCKS_GPU", (4, 4))
    rng = np.random.default_rng(3)
    d = GLASS["diameter"]
    grid = np.stack(np.meshgrid(*[np.arange(5)] * 3, indexing="ij"), -1).reshape(-1, 3)
    pos = 0.004 + grid * 1.02 * d + rng.uniform(-0.005, 0.005, grid.shape) * d
    sc = _scene(domain=dict(size=[0.012, 0.012, 0.012], gravity=[0.0, 0.0, 0.0], walls=[]),
                particles=dict(**GLASS, positions=pos.tolist()),
                contact=dict(k_n=100.0, e_n=0.7, e_t=0.33, friction=0.3),
                intruder=dict(diameter=0.002, density=7800.0, position=[0.005, 0.005, 0.009],
                              velocity=[0.05, 0.05, -0.5]),
                time=dict(end=0.01))
    m = model_mod.build(sc)
    m.start()
    assert m.dem.reduce_blocks == (4, 4) and [f.shape[0] for f in m.dem.blk_f] == [32, 8]
    mI = sc.derived["intruder_mass"]

    def momentum():
        return m.dem.read_sums()["momentum"] + mI * m.body.state()["velocity"]

    p0 = momentum()
    touching = 0
    for _ in range(40):
        _run(m, 50)
        n = m.dem.n[None]
        on = m.dem.c_on.to_numpy()[:n].astype(bool)
        c_f = m.dem.c_f.to_numpy()[:n][on]
        wall_free = m.body.state()["force_contact"]  # no walls: the beads' reactions only
        np.testing.assert_allclose(wall_free, c_f.sum(axis=0), rtol=0,
                                   atol=1e-13 * max(np.abs(c_f).sum(), 1e-300))
        np.testing.assert_allclose(momentum(), p0, rtol=0, atol=1e-12 * mI * 0.5)
        touching = max(touching, int(on.sum()))
    assert touching >= 2  # sums of several reactions were checked
