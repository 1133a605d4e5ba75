"""A poured bed settles to a random packing.

Reference: poured, frictional (mu = 0.1) near-monodisperse spheres settle
between random loose and random close packing; the issue asks for an interior
solid fraction in [0.58, 0.65] (close packing 0.64; Xu et al. report about
0.62 for their fluidized-then-settled bed), at rest, with the largest overlap
below 1% of a diameter.
"""
import numpy as np

from tests.support import scene_from, started_model
from dpib_taichi.analysis.bed import solid_fraction

D = 5e-4
BOX = [0.005, 0.005, 0.016]


def test_poured_bed_settles():
    """1500 glass beads (0.5 mm, sigma 0.02 mm, Table 1 contacts but e_n = 0.3 to settle faster,
    t_c/10) poured from a loose lattice into a 5 x 5 mm box: after 0.16 s the bed is at rest
    (rms bead speed below 1% of sqrt(g d), the speed scale of a bead dropped by its own size),
    its largest overlap is below 1% of a
    diameter, and the interior solid fraction (two diameters from the side walls and the floor,
    three below the surface) is in [0.58, 0.65].
    """
    sc = scene_from(dict(size=BOX, gravity=[0.0, 0.0, -9.81]),
                    dict(diameter=D, diameter_std=2e-5, density=2500.0, count=1500, seed=4),
                    dict(k_n=100.0, e_n=0.3, e_t=0.33, friction=0.1),
                    dict(end=0.16, dem_steps_per_collision=10))
    m = started_model(sc)
    steps = sc.derived["end_steps"]
    for _ in range(steps - 200):
        m.step()
    m.dem.max_overlap[None] = 0.0
    for _ in range(200):
        m.step()
    a = m.dem.arrays()
    pos, rad = a["position"], a["radius"]
    v_rms = np.sqrt(np.mean(np.sum(a["velocity"] ** 2, axis=1)))
    v_scale = np.sqrt(9.81 * D)
    surface = np.percentile(pos[:, 2] + rad, 98)
    lo = [2 * D, 2 * D, 2 * D]
    hi = [BOX[0] - 2 * D, BOX[1] - 2 * D, surface - 3 * D]
    phi = solid_fraction(pos, rad, lo, hi)
    overlap = float(m.dem.max_overlap[None])
    print(f"bed surface {surface * 1e3:.2f} mm, interior solid fraction {phi:.4f}, "
          f"max overlap {overlap:.2e} d, v_rms/sqrt(g d) {v_rms / v_scale:.2e}")
    assert v_rms < 0.01 * v_scale
    assert overlap < 0.01
    assert 0.58 <= phi <= 0.65
