"""Validation of the gas-phase pressure solvers (dpib_taichi.physics.fluid.pressure).

Problem: div(a grad p) = b on a cell-centred grid, 7-point finite volumes, a on faces.
Manufactured solution on the box [0, Lx] x [0, Ly] x [0, Lz] = [0, 1] x [0, 0.8] x [0, 1.2]
(unequal spacings on purpose):

    p(x, y, z) = cos(pi x / Lx) cos(pi y / Ly) cos(pi z / (2 Lz)),
    a(x, y, z) = 1 + 0.5 sin(2 pi x / Lx) cos(pi y / Ly) + 0.3 z / Lz     (0.5 <= a <= 1.8),

which has zero normal derivative on x-, x+, y-, y+, z- (Neumann) and p = 0 on z+ (Dirichlet,
the fluid solver's outflow condition). b = div(a grad p) is evaluated analytically at the
cell centres, a at the face centres.

Solver objects are built once per module (Taichi compiles per instance) and refilled between
tests. Run time on the 2-core CPU: see the report in the issue.
"""
import os
import math

import numpy as np
import pytest

from dpib_taichi.physics.fluid.pressure import PressureSolver, SolverNotConverged

L = (1.0, 0.8, 1.2)
TOP_DIRICHLET = {"z+": ("dirichlet", 0.0)}
GRIDS = (16, 32, 64)


def _coef(x, y, z):
    return 1.0 + 0.5 * np.sin(2 * np.pi * x / L[0]) * np.cos(np.pi * y / L[1]) + 0.3 * z / L[2]


def manufactured(n, lz_modes=0.5):
    """Face coefficients, rhs and exact cell values on an n^3 grid of the box L.

    lz_modes = 0.5: cos(pi z/(2 Lz)) (Neumann at z-, p = 0 at z+); 1.0: cos(pi z / Lz)
    (Neumann on every face)."""
    h = [L[d] / n for d in range(3)]
    c = [(np.arange(n) + 0.5) * h[d] for d in range(3)]
    f = [np.arange(n + 1) * h[d] for d in range(3)]
    X, Y, Z = np.meshgrid(*c, indexing="ij")
    kx, ky, kz = np.pi / L[0], np.pi / L[1], lz_modes * np.pi / L[2]
    cx, cy, cz = np.cos(kx * X), np.cos(ky * Y), np.cos(kz * Z)
    p = cx * cy * cz
    px, py, pz = -kx * np.sin(kx * X) * cy * cz, -ky * cx * np.sin(ky * Y) * cz, \
        -kz * cx * cy * np.sin(kz * Z)
    ax = np.pi / L[0] * np.cos(2 * np.pi * X / L[0]) * np.cos(np.pi * Y / L[1])
    ay = -0.5 * np.sin(2 * np.pi * X / L[0]) * np.pi / L[1] * np.sin(np.pi * Y / L[1])
    az = 0.3 / L[2]
    b = ax * px + ay * py + az * pz - _coef(X, Y, Z) * (kx ** 2 + ky ** 2 + kz ** 2) * p
    a_x = _coef(*np.meshgrid(f[0], c[1], c[2], indexing="ij"))
    a_y = _coef(*np.meshgrid(c[0], f[1], c[2], indexing="ij"))
    a_z = _coef(*np.meshgrid(c[0], c[1], f[2], indexing="ij"))
    return h, (a_x, a_y, a_z), b, p


def discrete_operator(p, a, h, bc):
    """Numpy reference of the left side of div(a grad p) = b (eq. 2 of the module docstring):
    sum over faces of a_f (p_nb - p_c) / h^2, Dirichlet faces with the value half a cell away
    (2 a_f (p_bc - p_c) / h^2), Neumann faces contribute nothing."""
    out = np.zeros_like(p)
    for d, (lo, hi) in enumerate((("x-", "x+"), ("y-", "y+"), ("z-", "z+"))):
        pa, aa, oa = np.moveaxis(p, d, 0), np.moveaxis(a[d], d, 0), np.moveaxis(out, d, 0)
        flux = aa[1:-1] * (pa[1:] - pa[:-1]) / h[d] ** 2      # into the lower cell
        oa[:-1] += flux
        oa[1:] -= flux
        for face, idx, fidx in ((lo, 0, 0), (hi, -1, -1)):
            kind, val = bc.get(face, ("neumann", 0.0))
            if kind == "dirichlet":
                oa[idx] += 2.0 * aa[fidx] * (val - pa[idx]) / h[d] ** 2
    return out


