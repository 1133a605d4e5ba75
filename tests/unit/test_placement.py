"""Initial bead sets of count / fill_height scenes (dpib_taichi/physics/dem/placement.py, as the
loader's bead sources, dpib_taichi/scene/beads.py, call it).

Fast: numpy only, no Taichi kernel is built. References:
- diameters: a Gaussian N(d, s) truncated at d +- 3 s. With a = 3, phi, Phi the standard normal
  pdf and cdf and Z = 2 Phi(a) - 1, the truncated distribution has mean d and
      var = s^2 (1 - 2 a phi(a) / Z),   E[(x - d)^4] = s^4 (3 - 2 (a^3 + 3 a) phi(a) / Z)
  (moments of the truncated normal; Johnson, Kotz & Balakrishnan, Continuous Univariate
  Distributions vol. 1, ch. 13.10). The sample mean, standard deviation and the fraction within
  +-1 s are compared with these within 4 standard errors of the sample (N = 400,000: the std test
  resolves 0.45% while truncation changes the std by 1.34%, so an untruncated sampler fails it);
- seeds: the same particles.seed gives the same bits, another seed other beads;
- geometry: no two beads overlap (min over pairs |x_i - x_j| - (R_i + R_j) >= 0), every sphere
  lies inside the box (x - R >= 0, x + R <= L per axis) and inside the filled region
  z + R <= placement.lattice_height(n, ...), the height the loader checks against the box.
  The only allowance is round-off, 1e-12 of a diameter (the cubic lattice's bounds are met with
  equality in exact arithmetic at the extreme jitter).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from dpib_taichi.physics.dem import placement
from dpib_taichi.scene import toml_text
from dpib_taichi.scene.load import load_scene

D, STD, RHO = 5e-4, 2e-5, 2500.0
BOX = [0.004, 0.004, 0.006]
ROUND_OFF = 1e-12 * D  # m: round-off allowance of the geometric bounds


def fill_scene(seed=4, **particles):
    """A small DEM scene placed by the loader (count or fill_height), 0.5 mm glass +- 4%."""
    p = dict(diameter=D, diameter_std=STD, density=RHO, seed=seed)
    p.update(particles)
    data = dict(name="fill", domain=dict(size=list(BOX)), particles=p,
                contact=dict(k_n=100.0, e_n=0.9, e_t=0.33, friction=0.1), time=dict(end=0.01))
    return load_scene(text=toml_text.dumps(data), name="fill")


# ---- diameters -------------------------------------------------------------------------------

def _phi(z):
    return math.exp(-0.5 * z * z) / math.sqrt(2.0 * math.pi)


def _Phi(z):
    return 0.5 * (1.0 + math.erf(z / math.sqrt(2.0)))


def truncated_moments(s, a=3.0):
    """(std, fourth central moment, P(|x - d| < s)) of N(d, s) truncated at d +- a s."""
    Z = 2.0 * _Phi(a) - 1.0
    var = s * s * (1.0 - 2.0 * a * _phi(a) / Z)
    m4 = s ** 4 * (3.0 - 2.0 * (a ** 3 + 3.0 * a) * _phi(a) / Z)
    p1 = (2.0 * _Phi(1.0) - 1.0) / Z
    return math.sqrt(var), m4, p1


N_SAMPLE = 400_000


def test_gaussian_diameters_are_truncated_at_3_std():
    """Every diameter lies in [d - 3s, d + 3s] (placement.diameter_bounds, which the loader uses for
    d_min, d_max); the tails are sampled up to the bounds (beyond 2.9 s on both sides: an
    untruncated normal's 400,000 draws reach ~4.5 s, a too-tight cut would stop short)."""
    d = placement.sample_diameters(N_SAMPLE, D, STD, np.random.default_rng(7))
    lo, hi = placement.diameter_bounds(D, STD)
    assert d.shape == (N_SAMPLE,)
    assert lo == pytest.approx(D - 3 * STD, rel=1e-15) and hi == pytest.approx(D + 3 * STD, rel=1e-15)
    assert d.min() >= D - 3 * STD and d.max() <= D + 3 * STD
    assert d.min() < D - 2.9 * STD and d.max() > D + 2.9 * STD


def test_gaussian_diameters_match_the_truncated_normal():
    """Sample mean, std and fraction within +-1 s against the truncated normal (module docstring),
    each within 4 standard errors: SE(mean) = std_t/sqrt(N); SE(std) = sqrt(m4 - std_t^4)/(2 std_t
    sqrt(N)) (delta method on the sample variance); SE(p1) = sqrt(p1 (1 - p1)/N)."""
    d = placement.sample_diameters(N_SAMPLE, D, STD, np.random.default_rng(11))
    std_t, m4, p1 = truncated_moments(STD)
    n = d.size
    se_mean = std_t / math.sqrt(n)
    se_std = math.sqrt(m4 - std_t ** 4) / (2.0 * std_t * math.sqrt(n))
    se_p1 = math.sqrt(p1 * (1.0 - p1) / n)
    # the reference itself: truncation at 3 sigma takes 1.34% off the std
    assert std_t / STD == pytest.approx(math.sqrt(1 - 6 * _phi(3.0) / (2 * _Phi(3.0) - 1)), rel=1e-15)
    assert abs(STD - std_t) > 4 * se_std  # an untruncated sampler would fail the std check below
    assert abs(d.mean() - D) <= 4 * se_mean, (d.mean() - D) / se_mean
    assert abs(d.std(ddof=1) - std_t) <= 4 * se_std, (d.std(ddof=1) - std_t) / se_std
    frac = float(np.mean(np.abs(d - D) < STD))
    assert abs(frac - p1) <= 4 * se_p1, (frac - p1) / se_p1


def test_zero_std_gives_one_size():
    """diameter_std = 0: every bead has the mean diameter exactly."""
    d = placement.sample_diameters(1000, D, 0.0, np.random.default_rng(0))
    assert d.shape == (1000,) and np.all(d == D)


def test_loader_draws_its_diameters_with_sample_diameters_and_the_seed():
    """The loader's radii are 0.5 * sample_diameters(n, d, s, default_rng(seed)), the draw tested above
    (so the statistics hold for placed beads too), bit for bit."""
    sc = fill_scene(seed=9, count=300)
    expect = placement.sample_diameters(300, D, STD, np.random.default_rng(9))
    assert np.array_equal(2.0 * sc.beads.radius, expect)


# ---- seeds -----------------------------------------------------------------------------------

@pytest.mark.parametrize("way", [dict(count=300), dict(fill_height=0.002)], ids=["count", "fill_height"])
def test_same_seed_same_beads_other_seed_other_beads(way):
    """The same seed: identical positions and diameters (bitwise); another seed: every bead's
    diameter and position differ (continuous draws: equal values have probability 0)."""
    a, b, c = fill_scene(seed=4, **way), fill_scene(seed=4, **way), fill_scene(seed=5, **way)
    assert a.beads.n == b.beads.n == c.beads.n > 0
    assert np.array_equal(a.beads.position, b.beads.position)
    assert np.array_equal(a.beads.radius, b.beads.radius)
    assert np.all(a.beads.radius != c.beads.radius)
    assert np.all(np.any(a.beads.position != c.beads.position, axis=1))


# ---- geometry --------------------------------------------------------------------------------

def test_fill_height_sets_the_count_from_the_solid_fraction():
    """n = round(0.6 Lx Ly h / V_mean), V_mean = pi/6 (d^3 + 3 d s^2) (E[d^3] of a Gaussian), the
    docstring of placement.py; for h = 2 mm in a 4 x 4 mm box: 292 beads."""
    h = 0.002
    v_mean = math.pi / 6.0 * (D ** 3 + 3.0 * D * STD ** 2)
    n_hand = int(round(0.6 * BOX[0] * BOX[1] * h / v_mean))
    sc = fill_scene(fill_height=h)
    assert sc.beads.n == sc.derived["n_beads"] == n_hand == 292


GEOMETRY = [
    ("count_cubic", dict(count=300)),
    ("fill_height_cubic", dict(fill_height=0.002)),
    ("count_cubic_one_size", dict(count=300, diameter_std=0.0)),
    ("count_fcc", dict(count=300, lattice="fcc")),
    ("count_fcc_one_size", dict(count=300, lattice="fcc", diameter_std=0.0)),
]


@pytest.mark.parametrize("way", [g[1] for g in GEOMETRY], ids=[g[0] for g in GEOMETRY])
def test_placed_beads_do_not_overlap_and_lie_inside_the_box_and_fill_region(way):
    """No pair overlaps, every sphere is inside the box (clear of all six faces) and below the
    lattice height the loader checked against the box (module docstring; round-off allowance
    1e-12 d)."""
    sc = fill_scene(**way)
    x, r = sc.beads.position, sc.beads.radius
    n = sc.beads.n
    assert n == sc.derived["n_beads"] and n > 250
    # pairs
    gap = np.linalg.norm(x[:, None, :] - x[None, :, :], axis=-1) - (r[:, None] + r[None, :])
    gap[np.diag_indices(n)] = np.inf
    i, j = np.unravel_index(np.argmin(gap), gap.shape)
    assert gap.min() >= -ROUND_OFF, f"beads {i} and {j} overlap by {-gap.min() / D:.3g} d"
    # box faces
    box = np.asarray(sc.data["domain"]["size"])
    low = x - r[:, None]          # distance of each sphere's lowest point from the faces x-, y-, z-
    high = box - (x + r[:, None])  # ... and from x+, y+, z+
    for a in range(3):
        k = int(np.argmin(low[:, a]))
        assert low[k, a] >= -ROUND_OFF, \
            f"bead {k} crosses the {'xyz'[a]}- face by {-low[k, a] / D:.3g} d (centre {x[k].tolist()}, R = {r[k]:g})"
        k = int(np.argmin(high[:, a]))
        assert high[k, a] >= -ROUND_OFF, \
            f"bead {k} crosses the {'xyz'[a]}+ face by {-high[k, a] / D:.3g} d (centre {x[k].tolist()}, R = {r[k]:g})"
    # the filled region: the lattice height the loader compared with the box
    need = placement.lattice_height(n, box, 2.0 * float(r.max()), sc.data["domain"]["walls"],
                                    sc.data["particles"]["lattice"])
    assert need <= box[2]
    top = x[:, 2] + r
    k = int(np.argmax(top))
    assert top[k] <= need + ROUND_OFF, \
        f"bead {k} reaches {(top[k] - need) / D:.3g} d above the lattice height {need:g} m"
