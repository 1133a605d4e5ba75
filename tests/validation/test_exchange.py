"""Validation of the particle-gas exchange (dpib_taichi.coupling.exchange).

One DEM, Grid and Exchange for the module (Taichi compiles per instance); each test loads
its own bead set. The grid has unequal spacings and cell counts on purpose:
8 x 6 x 5 cells of 2.0 x 2.5 x 2.2 mm, 0.5 mm beads (R = 0.25 mm).

Checks: solid volume conservation (beads touching the walls and corners), a uniform bed
gives uniform eps (a lattice exactly, a random bed within its CIC shot noise), linear
fields are interpolated exactly, interpolation and spreading are adjoint, the drag
momentum given to the beads is taken from the gas, the beads' pressure forces complement the
gas's on the interior faces (the rest going to the walls), the in-kernel law equals the Python
law, and clamped cells are counted.
"""
import math

import numpy as np
import pytest

from dpib_taichi.coupling import drag_laws as dl
from dpib_taichi.coupling.exchange import Exchange
from dpib_taichi.physics.dem.solver import DEM
from dpib_taichi.physics.fluid.grid import Grid

CELLS = (8, 6, 5)
H = (2.0e-3, 2.5e-3, 2.2e-3)
SIZE = tuple(c * h for c, h in zip(CELLS, H))
R = 2.5e-4
VA = 4.0 / 3.0 * math.pi * R ** 3
RHO_G, MU_G = 1.2, 1.8e-5
CAPACITY = 16384


@pytest.fixture(scope="module")
def ex():
    dem = DEM(CAPACITY, 64, ext_force=True)
    grid = Grid(CELLS, SIZE)
    return Exchange(dem, grid, RHO_G, MU_G, eps_min=0.3)


def load(ex, x, v=None, r=None):
    n = len(x)
    v = np.zeros((n, 3)) if v is None else v
    r = np.full(n, R) if r is None else r
    ex.dem.load(np.asarray(x, float), np.asarray(v, float), np.zeros((n, 3)), r, density=2500.0)
    return r


def cell_volume():
    return H[0] * H[1] * H[2]


def random_inside(rng, n, margin):
    """n positions uniform in the box shrunk by `margin` (a 3-vector or scalar) on each side."""
    lo = np.broadcast_to(np.asarray(margin, float), (3,))
    return lo + rng.uniform(size=(n, 3)) * (np.asarray(SIZE) - 2 * lo)


def lattice(spacing):
    axes = [(np.arange(int(round(SIZE[k] / spacing[k]))) + 0.5) * spacing[k] for k in range(3)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)