def _fill(solver, a, b, p0=None):
    solver.a_x.from_numpy(a[0])
    solver.a_y.from_numpy(a[1])
    solver.a_z.from_numpy(a[2])
    solver.b.from_numpy(b)
    solver.p.from_numpy(np.zeros_like(b) if p0 is None else p0)


@pytest.fixture(scope="module")
def grids():
    """One MGPCG-capable solver per grid (16^3, 32^3, 64^3), Dirichlet top, filled with the
    manufactured problem; the same objects run all three methods."""
    out = {}
    for n in GRIDS:
        h, a, b, p = manufactured(n)
        s = PressureSolver((n, n, n), h, TOP_DIRICHLET, method="mgpcg")
        _fill(s, a, b)
        out[n] = dict(solver=s, a=a, b=b, exact=p, h=h)
    return out


_cache = {}


def run(grids, n, method, tol, check_every=1):
    """Solve from p = 0 (memoised per (n, method, tol)); returns (iters, rel_res, p)."""
    key = (n, method, tol)
    if key not in _cache:
        g = grids[n]
        s = g["solver"]
        s.p.from_numpy(np.zeros_like(g["b"]))
        iters, rel = s.solve(tol=tol, max_iter=200000, check_every=check_every, method=method)
        _cache[key] = (iters, rel, s.p.to_numpy())
    return _cache[key]


def test_observed_order_is_two(grids):
    """Reference: the manufactured solution above. The max-norm error at the cell centres of
    the MGPCG solution (tol 1e-10, far below the discretisation error) must fall with an
    observed order log2(e_n / e_2n) of 2 +- 0.2 for both pairs of 16^3, 32^3, 64^3."""
    errs = []
    for n in GRIDS:
        _, rel, p = run(grids, n, "mgpcg", 1e-10)
        assert rel <= 1e-10
        errs.append(np.abs(p - grids[n]["exact"]).max())
    orders = [math.log2(errs[i] / errs[i + 1]) for i in range(len(errs) - 1)]
    print("max errors", errs, "observed orders", orders)
    for q in orders:
        assert abs(q - 2.0) <= 0.2, (errs, orders)


def test_methods_agree(grids):
    """Jacobi, PCG and MGPCG on the 16^3 problem, each to rel. residual 1e-10. Reference: the
    MGPCG solution. Two solutions whose residuals are below tol differ relatively by at most
    kappa(L) * 2 tol; kappa <= 4e3 for this grid (diag-scaled 7-point operator, ~5 n^2 for one
    Dirichlet face), so the bound is 1e-6 relative in the max norm. Each true residual <= tol."""
    ref_it, ref_rel, ref = run(grids, 16, "mgpcg", 1e-10)
    scale = np.abs(ref).max()
    for method in ("cg", "jacobi"):
        it, rel, p = run(grids, 16, method, 1e-10, check_every=1 if method == "cg" else 100)
        assert rel <= 1e-10
        diff = np.abs(p - ref).max() / scale
        print(method, it, rel, diff)
        assert diff <= 1e-6, (method, diff)


def test_iteration_counts_scale(grids):
    """Expectation: Jacobi-PCG iterations grow like N per dimension (sqrt of the condition
    number ~ N^2), MGPCG iterations stay nearly flat. To rel. residual 1e-8, checked every
    iteration: MGPCG(64^3) <= 1.5 * MGPCG(16^3) and PCG(64^3) > 2.5 * PCG(16^3) (~4 expected)."""
    it = {(n, m): run(grids, n, m, 1e-8)[0] for n in (16, 64) for m in ("cg", "mgpcg")}
    print("iterations", it)
    assert it[64, "mgpcg"] <= 1.5 * it[16, "mgpcg"], it
    assert it[64, "cg"] > 2.5 * it[16, "cg"], it
    assert it[64, "mgpcg"] < it[64, "cg"] / 10, it


def test_warm_start_and_coefficient_reuse(grids):
    """Reference: the converged 16^3 MGPCG solution p* of the manufactured problem.
    (1) Warm-started from p* (rel. residual <= 1e-10) a solve at tol 1e-9 takes 0 iterations.
    (2) With reuse_coefficients the solver keeps the coefficients it read until
    set_coefficients_changed(): after a -> 2a it still returns p* (to 1e-7), after the call it
    returns p*/2 (to 1e-7). (3) Zero coefficients are refused with a ValueError."""
    g = grids[16]
    s = g["solver"]
    _, _, p = run(grids, 16, "mgpcg", 1e-10)
    s.p.from_numpy(p)
    iters, rel = s.solve(tol=1e-9)
    assert iters == 0 and rel <= 1e-9
    try:
        s.reuse_coefficients = True
        s.solve(tol=1e-9)                       # reads a
        _fill(s, [2.0 * a for a in g["a"]], g["b"])
        s.solve(tol=1e-10)
        assert np.abs(s.p.to_numpy() - p).max() <= 1e-7
        s.set_coefficients_changed()
        s.p.from_numpy(np.zeros_like(p))
        s.solve(tol=1e-10)
        assert np.abs(s.p.to_numpy() - 0.5 * p).max() <= 1e-7
        s.reuse_coefficients = False
        _fill(s, [0.0 * a for a in g["a"]], g["b"])
        with pytest.raises(ValueError, match="positive"):
            s.solve(tol=1e-9)
    finally:
        s.reuse_coefficients = False
        _fill(s, g["a"], g["b"])


def test_all_neumann_closed_box():
    """Closed box, Neumann on all six faces, odd-sized grid (12, 9, 10) so that multigrid
    coarsens odd directions (12x9x10 -> 6x5x5 -> 3x3x3 -> 2x2x2). Reference: a random
    mean-zero discrete field p_ref and b = A_h p_ref from the numpy reference operator (a
    compatible rhs). MGPCG and PCG must converge to rel. residual 1e-10, return a mean-zero p
    (|mean| <= 1e-12 * max|p|) and match p_ref to 1e-6 relative (kappa * tol bound)."""
    shape = (12, 9, 10)
    h = (0.1, 0.13, 0.07)
    rng = np.random.default_rng(1)
    a = [1.0 + rng.random((shape[0] + 1, shape[1], shape[2])),
         1.0 + rng.random((shape[0], shape[1] + 1, shape[2])),
         1.0 + rng.random((shape[0], shape[1], shape[2] + 1))]
    p_ref = rng.standard_normal(shape)
    p_ref -= p_ref.mean()
    b = discrete_operator(p_ref, a, h, {})
    s = PressureSolver(shape, h, bc=None, method="mgpcg")
    assert s.singular and s.levels == [(12, 9, 10), (6, 5, 5), (3, 3, 3), (2, 2, 2)]
    for method in ("mgpcg", "cg"):
        _fill(s, a, b, p0=np.ones(shape))  # constant offset in the warm start is projected out
        iters, rel = s.solve(tol=1e-10, max_iter=2000, method=method)
        p = s.p.to_numpy()
        print(method, iters, rel)
        assert rel <= 1e-10
        assert abs(p.mean()) <= 1e-12 * np.abs(p).max()
        assert np.abs(p - p_ref).max() <= 1e-6 * np.abs(p_ref).max()