def test_solid_volume_conserved_near_walls(ex):
    rng = np.random.default_rng(1)
    x = random_inside(rng, 400, R)
    # beads touching walls, edges and corners (centres at R from the walls)
    corners = np.array([[a, b, c] for a in (R, SIZE[0] - R) for b in (R, SIZE[1] - R) for c in (R, SIZE[2] - R)])
    walls = random_inside(rng, 60, R)
    for k in range(6):
        walls[10 * k:10 * k + 10, k // 2] = R if k % 2 == 0 else SIZE[k // 2] - R
    x = np.concatenate([x, corners, walls])
    r = load(ex, x, r=R * rng.uniform(0.8, 1.2, len(x)))
    ex.voidage()
    assert ex.clamped() == 0
    eps = ex.grid.eps.to_numpy()
    total = (4.0 / 3.0 * math.pi * r ** 3).sum()
    assert ((1.0 - eps).sum() * cell_volume()) / total == pytest.approx(1.0, abs=1e-12)
    assert np.all(eps <= 1.0) and np.all(eps > 0.9)


def test_lattice_bed_gives_exactly_uniform_eps(ex):
    """A cubic lattice with spacing h/4 per axis: the CIC sum is the midpoint rule of a
    piecewise-linear function whose kinks fall on the lattice's bin edges (also for the
    mirror-folded weights at the walls), so every cell holds exactly 64 bead volumes."""
    x = lattice([h / 4 for h in H])
    assert len(x) == 64 * np.prod(CELLS) <= CAPACITY
    load(ex, x)
    ex.voidage()
    eps = ex.grid.eps.to_numpy()
    expected = 1.0 - 64 * VA / cell_volume()
    assert ex.clamped() == 0
    np.testing.assert_allclose(eps, expected, rtol=0, atol=1e-13)


def test_random_bed_eps_within_cic_shot_noise(ex):
    """Poisson-uniform centres (N_c = 40 per cell on average, centres anywhere in the box).

    solid_c = (V_a/V_c) sum_a W_c(a) has mean N_c V_a/V_c and variance (V_a/V_c)^2 N_c
    prod_axes(k), with k = int w^2 dx / h = 2/3 for an interior cell and 1/2 + 1/3 = 5/6 for
    a mirror-folded boundary cell. The standardised residuals z_c must have unit spread
    and no |z| above 4.5. Over 200 seeds of this set-up std(z) was 0.997 +- 0.057 (so the
    20% band is 3.5 of its standard deviations) and max |z| exceeded 4.5 for 0.5% of seeds;
    the seed is fixed, so the test is deterministic.
    """
    rng = np.random.default_rng(7)
    nc = 40
    n = nc * int(np.prod(CELLS))
    x = random_inside(rng, n, 0.0)
    load(ex, x)
    ex.voidage()
    solid = 1.0 - ex.grid.eps.to_numpy()
    mean = n * VA / (np.prod(SIZE))
    k = [np.where((np.arange(c) == 0) | (np.arange(c) == c - 1), 5 / 6, 2 / 3) for c in CELLS]
    kprod = k[0][:, None, None] * k[1][None, :, None] * k[2][None, None, :]
    sigma = (VA / cell_volume()) * np.sqrt(nc * kprod)
    z = (solid - mean) / sigma
    assert abs(z.std() - 1.0) < 0.2, z.std()
    assert np.abs(z).max() < 4.5
    assert solid.mean() == pytest.approx(mean, rel=1e-12)  # volume conserved, so the mean is exact


def _face_coords(axis):
    shape = list(CELLS)
    shape[axis] += 1
    c = []
    for k in range(3):
        if k == axis:
            c.append(np.arange(shape[k]) * H[k])
        else:
            c.append((np.arange(shape[k]) + 0.5) * H[k])
    return np.meshgrid(*c, indexing="ij")


def _cell_coords():
    return np.meshgrid(*[(np.arange(CELLS[k]) + 0.5) * H[k] for k in range(3)], indexing="ij")


def test_pressure_forces_complement_the_gas_in_a_walled_box(ex):
    """The beads' pressure forces are the gas's complement on the interior faces, and what is
    left goes to the walls (coupling/exchange.py, Pressure): with any p and beads anywhere
    (walls and corners included, no cell clamped), per axis,
        sum_a -V_a (grad p)_a - sum_f interior eps_f (G p)_f V_c
          = -V_c [sum_f interior (G p)_f + sum_c next to a wall solid_c (G p)_wall face / 2],
    the wall face's gradient being the first interior face's; to 1e-12 of the summed
    magnitudes (round-off)."""
    rng = np.random.default_rng(11)
    x = np.concatenate([random_inside(rng, 500, R), random_inside(rng, 40, 0.0)])
    load(ex, x)
    g = ex.grid
    g.p.from_numpy(rng.normal(0.0, 50.0, CELLS))
    ex.voidage()
    assert ex.clamped() == 0
    ex.interpolate()
    n = len(x)
    eps, p, solid = g.eps.to_numpy(), g.p.to_numpy(), ex.solid.to_numpy()
    vc = cell_volume()
    for axis in range(3):
        m = CELLS[axis]
        G = np.diff(p, axis=axis) / H[axis]  # interior faces 1 .. m - 1
        first = np.take(solid, [0], axis=axis) * np.take(G, [0], axis=axis)
        last = np.take(solid, [m - 1], axis=axis) * np.take(G, [m - 2], axis=axis)
        eps_f = 0.5 * (np.take(eps, range(m - 1), axis=axis) + np.take(eps, range(1, m), axis=axis))
        beads = -VA * ex.gradp_p.to_numpy()[:n, axis]
        gas = -eps_f * G * vc
        total = beads.sum() + gas.sum()
        expected = -vc * (G.sum() + 0.5 * (first.sum() + last.sum()))
        scale = np.abs(beads).sum() + np.abs(gas).sum() + vc * np.abs(G).sum()
        assert abs(total - expected) <= 1e-12 * scale, (axis, total, expected)


def test_linear_fields_interpolated_exactly(ex):
    rng = np.random.default_rng(3)
    a = rng.normal(size=(5, 4))  # rows: u, v, w, eps, p; columns: constant, d/dx, d/dy, d/dz
    lin = lambda row, X, Y, Z: a[row, 0] + (a[row, 1] * X + a[row, 2] * Y + a[row, 3] * Z) * 300  # noqa: E731
    g = ex.grid
    for axis, fld in enumerate((g.u, g.v, g.w)):
        fld.from_numpy(lin(axis, *_face_coords(axis)))
    g.eps.from_numpy(lin(3, *_cell_coords()))
    g.p.from_numpy(lin(4, *_cell_coords()))
    # away from the walls: at least one cell inside (half a cell would do for the cell-centred
    # directions; along a face grid's normal the first cell is folded onto the first interior face)
    x = random_inside(rng, 300, list(H))
    load(ex, x)
    ex.interpolate()
    n = len(x)
    up = ex.u_p.to_numpy()[:n]
    for axis in range(3):
        np.testing.assert_allclose(up[:, axis], lin(axis, *x.T), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(ex.eps_p.to_numpy()[:n], lin(3, *x.T), rtol=1e-12, atol=1e-12)
    # the pressure gradient is exact everywhere, walls included (boundary faces copy the
    # first interior face, which is exact for a linear p)
    x = random_inside(rng, 300, 0.0)
    load(ex, x)
    ex.interpolate()
    gp = ex.gradp_p.to_numpy()[:n]
    np.testing.assert_allclose(gp, np.broadcast_to(a[4, 1:] * 300, gp.shape), rtol=1e-10)
    # within the first cell of a box face, the normal component is that of the first interior
    # face (the fold of coupling/exchange.py: boundary faces carry no drag): exact at the
    # bead's position moved onto that face's plane
    for axis in range(3):
        y = random_inside(rng, 100, [0.5 * h for h in H])
        y[:50, axis] = rng.uniform(0, H[axis], 50)
        y[50:, axis] = SIZE[axis] - rng.uniform(0, H[axis], 50)
        load(ex, y)
        ex.interpolate()
        on_face = y.copy()
        on_face[:50, axis] = H[axis]
        on_face[50:, axis] = SIZE[axis] - H[axis]
        np.testing.assert_allclose(ex.u_p.to_numpy()[:100, axis], lin(axis, *on_face.T), rtol=1e-12, atol=1e-12)


def _random_state(ex, rng, n, spread_to_walls=True):
    """Random beads (some on walls and corners), random bead velocities, random gas fields."""
    x = random_inside(rng, n, R)
    if spread_to_walls:
        x[:8] = [[a, b, c] for a in (R, SIZE[0] - R) for b in (R, SIZE[1] - R) for c in (R, SIZE[2] - R)]
    v = rng.normal(size=(n, 3))
    load(ex, x, v)
    g = ex.grid
    for fld in (g.u, g.v, g.w, g.p):
        fld.from_numpy(rng.normal(size=fld.shape))
    return x, v


def test_interpolation_and_spreading_are_adjoint(ex):
    """sum_f phi_f Q_f V_c = sum_a q_a phi_a, with Q = spread(q) and phi_a = interp(phi)."""
    rng = np.random.default_rng(11)
    n = 500
    x, v = _random_state(ex, rng, n)
    q = rng.uniform(0.1, 2.0, n)
    ex.beta_p.from_numpy(np.concatenate([q, np.zeros(CAPACITY - n)]))
    ex.spread()
    ex.interpolate()
    g, vc = ex.grid, cell_volume()
    up = ex.u_p.to_numpy()[:n]
    for axis, (phi, beta, bv) in enumerate(((g.u, g.beta_x, g.bv_x), (g.v, g.beta_y, g.bv_y),
                                            (g.w, g.beta_z, g.bv_z))):
        phi, beta, bv = phi.to_numpy(), beta.to_numpy(), bv.to_numpy()
        lhs, rhs = (phi * beta).sum() * vc, (q * up[:, axis]).sum()
        assert lhs == pytest.approx(rhs, rel=1e-12, abs=1e-12 * np.abs(q).sum())
        lhs, rhs = (phi * bv).sum() * vc, (q * v[:, axis] * up[:, axis]).sum()
        assert lhs == pytest.approx(rhs, rel=1e-12, abs=1e-12 * np.abs(q).sum())
        assert beta.sum() * vc == pytest.approx(q.sum(), rel=1e-12)  # weights sum to one
    # cells: voidage spreading against eps interpolation
    ex.voidage()
    solid = ex.solid.to_numpy()
    phi = rng.uniform(0.3, 1.0, CELLS)
    g.eps.from_numpy(phi)
    ex.interpolate()
    assert (phi * solid).sum() * vc == pytest.approx(VA * ex.eps_p.to_numpy()[:n].sum(), rel=1e-12)


def test_momentum_exchanged_not_created(ex):
    """sum_a F_d,a = sum_f (beta_f u_f - bv_f) V_c: the beads' drag is taken from the gas;
    the kernel's beta equals the Python law on both branches; f_ext = F_d - V_a grad p."""
    rng = np.random.default_rng(5)
    n = 600
    x, v = _random_state(ex, rng, n)
    ex.voidage()
    ex.grid.eps.from_numpy(rng.uniform(0.4, 1.0, CELLS))  # exercise Ergun and Wen-Yu in the kernel
    ex.couple()
    tot = ex.momentum_totals()
    fd = ex.f_drag.to_numpy()[:n]
    scale = np.abs(fd).sum()
    np.testing.assert_allclose(tot["bead_drag"], -tot["gas_source"], rtol=0, atol=1e-13 * scale)
    # in-kernel law == Python law
    up, ep, beta = ex.u_p.to_numpy()[:n], ex.eps_p.to_numpy()[:n], ex.beta_p.to_numpy()[:n]
    assert ep.min() < 0.8 < ep.max()
    slip = np.linalg.norm(up - v, axis=1)
    ref = np.array([dl.drag_coefficient(R, RHO_G, MU_G, e, s) for e, s in zip(ep, slip)])
    np.testing.assert_allclose(beta, ref, rtol=1e-12)
    np.testing.assert_allclose(fd, beta[:, None] * (up - v), rtol=1e-12, atol=1e-14 * scale)
    fp = ex.f_press.to_numpy()[:n]
    np.testing.assert_allclose(fp, -VA * ex.gradp_p.to_numpy()[:n], rtol=1e-12)
    np.testing.assert_allclose(ex.dem.f_ext.to_numpy()[:n], fd + fp, rtol=1e-12, atol=1e-14 * scale)
    # after a (here: random) gas update, drag_frozen with the stored beta is exact against the
    # semi-implicit source bv - beta u^{n+1} that the gas step sees
    for fld in (ex.grid.u, ex.grid.v, ex.grid.w):
        fld.from_numpy(rng.normal(size=fld.shape))
    ex.interpolate()
    ex.drag_frozen()
    tot = ex.momentum_totals()
    np.testing.assert_allclose(tot["bead_drag"], -tot["gas_source"], rtol=0, atol=1e-13 * scale)


def test_clamping_is_counted(ex):
    """Beads stacked at a cell centre put their whole volume in that cell (weight 1)."""
    vc = cell_volume()
    k = int(math.ceil(0.8 * vc / VA))  # solid fraction >= 0.8 in that cell: eps < eps_min = 0.3
    centres = [(0, 0, 0), (3, 2, 1), (7, 5, 4)]  # a corner, the inside, the opposite corner
    x = np.concatenate([np.tile([(i + 0.5) * H[0], (j + 0.5) * H[1], (l + 0.5) * H[2]], (k, 1))
                        for i, j, l in centres])
    load(ex, x)
    ex.voidage()
    eps = ex.grid.eps.to_numpy()
    assert ex.clamped() == 3
    for c in centres:
        assert eps[c] == 0.3
        assert ex.solid.to_numpy()[c] == pytest.approx(k * VA / vc, rel=1e-12)
    assert np.count_nonzero(eps < 1.0 - 1e-12) == 3  # (i + 1/2) h / h - 1/2 is an integer only to round-off
    # raising eps_min clamps the whole lattice bed; restore afterwards
    try:
        ex.set_gas(RHO_G, MU_G, eps_min=0.7)
        load(ex, lattice([h / 4 for h in H]))
        ex.voidage()
        assert ex.clamped() == int(np.prod(CELLS))
        np.testing.assert_array_equal(ex.grid.eps.to_numpy(), 0.7)
    finally:
        ex.set_gas(RHO_G, MU_G, eps_min=0.3)


@pytest.fixture(scope="module")
def ex_atomic(ex):
    """The GPU's form of the scatters (float atomics, chunks = 0) on the same beads and grid."""
    return Exchange(ex.dem, ex.grid, RHO_G, MU_G, eps_min=0.3, chunks=0)


@pytest.mark.parametrize("n", [5, 3000])
def test_chunked_scatters_equal_the_atomic_ones(ex, ex_atomic, n):
    """The CPU's scatters (beads in chunks of consecutive memory indices, each chunk into its own
    copy of the grid, the copies summed in chunk order: the module docstring's Scatters)
    against float atomics: the same products added in another order, so equal to round-off,
    1e-13 of the field's largest value (n = 5 leaves most of the 16 chunks empty). Twice in a
    row, so that a copy left unclean by the first sum would show."""
    assert ex.chunks > 0 and ex_atomic.chunks == 0
    rng = np.random.default_rng(17)
    _random_state(ex, rng, n, spread_to_walls=n >= 8)
    g = ex.grid
    names = ("eps", "beta_x", "beta_y", "beta_z", "bv_x", "bv_y", "bv_z")
    got = {}
    for e in (ex, ex_atomic, ex):
        e.voidage()
        e.couple()
        got.setdefault(id(e), []).append({k: getattr(g, k).to_numpy() for k in names}
                                          | {"solid": e.solid.to_numpy(), "f_ext": ex.dem.f_ext.to_numpy()[:n]})
    (a, a2), (b,) = got[id(ex)], got[id(ex_atomic)]
    for k in a:
        np.testing.assert_array_equal(a[k], a2[k], err_msg=k)  # the chunked form repeats its bits
        np.testing.assert_allclose(a[k], b[k], rtol=0, atol=1e-13 * max(np.abs(b[k]).max(), 1e-300), err_msg=k)