def test_dirichlet_values_small_grid():
    """Non-zero Dirichlet values on x- (1.5) and y+ (-0.5), Neumann elsewhere, on a small odd
    grid (6, 5, 3). Reference: random p_ref and b = A_h p_ref from the numpy reference
    operator (boundary values included). All three methods reproduce p_ref to 1e-7 relative at
    rel. residual 1e-11."""
    shape, h = (6, 5, 3), (0.2, 0.25, 0.3)
    bc = {"x-": ("dirichlet", 1.5), "y+": ("dirichlet", -0.5), "z-": "neumann"}
    rng = np.random.default_rng(2)
    a = [0.5 + rng.random((7, 5, 3)), 0.5 + rng.random((6, 6, 3)), 0.5 + rng.random((6, 5, 4))]
    p_ref = rng.standard_normal(shape)
    b = discrete_operator(p_ref, a, h, {"x-": ("dirichlet", 1.5), "y+": ("dirichlet", -0.5)})
    s = PressureSolver(shape, h, bc=bc, method="mgpcg")
    for method in ("mgpcg", "cg", "jacobi"):
        _fill(s, a, b)
        iters, rel = s.solve(tol=1e-11, max_iter=100000, method=method)
        assert rel <= 1e-11
        assert np.abs(s.p.to_numpy() - p_ref).max() <= 1e-7 * np.abs(p_ref).max(), method


def test_not_converged_raises(grids):
    """max_iter = 2 cannot reach 1e-12 from p = 0 on 16^3: SolverNotConverged with the
    iteration count and the (true) relative residual in the exception and its message."""
    s = grids[16]["solver"]
    for method in ("mgpcg", "cg", "jacobi"):
        s.p.from_numpy(np.zeros(s.shape))
        with pytest.raises(SolverNotConverged) as info:
            s.solve(tol=1e-12, max_iter=2, check_every=1, method=method)
        e = info.value
        assert e.iterations == 2 and e.residual > 1e-12
        assert "relative residual" in str(e) and f"{e.residual:.3e}" in str(e)


@pytest.mark.parametrize("shape, bc, periodic, serial_below, fused_from", [
    ((32, 32, 32), TOP_DIRICHLET, (), 32768, 1),     # a parallel level above the serial ones (CPU default)
    ((16, 16, 16), TOP_DIRICHLET, (), 4096, 1),      # the same with the GPU's threshold
    ((12, 9, 10), {}, (), 32768, 0),                 # all serial, odd sizes, all Neumann
    ((8, 8, 6), {"z-": ("dirichlet", 1.0)}, (0, 1), 32768, 0),  # periodic x and y
    ((4, 4, 18), TOP_DIRICHLET, (0, 1), 32768, 0),   # the U_mf test's grid
])
def test_fused_serial_levels_equal_the_level_by_level_vcycle(shape, bc, periodic, serial_below, fused_from):
    """The serial levels of a V-cycle run in one kernel (pressure._mg_serial_vcycle, and their
    coefficients by _mg_pack + _mg_serial_coarsen) instead of two launches per level. Reference:
    the level-by-level V-cycle (fuse_serial=False) on the same random coefficients and residual.
    The fused kernel repeats their arithmetic operation for operation, so z = M r must agree bit
    for bit (tolerance zero); the V-cycle has no reductions, so this holds for any thread
    count. Also asserted: which levels were fused, so the comparison is not vacuous. The threshold
(serial_below) is given explicitly, so the layout is the same on every arch."""
    rng = np.random.default_rng(5)
    nx, ny, nz = shape
    a = [0.5 + rng.random((nx + 1, ny, nz)), 0.5 + rng.random((nx, ny + 1, nz)),
         0.5 + rng.random((nx, ny, nz + 1))]
    r = rng.standard_normal(shape)
    z = {}
    for fuse in (True, False):
        s = PressureSolver(shape, (0.01, 0.012, 0.009), bc=bc, method="mgpcg", periodic=periodic,
                           fuse_serial=fuse, serial_below=serial_below)
        assert s._fused_from == (fused_from if fuse else None)
        assert not s._whole or serial_below > 4096  # the GPU threshold on 16^3: no whole solve
        _fill(s, a, np.zeros(shape))
        s._prepare_coefficients()
        s._r.from_numpy(r)
        s._vcycle()
        z[fuse] = s._z.to_numpy()
    assert np.abs(z[True]).max() > 0.0
    assert np.array_equal(z[True], z[False])


@pytest.mark.parametrize("shape, bc, periodic", [
    ((4, 4, 18), TOP_DIRICHLET, (0, 1)),                              # the U_mf test's grid
    ((12, 9, 10), {}, ()),                                            # all Neumann, odd sizes
    ((6, 5, 3), {"x-": ("dirichlet", 1.5), "y+": ("dirichlet", -0.5)}, ()),  # nonzero values
    ((16, 16, 16), TOP_DIRICHLET, ()),                                # the crater scene's grid
])
@pytest.mark.skipif(os.environ.get("DPIB_TEST_ARCH", "cpu") != "cpu",
                    reason="the whole solve in one launch is the CPU's (pressure._whole_solve)")
def test_whole_solve_in_one_launch_equals_the_per_kernel_solve(shape, bc, periodic):
    """On a grid whose every level is serial, solve() runs in one kernel (pressure._whole_solve:
    the coefficients' diagonal and packed levels, the norms, every CG step and V-cycle, the
    host's convergence checks and restarts) instead of ~4 launches per iteration. Reference:
    the per-kernel solve (whole_solve=False) of the same problem; both paths run the same funcs
    on one thread (a small grid's kernels are serial), so p, the iteration count and the
    residual must agree bit for bit (tolerance zero), for MGPCG and Jacobi-PCG, a second solve
    with reused coefficients, a solve stopped by max_iter (SolverNotConverged with the same
    count and residual), coefficients that leave a cell without conductance (the same
    ValueError), a non-finite rhs (SolverNotConverged, NaN) and, with zero boundary values, a zero
    rhs (p = 0, no iteration)."""
    rng = np.random.default_rng(7)
    nx, ny, nz = shape
    a = [0.5 + rng.random((nx + 1, ny, nz)), 0.5 + rng.random((nx, ny + 1, nz)),
         0.5 + rng.random((nx, ny, nz + 1))]
    b, p0 = rng.standard_normal(shape), rng.standard_normal(shape)
    out = {}
    for whole in (True, False):
        s = PressureSolver(shape, (0.01, 0.012, 0.009), bc=bc, method="mgpcg", periodic=periodic,
                           whole_solve=whole, reuse_coefficients=True)
        assert s._whole == whole and s._fused_from == 0
        got = []
        for method in ("mgpcg", "cg"):
            _fill(s, a, b, p0)
            s.set_coefficients_changed()
            got.append((s.solve(tol=1e-10, max_iter=500, method=method), s.p.to_numpy()))
            s.p.from_numpy(p0)
            s.b.from_numpy(0.5 * b)  # the coefficients are reused
            got.append((s.solve(tol=1e-10, max_iter=500, method=method), s.p.to_numpy()))
            s.p.from_numpy(p0)
            with pytest.raises(SolverNotConverged) as info:
                s.solve(tol=1e-12, max_iter=3, check_every=2, method=method)
            got.append(((info.value.iterations, info.value.residual), s.p.to_numpy()))
        if all(v[1] == 0.0 for v in s.bc.values()):  # a zero rhs: p = 0 at once
            s.b.from_numpy(np.zeros(shape))
            s.p.from_numpy(p0)
            assert s.solve(tol=1e-10, max_iter=500) == (0, 0.0)
            assert not s.p.to_numpy().any()
        s.b.from_numpy(np.full(shape, np.nan))
        with pytest.raises(SolverNotConverged) as info:
            s.solve(tol=1e-10, max_iter=500)
        assert info.value.iterations == 0 and np.isnan(info.value.residual)
        bad = [a[0].copy(), np.zeros_like(a[1]), np.zeros_like(a[2])]
        bad[0][:] = 0.0
        s.set_coefficients_changed()
        s.a_x.from_numpy(bad[0]), s.a_y.from_numpy(bad[1]), s.a_z.from_numpy(bad[2])
        with pytest.raises(ValueError, match="positive, finite sum") as info:
            s.solve(tol=1e-10, max_iter=500)
        got.append((str(info.value), None))
        out[whole] = got
    assert len(out[True]) == len(out[False]) == 7
    for (r1, p1), (r2, p2) in zip(out[True], out[False]):
        assert r1 == r2
        if p1 is not None:
            assert np.array_equal(p1, p2)
    assert out[True][0][0][0] > 3  # a solve of several iterations (not vacuous)
