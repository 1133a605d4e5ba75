"""Pressure solvers of the gas phase: variable-coefficient Poisson equation on a cell-centred grid.

Problem
-------
On a box of ``shape = (nx, ny, nz)`` cells with spacings ``spacing = (hx, hy, hz)`` (m) solve

    div(a grad p) = b                                                     (1)

with ``a > 0`` given on cell faces (in the fluid step ``a = eps dt / rho_g`` at faces,
units m^3 s/kg) and ``b`` per cell. Standard 7-point finite-volume form for cell c:

    sum_faces f of c   T_f (p_nb(f) - p_c) = b_c,    T_f = a_f / h^2           (2)

Boundary faces of the box ("x-", "x+", "y-", "y+", "z-", "z+"):

* ``("neumann",)`` / ``"neumann"``: zero normal flux, the boundary face contributes nothing;
* ``("dirichlet", p_bc)``: the value ``p_bc`` sits on the face, half a cell from the centre,
  flux ``a_f (p_bc - p_c) / (h * h/2)``, i.e. ``T_f = 2 a_f / h^2`` to a ghost value ``p_bc``;
* periodic (the axes in ``periodic``, x = 0 and/or y = 1): face 0 and face n are one face, its
  conductance ``T = a_0 / h^2`` couples cell 0 to cell n - 1 (``a`` is read on face 0 only).

The solvers work on the positive form ``L p = g - b`` with ``(L p)_c = D_c p_c - sum T_f p_nb``,
``D_c = sum_f T_f`` (boundary faces included, Neumann ones are zero) and
``g_c = sum_{Dirichlet faces of c} T_f p_bc``. ``L`` is symmetric positive definite when at least
one face is Dirichlet. When every face is Neumann ``L`` is singular (constants in its null space):
the right-hand side is projected onto mean zero (a compatible rhs loses only round-off), every
CG preconditioned residual and the final solution are projected onto mean zero too.

Relative residual (what ``tol`` is compared with and what ``solve`` returns):

    rel_res = ||b - A(p)||_2 / ||b - A(0)||_2 = ||g - b - L p||_2 / ||g - b||_2,

where ``A(p)`` is the left side of (2) with the boundary values applied. For homogeneous
Dirichlet values (the fluid solver's ``p = 0`` outflow) the denominator is ``||b||_2``. In the
all-Neumann case ``b`` is replaced by its mean-zero projection. The returned residual is the
true residual of the returned ``p`` (recomputed at the end), not CG's recursive one.

Methods
-------
* ``"jacobi"``: (weighted) Jacobi, ``p <- p + w (g - b - L p) / D``; ``w = 1`` when a face is
  Dirichlet, ``w = 0.9`` in the all-Neumann case (plain Jacobi does not damp the checkerboard
  mode of a singular problem on this bipartite grid). The baseline: iterations grow like N^2.
* ``"cg"``: conjugate gradients with the diagonal (Jacobi) preconditioner; iterations ~ N per
  dimension.
* ``"mgpcg"``: CG preconditioned by one geometric multigrid V-cycle. Coarse cells aggregate
  2 fine cells per direction (``n -> ceil(n/2)``; a direction with ``n <= 2`` is not coarsened,
  so odd sizes and flat boxes work); coarse face conductances are the sum of the fine
  conductances through the coarse face (boundary faces included, so Dirichlet/Neumann carry over
  to every level), divided by an over-correction factor ``mg_scale`` (default 2: for uniform
  grids this equals re-discretising (2) with the coarse spacing; 1 would be the Galerkin
  operator of piecewise-constant prolongation, which under-corrects smooth errors by 2x).
  Restriction sums the fine residuals of the children, prolongation injects (adds the coarse
  correction to every child). A periodic direction is coarsened only while its count is a
  multiple of 4 (so every level keeps an even count: red-black colouring across the seam); a
  periodic count with few factors of 2 leaves a large coarsest level and costs iterations
  (measured, tol 1e-8: 30 x 30 x 60 periodic in x, y: 30 iterations on a 30 x 30 x 2 coarsest
  level, against 6 for 32 x 32 x 64 or for walls): choose 4 * 2^k cells along a periodic axis. Smoother: red-black Gauss-Seidel, ``mg_sweeps`` (default 3)
  (red, black) pairs before and the mirrored (black, red) pairs after the coarse correction,
  so the V-cycle is a symmetric operator and CG stays valid (measured to 1e-10 on 64^3:
  1 pair per side 34 iterations, 2 pairs 13, 3 pairs 9, the fastest in wall time).
  Coarsening stops when no direction can be coarsened (at most 2 cells, or a periodic count
  that is not a multiple of 4); that level gets
  ``coarse_sweeps`` (default 8) (RB) pairs followed by as many (BR) pairs (palindromic, so
  symmetric). Measured on the manufactured problem of the tests: 6-8 iterations from 16^3 to
  128^3 at tol 1e-8; Jacobi-PCG 110, 220, 440 from 16^3 to 64^3.

Interface
---------
::

    s = PressureSolver(shape=(nx, ny, nz), spacing=(hx, hy, hz),
                       bc={"z+": ("dirichlet", 0.0)},   # unnamed faces: neumann
                       method="mgpcg")                  # "jacobi" | "cg" | "mgpcg"
    s.a_x (nx+1, ny, nz), s.a_y (nx, ny+1, nz), s.a_z (nx, ny, nz+1), s.b (nx, ny, nz)
    s.p (nx, ny, nz)                 # Taichi fields (default float) owned by the solver
    iters, rel_res = s.solve(tol=1e-8, max_iter=1000, check_every=None, method=None)
    s.set_coefficients_changed()     # only needed with reuse_coefficients=True

The caller fills ``a_x, a_y, a_z`` (entries on boundary faces are used only by Dirichlet faces)
and ``b`` with its own kernels or ``from_numpy`` and reads ``p``. ``solve`` warm-starts from the
current ``p`` and writes the result back into ``p``; by default it re-reads the coefficients on
every call (about the cost of one smoothing sweep). With ``reuse_coefficients=True`` the
coefficients (and the coarse levels) are read once and again only after
``set_coefficients_changed()``. ``method`` in ``solve`` may override the construction method
(``"mgpcg"`` only if the solver was built with it, since only then are the coarse levels
allocated). Convergence is checked on the host every ``check_every`` iterations (defaults:
jacobi 100, cg 10, mgpcg 2); in between, the iteration runs without host round trips (the
CG scalars alpha, beta live in a small device array). If ``rel_res > tol`` after ``max_iter``
iterations, ``p`` holds the last iterate and :class:`SolverNotConverged` is raised.

Implementation notes
--------------------
Every Taichi field and ndarray is allocated in the constructor, never in ``solve``. The
numerical kernels are module-level and take ``ti.types.ndarray`` arguments, so they compile
once per process for every level and every solver instance (fields passed as ``ti.template()``
would compile again for each level and instance); only the three small kernels that copy
between the public fields and the internal arrays are compiled per instance.

Kernel launches cost about 0.2 ms each on the 2-core test machine, so work is fused: one CG
step (q = L d, alpha, x and r update, ||r||^2) is one kernel, the preconditioner application
plus the new direction another; each multigrid level costs two launches per V-cycle (down:
zero, pre-smoothing, restriction; up: prolongation, post-smoothing; the sweeps are unrolled
with ``ti.static`` into consecutive top-level loops, each parallel), the coarsest level one
(a serial kernel); Jacobi runs two sweeps per launch (so its iteration count is even).
Levels below SERIAL_BELOW = 32768 cells (on a GPU 4096) run their loops on one thread, and when
there are two or more such levels they run in one launch (``fuse_serial``, default on): the serial
levels are packed one after another into flat arrays and one serial kernel does their whole part
of the V-cycle (_mg_serial_vcycle; their coefficients likewise, _mg_pack and _mg_serial_coarsen),
with the arithmetic of the per-level kernels operation for operation, so the bits are the same
(tests/validation/test_poisson.py). A launch with ndarray arguments costs ~50-150 us on the CPU
from Python, the loops of a level of a few hundred cells a few us: on the U_mf test's 4 x 4 x 18
grid a V-cycle took ~2.0-2.7 ms in nine launches and takes ~0.2 ms in one, and that test's bed
preparation 27.4 s -> 19.3 s (benchmarks/RESULTS.md). When every level is serial (a fine grid
below 32768 cells) and on the CPU, a cg or mgpcg ``solve`` is one launch after the loads of the
coefficients and the rhs (``whole_solve``, default on; _whole_solve): the same funcs as the per-
kernel path, the host's convergence checks done in the kernel in f64, so the same bits
(test_poisson.py); on the U_mf grid an MGPCG solve of 10 iterations took 17.7 ms and takes 4.0 ms,
a flow step of that test 20.6 ms -> 7.4 ms. A small grid's per-kernel loops run on one thread too,
so its reductions add in one order. Why 32768 (it was 4096 until session 11): an MGPCG solve (tol
1e-8, a Dirichlet top, random coefficients, 2 threads) with every level on one thread, in one
launch, took 0.35x / 0.31x (min / median) of the per-kernel path with parallel loops on the levels
of 4096 cells or more at 16^3, 0.32x / 0.41x at 16 x 16 x 24, 0.63x / 0.64x at 32^3, 0.77x / 0.62x
at 30 x 30 x 60 and 1.08x / 0.92x at 48^3 (benchmarks/RESULTS.md, "Small grids' pressure solve on
one thread"; an earlier run: 1.16x at 64^3): the parallel loops' launches and wake-ups outweigh
the second core up to ~10^5 cells on 2 cores. The threshold is per level: with 32768 a fine grid
of 32768 cells or more (32^3, the paper's 30 x 30 x 60) keeps its fine level parallel, where a
machine with more cores may well do better, and its coarser levels join the serial kernel (30 x 30
x 60: 0.85x / 0.89x).

All loops are parallel over the (i, j) columns with a serial inner loop over k: on the CPU this is
3x faster than a 3-D loop over ndarray shapes and lets every reduction add one float atomic per
column instead of one per cell (20x faster). On a GPU this gives nx * ny threads per loop (900 for
the paper's 30 x 30 x 60 grid); acceptable at that size, where launch latency dominates anyway.

Determinism: on grids of serial_below cells or more (SERIAL_BELOW on the CPU, SERIAL_BELOW_GPU on
a GPU) the dot products and norms are float atomic reductions (one atomic per column), so CG's
alpha and beta, and with them the iterates, can differ in the last bits between runs and thread
counts (smaller grids: one thread, one order). Jacobi and the multigrid sweeps themselves are
gather-only and deterministic.
"""

import math

import numpy as np
import taichi as ti

FACES = ("x-", "x+", "y-", "y+", "z-", "z+")
METHODS = ("jacobi", "cg", "mgpcg")

# slots of the per-solver scalar array
_RR, _FF, _RZ, _RZN, _DQ, _ALPHA, _BETA, _SUM, _DMIN = range(9)
_NSCAL = 9

_A3 = ti.types.ndarray(ndim=3)
_PER = ti.types.vector(3, ti.i32)  # 1 on a periodic axis
_A1 = ti.types.ndarray(ndim=1)

# Loop shape used by every kernel below: the outermost (parallel) loop runs over the (i, j)
# columns and an inner serial loop over k. Measured on the 2-core CPU for 64^3 cells this is
# 3x faster than a 3-D ndrange over ndarray shapes (which pays integer divisions per cell),
# and a reduction summed per column with one float atomic per column is 20x faster than one
# atomic per cell into a device array.


class SolverNotConverged(RuntimeError):
    """The pressure solve did not reach its tolerance within ``max_iter`` iterations."""

    def __init__(self, method: str, iterations: int, residual: float, tol: float):
        self.method = method
        self.iterations = iterations
        self.residual = residual
        self.tol = tol
        super().__init__(
            f"pressure solver {method!r} did not converge: relative residual "
            f"{residual:.3e} > tol {tol:.3e} after {iterations} iterations")


# ----------------------------------------------------------------------------- stencil helpers

@ti.func
def _lap(Tx: ti.template(), Ty: ti.template(), Tz: ti.template(), diag: ti.template(),
         x: ti.template(), i, j, k, per):
    """(L x)_ijk = D_c x_c - sum over interior (and periodic) faces T_f x_nb  (positive form
    of (2))."""
    nx, ny, nz = x.shape[0], x.shape[1], x.shape[2]
    s = diag[i, j, k] * x[i, j, k]
    if i > 0:
        s -= Tx[i, j, k] * x[i - 1, j, k]
    elif per[0]:
        s -= Tx[0, j, k] * x[nx - 1, j, k]
    if i < nx - 1:
        s -= Tx[i + 1, j, k] * x[i + 1, j, k]
    elif per[0]:
        s -= Tx[nx, j, k] * x[0, j, k]
    if j > 0:
        s -= Ty[i, j, k] * x[i, j - 1, k]
    elif per[1]:
        s -= Ty[i, 0, k] * x[i, ny - 1, k]
    if j < ny - 1:
        s -= Ty[i, j + 1, k] * x[i, j + 1, k]
    elif per[1]:
        s -= Ty[i, ny, k] * x[i, 0, k]
    if k > 0:
        s -= Tz[i, j, k] * x[i, j, k - 1]
    if k < nz - 1:
        s -= Tz[i, j, k + 1] * x[i, j, k + 1]
    return s


@ti.func
def _gs_colour(f: ti.template(), Tx: ti.template(), Ty: ti.template(), Tz: ti.template(),
               diag: ti.template(), x: ti.template(), colour: ti.template(),
               serial: ti.template(), per):
    """Gauss-Seidel on the cells with (i+j+k) % 2 == colour: x_c += (f - L x)_c / D_c, i.e.
    x_c = (f_c + sum T_f x_nb) / D_c. One colour couples only to the other, so the update is
    order-independent (deterministic)."""
    nx, ny, nz = x.shape[0], x.shape[1], x.shape[2]
    ti.loop_config(serialize=serial)
    for ij in range(nx * ny):
        i, j = ij // ny, ij % ny
        k0 = (i + j + colour) % 2
        for kh in range((nz - k0 + 1) // 2):
            k = k0 + 2 * kh
            x[i, j, k] += (f[i, j, k] - _lap(Tx, Ty, Tz, diag, x, i, j, k, per)) / diag[i, j, k]


@ti.func
def _zero(x: ti.template(), serial: ti.template()):
    nx, ny, nz = x.shape[0], x.shape[1], x.shape[2]
    ti.loop_config(serialize=serial)
    for ij in range(nx * ny):
        i, j = ij // ny, ij % ny
        for k in range(nz):
            x[i, j, k] = 0.0


@ti.func
def _project_mean_zero(scal: ti.template(), x: ti.template(), serial: ti.template()):
    """x <- x - mean(x); scal[_SUM] is scratch (float atomics, one per column)."""
    nx, ny, nz = x.shape[0], x.shape[1], x.shape[2]
    scal[_SUM] = 0.0
    ti.loop_config(serialize=serial)
    for ij in range(nx * ny):
        i, j = ij // ny, ij % ny
        s = 0.0
        for k in range(nz):
            s += x[i, j, k]
        scal[_SUM] += s
    scal[_SUM] = scal[_SUM] / (nx * ny * nz)
    ti.loop_config(serialize=serial)
    for ij in range(nx * ny):
        i, j = ij // ny, ij % ny
        for k in range(nz):
            x[i, j, k] -= scal[_SUM]


# ----------------------------------------------------------------------------- generic kernels

@ti.kernel
def _fill(value: float, x: _A3):
    """x = value. Writes x."""
    nx, ny, nz = x.shape[0], x.shape[1], x.shape[2]
    for ij in range(nx * ny):
        i, j = ij // ny, ij % ny
        for k in range(nz):
            x[i, j, k] = value


@ti.kernel
def _copy(src: _A3, dst: _A3):
    """dst = src. Reads src; writes dst."""
    nx, ny, nz = dst.shape[0], dst.shape[1], dst.shape[2]
    for ij in range(nx * ny):
        i, j = ij // ny, ij % ny
        for k in range(nz):
            dst[i, j, k] = src[i, j, k]


@ti.func
def _build_diag_f(Tx: ti.template(), Ty: ti.template(), Tz: ti.template(), diag: ti.template(),
                  serial: ti.template()):
    nx, ny, nz = diag.shape[0], diag.shape[1], diag.shape[2]
    ti.loop_config(serialize=serial)
    for ij in range(nx * ny):
        i, j = ij // ny, ij % ny
        for k in range(nz):
            diag[i, j, k] = (Tx[i, j, k] + Tx[i + 1, j, k] + Ty[i, j, k] + Ty[i, j + 1, k]
                             + Tz[i, j, k] + Tz[i, j, k + 1])


@ti.kernel
def _build_diag(Tx: _A3, Ty: _A3, Tz: _A3, diag: _A3, serial: ti.template()):
    """D_c = sum of the six face conductances of c (boundary faces: 2a/h^2 or 0).
    Reads Tx, Ty, Tz; writes diag."""
    _build_diag_f(Tx, Ty, Tz, diag, serial)


@ti.func
def _diag_check_f(diag: ti.template(), scal: ti.template(), serial: ti.template()):
    nx, ny, nz = diag.shape[0], diag.shape[1], diag.shape[2]
    scal[_DMIN] = diag[0, 0, 0]
    scal[_SUM] = 0.0
    ti.loop_config(serialize=serial)
    for ij in range(nx * ny):
        i, j = ij // ny, ij % ny
        s = 0.0
        m = diag[i, j, 0]
        for k in range(nz):
            s += diag[i, j, k]
            m = ti.min(m, diag[i, j, k])
        ti.atomic_min(scal[_DMIN], m)
        scal[_SUM] += s


@ti.kernel
def _diag_check(diag: _A3, scal: _A1, serial: ti.template()):
    """scal[_DMIN] = min D_c, scal[_SUM] = sum D_c (NaN/inf propagate into the sum).
    Reads diag; writes scal[_DMIN], scal[_SUM]."""
    _diag_check_f(diag, scal, serial)


@ti.kernel
def _mean_zero(scal: _A1, x: _A3, serial: ti.template()):
    """x <- x - mean(x) (projection onto the complement of the constants).
    Reads and writes x; scal[_SUM] is scratch."""
    _project_mean_zero(scal, x, serial)


@ti.func
def _norm2_f(x: ti.template(), slot, scal: ti.template(), serial: ti.template()):
    nx, ny, nz = x.shape[0], x.shape[1], x.shape[2]
    scal[slot] = 0.0
    ti.loop_config(serialize=serial)
    for ij in range(nx * ny):
        i, j = ij // ny, ij % ny
        s = 0.0
        for k in range(nz):
            s += x[i, j, k] * x[i, j, k]
        scal[slot] += s


@ti.kernel
def _norm2(x: _A3, slot: ti.i32, scal: _A1, serial: ti.template()):
    """scal[slot] = sum x^2. Reads x; writes scal[slot]."""
    _norm2_f(x, slot, scal, serial)


@ti.func
def _residual_f(f: ti.template(), x: ti.template(), Tx: ti.template(), Ty: ti.template(),
                Tz: ti.template(), diag: ti.template(), per, r: ti.template(), scal: ti.template(),
                serial: ti.template()):
    nx, ny, nz = x.shape[0], x.shape[1], x.shape[2]
    scal[_RR] = 0.0
    ti.loop_config(serialize=serial)
    for ij in range(nx * ny):
        i, j = ij // ny, ij % ny
        s = 0.0
        for k in range(nz):
            v = f[i, j, k] - _lap(Tx, Ty, Tz, diag, x, i, j, k, per)
            r[i, j, k] = v
            s += v * v
        scal[_RR] += s


@ti.kernel
def _residual(f: _A3, x: _A3, Tx: _A3, Ty: _A3, Tz: _A3, diag: _A3, per: _PER, r: _A3, scal: _A1,
              serial: ti.template()):
    """r = f - L x, scal[_RR] = ||r||^2. Reads f, x, T*, diag; writes r, scal[_RR]."""
    _residual_f(f, x, Tx, Ty, Tz, diag, per, r, scal, serial)


# ----------------------------------------------------------------------------- Jacobi

@ti.kernel
def _jacobi_pair(f: _A3, Tx: _A3, Ty: _A3, Tz: _A3, diag: _A3, per: _PER, w: float,
                 x: _A3, xn: _A3, scal: _A1):
    """Two weighted Jacobi sweeps x -> xn -> x with y_new = y + w (f - L y) / D;
    scal[_RR] = ||f - L xn||^2 (residual of the intermediate iterate).
    Reads f, T*, diag; reads and writes x; writes xn (scratch), scal[_RR]."""
    nx, ny, nz = x.shape[0], x.shape[1], x.shape[2]
    for ij in range(nx * ny):
        i, j = ij // ny, ij % ny
        for k in range(nz):
            v = f[i, j, k] - _lap(Tx, Ty, Tz, diag, x, i, j, k, per)
            xn[i, j, k] = x[i, j, k] + w * v / diag[i, j, k]
    scal[_RR] = 0.0
    for ij in range(nx * ny):
        i, j = ij // ny, ij % ny
        s = 0.0
        for k in range(nz):
            v = f[i, j, k] - _lap(Tx, Ty, Tz, diag, xn, i, j, k, per)
            x[i, j, k] = xn[i, j, k] + w * v / diag[i, j, k]
            s += v * v
        scal[_RR] += s


# ----------------------------------------------------------------------------- CG pieces

@ti.func
def _cg_step_f(Tx: ti.template(), Ty: ti.template(), Tz: ti.template(), diag: ti.template(), per,
               d: ti.template(), q: ti.template(), x: ti.template(), r: ti.template(),
               scal: ti.template(), serial: ti.template()):
    nx, ny, nz = x.shape[0], x.shape[1], x.shape[2]
    scal[_DQ] = 0.0
    ti.loop_config(serialize=serial)
    for ij in range(nx * ny):
        i, j = ij // ny, ij % ny
        s = 0.0
        for k in range(nz):
            v = _lap(Tx, Ty, Tz, diag, d, i, j, k, per)
            q[i, j, k] = v
            s += v * d[i, j, k]
        scal[_DQ] += s
    scal[_ALPHA] = 0.0
    if scal[_DQ] != 0.0:
        scal[_ALPHA] = scal[_RZ] / scal[_DQ]
    scal[_RR] = 0.0
    ti.loop_config(serialize=serial)
    for ij in range(nx * ny):
        i, j = ij // ny, ij % ny
        s = 0.0
        for k in range(nz):
            x[i, j, k] += scal[_ALPHA] * d[i, j, k]
            v = r[i, j, k] - scal[_ALPHA] * q[i, j, k]
            r[i, j, k] = v
            s += v * v
        scal[_RR] += s


@ti.kernel
def _cg_step(Tx: _A3, Ty: _A3, Tz: _A3, diag: _A3, per: _PER, d: _A3, q: _A3, x: _A3, r: _A3,
             scal: _A1, serial: ti.template()):
    """The CG step along d: q = L d, alpha = (r.z) / (d.q) (0 if d.q = 0), x += alpha d,
    r -= alpha q, scal[_RR] = ||r||^2.
    Reads T*, diag, d, scal[_RZ]; writes q, x, r, scal[_DQ, _ALPHA, _RR]."""
    _cg_step_f(Tx, Ty, Tz, diag, per, d, q, x, r, scal, serial)


@ti.func
def _cg_direction_f(diag: ti.template(), r: ti.template(), restart, jacobi: ti.template(),
                    project: ti.template(), z: ti.template(), d: ti.template(), scal: ti.template(),
                    serial: ti.template()):
    nx, ny, nz = r.shape[0], r.shape[1], r.shape[2]
    if ti.static(jacobi):
        ti.loop_config(serialize=serial)
        for ij in range(nx * ny):
            i, j = ij // ny, ij % ny
            for k in range(nz):
                z[i, j, k] = r[i, j, k] / diag[i, j, k]
    if ti.static(project):
        _project_mean_zero(scal, z, serial)
    scal[_RZN] = 0.0
    ti.loop_config(serialize=serial)
    for ij in range(nx * ny):
        i, j = ij // ny, ij % ny
        s = 0.0
        for k in range(nz):
            s += r[i, j, k] * z[i, j, k]
        scal[_RZN] += s
    scal[_BETA] = 0.0
    if restart == 0 and scal[_RZ] != 0.0:
        scal[_BETA] = scal[_RZN] / scal[_RZ]
    ti.loop_config(serialize=serial)
    for ij in range(nx * ny):
        i, j = ij // ny, ij % ny
        for k in range(nz):
            d[i, j, k] = z[i, j, k] + scal[_BETA] * d[i, j, k]
    scal[_RZ] = scal[_RZN]


@ti.kernel
def _cg_direction(diag: _A3, r: _A3, restart: ti.i32, jacobi: ti.template(),
                  project: ti.template(), z: _A3, d: _A3, scal: _A1, serial: ti.template()):
    """Preconditioned residual and new direction. If jacobi: z = r / D (else z was written by
    the V-cycle); if project: z <- z - mean(z) (all-Neumann). (r.z)_new = r . z,
    beta = (r.z)_new / (r.z)_old (0 on restart), d = z + beta d, (r.z)_old = (r.z)_new.
    Reads diag, r, scal[_RZ]; writes z, d, scal[_RZN, _BETA, _RZ]."""
    _cg_direction_f(diag, r, restart, jacobi, project, z, d, scal, serial)


# ----------------------------------------------------------------------------- multigrid pieces

@ti.kernel
def _mg_down(f: _A3, Tx: _A3, Ty: _A3, Tz: _A3, diag: _A3, per: _PER, rx: ti.i32, ry: ti.i32,
             rz: ti.i32, sweeps: ti.template(), serial: ti.template(), x: _A3, fc: _A3):
    """Descending half of the V-cycle on one level: x = 0, `sweeps` Gauss-Seidel pairs
    (red, black), then fc_I = sum over the children c of coarse cell I of (f - L x)_c
    (restriction R = P^T of the injection prolongation P). serial: run the loops on one thread
    (small levels, where the parallel start-up costs more than the work).
    Reads f, T*, diag; writes x, fc."""
    _zero(x, serial)
    for _ in ti.static(range(sweeps)):
        _gs_colour(f, Tx, Ty, Tz, diag, x, 0, serial, per)
        _gs_colour(f, Tx, Ty, Tz, diag, x, 1, serial, per)
    nx, ny, nz = x.shape[0], x.shape[1], x.shape[2]
    ncx, ncy, ncz = fc.shape[0], fc.shape[1], fc.shape[2]
    ti.loop_config(serialize=serial)
    for IJ in range(ncx * ncy):
        I, J = IJ // ncy, IJ % ncy
        for K in range(ncz):
            s = 0.0
            for a in range(rx):
                for b in range(ry):
                    for c in range(rz):
                        i, j, k = rx * I + a, ry * J + b, rz * K + c
                        if i < nx and j < ny and k < nz:
                            s += f[i, j, k] - _lap(Tx, Ty, Tz, diag, x, i, j, k, per)
            fc[I, J, K] = s


@ti.kernel
def _mg_up(xc: _A3, rx: ti.i32, ry: ti.i32, rz: ti.i32, f: _A3, Tx: _A3, Ty: _A3, Tz: _A3,
           diag: _A3, per: _PER, sweeps: ti.template(), serial: ti.template(), x: _A3):
    """Ascending half of the V-cycle on one level: x_c += xc_{parent(c)} (piecewise-constant
    prolongation), then `sweeps` Gauss-Seidel pairs (black, red), the mirror of _mg_down.
    Reads xc, f, T*, diag; reads and writes x."""
    nx, ny, nz = x.shape[0], x.shape[1], x.shape[2]
    ti.loop_config(serialize=serial)
    for ij in range(nx * ny):
        i, j = ij // ny, ij % ny
        for k in range(nz):
            x[i, j, k] += xc[i // rx, j // ry, k // rz]
    for _ in ti.static(range(sweeps)):
        _gs_colour(f, Tx, Ty, Tz, diag, x, 1, serial, per)
        _gs_colour(f, Tx, Ty, Tz, diag, x, 0, serial, per)


@ti.kernel
def _mg_coarsest(f: _A3, Tx: _A3, Ty: _A3, Tz: _A3, diag: _A3, per: _PER, sweeps: ti.i32, x: _A3):
    """Coarsest level (at most 2 cells per direction without periodic axes): x = 0, `sweeps` Gauss-Seidel pairs
    (red, black) and then `sweeps` pairs (black, red) - a palindromic, hence symmetric,
    sequence - on one thread. Reads f, T*, diag; writes x."""
    nx, ny, nz = x.shape[0], x.shape[1], x.shape[2]
    ti.loop_config(serialize=True)
    for _ in range(1):
        for i, j, k in ti.ndrange(nx, ny, nz):
            x[i, j, k] = 0.0
        for h in range(2 * sweeps):
            for cc in range(2):
                colour = ti.select(h < sweeps, cc, 1 - cc)
                for i, j, k in ti.ndrange(nx, ny, nz):
                    if (i + j + k) % 2 == colour:
                        x[i, j, k] += ((f[i, j, k] - _lap(Tx, Ty, Tz, diag, x, i, j, k, per))
                                       / diag[i, j, k])


@ti.kernel
def _coarsen_coeffs(Tx: _A3, Ty: _A3, Tz: _A3, rx: ti.i32, ry: ti.i32, rz: ti.i32,
                    inv_scale: float, Tcx: _A3, Tcy: _A3, Tcz: _A3, diag_c: _A3):
    """Coarse face conductance = (sum of the fine conductances through the coarse face) *
    inv_scale; coarse diagonal = sum of its six coarse face conductances. Coarse face I
    (normal x) lies on fine face min(rx I, nx); the transverse fine cells are the children
    (ry J + b, rz K + c) that exist. Boundary faces are coarsened the same way, so Dirichlet
    (2a/h^2) and Neumann (0) carry over. Reads T*; writes Tc*, diag_c."""
    nx, ny, nz = Tx.shape[0] - 1, Tx.shape[1], Tx.shape[2]
    for I, J, K in ti.ndrange(Tcx.shape[0], Tcx.shape[1], Tcx.shape[2]):
        fi = ti.min(rx * I, nx)
        s = 0.0
        for b, c in ti.ndrange(ry, rz):
            j, k = ry * J + b, rz * K + c
            if j < ny and k < nz:
                s += Tx[fi, j, k]
        Tcx[I, J, K] = s * inv_scale
    for I, J, K in ti.ndrange(Tcy.shape[0], Tcy.shape[1], Tcy.shape[2]):
        fj = ti.min(ry * J, ny)
        s = 0.0
        for a, c in ti.ndrange(rx, rz):
            i, k = rx * I + a, rz * K + c
            if i < nx and k < nz:
                s += Ty[i, fj, k]
        Tcy[I, J, K] = s * inv_scale
    for I, J, K in ti.ndrange(Tcz.shape[0], Tcz.shape[1], Tcz.shape[2]):
        fk = ti.min(rz * K, nz)
        s = 0.0
        for a, b in ti.ndrange(rx, ry):
            i, j = rx * I + a, ry * J + b
            if i < nx and j < ny:
                s += Tz[i, j, fk]
        Tcz[I, J, K] = s * inv_scale
    for I, J, K in ti.ndrange(diag_c.shape[0], diag_c.shape[1], diag_c.shape[2]):
        diag_c[I, J, K] = (Tcx[I, J, K] + Tcx[I + 1, J, K] + Tcy[I, J, K] + Tcy[I, J + 1, K]
                           + Tcz[I, J, K] + Tcz[I, J, K + 1])


# ----------------------------------------------------------------------------- the small levels in one launch
# The serial levels (fewer than serial_below cells) of a V-cycle, stored one after another in flat
# arrays (F, X, DIAG per cell; TX, TY, TZ per face) and run in one serial kernel: a launch with
# ndarray arguments costs ~50-150 us on the CPU, the loops of a level of a few hundred cells a few
# us, so for a small grid the per-level launches were the whole V-cycle. Packed level q occupies
# cells meta[q, 6] + (i ny + j) nz + k and x-faces meta[q, 7] + (i ny + j) nz + k (i <= nx),
# y-faces meta[q, 8] + (i (ny + 1) + j) nz + k, z-faces meta[q, 9] + (i ny + j)(nz + 1) + k;
# meta[q, 0:3] = (nx, ny, nz), meta[q, 3:6] = the ratio to level q + 1. The arithmetic is that of
# _mg_down, _mg_coarsest, _mg_up and _coarsen_coeffs operation for operation (the same bits:
# tests/validation/test_poisson.py compares the two paths).
_MI = ti.types.ndarray(dtype=ti.i32, ndim=2)
_NMETA = 10


@ti.func
def _meta(meta: ti.template(), q):
    return ti.Vector([meta[q, c] for c in ti.static(range(_NMETA))], ti.i32)


@ti.func
def _plap(TX: ti.template(), TY: ti.template(), TZ: ti.template(), DIAG: ti.template(),
          X: ti.template(), m, i, j, k, per):
    """_lap on packed level m (meta row): the same terms in the same order."""
    nx, ny, nz, oc, ox, oy, oz = m[0], m[1], m[2], m[6], m[7], m[8], m[9]
    c = oc + (i * ny + j) * nz + k
    s = DIAG[c] * X[c]
    if i > 0:
        s -= TX[ox + (i * ny + j) * nz + k] * X[c - ny * nz]
    elif per[0]:
        s -= TX[ox + j * nz + k] * X[oc + ((nx - 1) * ny + j) * nz + k]
    if i < nx - 1:
        s -= TX[ox + ((i + 1) * ny + j) * nz + k] * X[c + ny * nz]
    elif per[0]:
        s -= TX[ox + (nx * ny + j) * nz + k] * X[oc + j * nz + k]
    if j > 0:
        s -= TY[oy + (i * (ny + 1) + j) * nz + k] * X[c - nz]
    elif per[1]:
        s -= TY[oy + i * (ny + 1) * nz + k] * X[oc + (i * ny + ny - 1) * nz + k]
    if j < ny - 1:
        s -= TY[oy + (i * (ny + 1) + j + 1) * nz + k] * X[c + nz]
    elif per[1]:
        s -= TY[oy + (i * (ny + 1) + ny) * nz + k] * X[oc + i * ny * nz + k]
    if k > 0:
        s -= TZ[oz + (i * ny + j) * (nz + 1) + k] * X[c - 1]
    if k < nz - 1:
        s -= TZ[oz + (i * ny + j) * (nz + 1) + k + 1] * X[c + 1]
    return s


@ti.func
def _pgs_colour(F: ti.template(), TX: ti.template(), TY: ti.template(), TZ: ti.template(),
                DIAG: ti.template(), X: ti.template(), m, colour, per):
    """_gs_colour on packed level m."""
    nx, ny, nz, oc = m[0], m[1], m[2], m[6]
    for ij in range(nx * ny):
        i, j = ij // ny, ij % ny
        k0 = (i + j + colour) % 2
        for kh in range((nz - k0 + 1) // 2):
            k = k0 + 2 * kh
            c = oc + (i * ny + j) * nz + k
            X[c] += (F[c] - _plap(TX, TY, TZ, DIAG, X, m, i, j, k, per)) / DIAG[c]


@ti.func
def _mg_pack_f(Tx: ti.template(), Ty: ti.template(), Tz: ti.template(), diag: ti.template(),
               meta: ti.template(), TX: ti.template(), TY: ti.template(), TZ: ti.template(),
               DIAG: ti.template()):
    ti.loop_config(serialize=True)
    for _ in range(1):
        m = _meta(meta, 0)
        nx, ny, nz = m[0], m[1], m[2]
        for i, j, k in ti.ndrange(nx + 1, ny, nz):
            TX[m[7] + (i * ny + j) * nz + k] = Tx[i, j, k]
        for i, j, k in ti.ndrange(nx, ny + 1, nz):
            TY[m[8] + (i * (ny + 1) + j) * nz + k] = Ty[i, j, k]
        for i, j, k in ti.ndrange(nx, ny, nz + 1):
            TZ[m[9] + (i * ny + j) * (nz + 1) + k] = Tz[i, j, k]
        for i, j, k in ti.ndrange(nx, ny, nz):
            DIAG[m[6] + (i * ny + j) * nz + k] = diag[i, j, k]


@ti.kernel
def _mg_pack(Tx: _A3, Ty: _A3, Tz: _A3, diag: _A3, meta: _MI, TX: _A1, TY: _A1, TZ: _A1,
             DIAG: _A1):
    """The first serial level's conductances and diagonal into packed level 0.
    Reads T*, diag; writes TX, TY, TZ, DIAG (level 0)."""
    _mg_pack_f(Tx, Ty, Tz, diag, meta, TX, TY, TZ, DIAG)


@ti.func
def _mg_serial_coarsen_f(meta: ti.template(), nlev, inv_scale, TX: ti.template(), TY: ti.template(),
                         TZ: ti.template(), DIAG: ti.template()):
    ti.loop_config(serialize=True)
    for _ in range(1):
        for q in range(1, nlev):
            f = _meta(meta, q - 1)
            m = _meta(meta, q)
            nx, ny, nz, rx, ry, rz = f[0], f[1], f[2], f[3], f[4], f[5]
            ncx, ncy, ncz = m[0], m[1], m[2]
            for I, J, K in ti.ndrange(ncx + 1, ncy, ncz):
                fi = ti.min(rx * I, nx)
                s = 0.0
                for b, c in ti.ndrange(ry, rz):
                    j, k = ry * J + b, rz * K + c
                    if j < ny and k < nz:
                        s += TX[f[7] + (fi * ny + j) * nz + k]
                TX[m[7] + (I * ncy + J) * ncz + K] = s * inv_scale
            for I, J, K in ti.ndrange(ncx, ncy + 1, ncz):
                fj = ti.min(ry * J, ny)
                s = 0.0
                for a, c in ti.ndrange(rx, rz):
                    i, k = rx * I + a, rz * K + c
                    if i < nx and k < nz:
                        s += TY[f[8] + (i * (ny + 1) + fj) * nz + k]
                TY[m[8] + (I * (ncy + 1) + J) * ncz + K] = s * inv_scale
            for I, J, K in ti.ndrange(ncx, ncy, ncz + 1):
                fk = ti.min(rz * K, nz)
                s = 0.0
                for a, b in ti.ndrange(rx, ry):
                    i, j = rx * I + a, ry * J + b
                    if i < nx and j < ny:
                        s += TZ[f[9] + (i * ny + j) * (nz + 1) + fk]
                TZ[m[9] + (I * ncy + J) * (ncz + 1) + K] = s * inv_scale
            for I, J, K in ti.ndrange(ncx, ncy, ncz):
                DIAG[m[6] + (I * ncy + J) * ncz + K] = (
                    TX[m[7] + (I * ncy + J) * ncz + K] + TX[m[7] + ((I + 1) * ncy + J) * ncz + K]
                    + TY[m[8] + (I * (ncy + 1) + J) * ncz + K] + TY[m[8] + (I * (ncy + 1) + J + 1) * ncz + K]
                    + TZ[m[9] + (I * ncy + J) * (ncz + 1) + K] + TZ[m[9] + (I * ncy + J) * (ncz + 1) + K + 1])


@ti.kernel
def _mg_serial_coarsen(meta: _MI, nlev: ti.i32, inv_scale: float, TX: _A1, TY: _A1, TZ: _A1,
                       DIAG: _A1):
    """_coarsen_coeffs for packed levels 1 .. nlev - 1, each from the one above, on one thread.
    Reads and writes TX, TY, TZ, DIAG."""
    _mg_serial_coarsen_f(meta, nlev, inv_scale, TX, TY, TZ, DIAG)


@ti.kernel
def _mg_serial_vcycle(f0: _A3, x0: _A3, meta: _MI, nlev: ti.i32, per: _PER, sweeps: ti.i32,
                      coarse_sweeps: ti.i32, F: _A1, X: _A1, TX: _A1, TY: _A1, TZ: _A1, DIAG: _A1):
    """The V-cycle below (and including) the first serial level, in one launch: f0 (that level's
    rhs) into packed level 0; then phases ph = 0 .. 2 nlev - 2 on level q = ph going down and
    back up: on each level but the last, what _mg_down does (x = 0, `sweeps` (red, black) pairs,
    restriction); on the last, _mg_coarsest (x = 0, `coarse_sweeps` (red, black) pairs, as many
    (black, red)); back up, _mg_up (prolongation, `sweeps` (black, red) pairs); then packed level
    0's correction into x0. One Gauss-Seidel body serves every phase (a smaller kernel to compile;
    within one colour the cell order does not change the bits). Reads f0, meta, TX, TY, TZ, DIAG;
    writes F, X, x0."""
    _mg_serial_vcycle_f(f0, x0, meta, nlev, per, sweeps, coarse_sweeps, F, X, TX, TY, TZ, DIAG)


@ti.func
def _mg_serial_vcycle_f(f0: ti.template(), x0: ti.template(), meta: ti.template(), nlev, per, sweeps,
                        coarse_sweeps, F: ti.template(), X: ti.template(), TX: ti.template(),
                        TY: ti.template(), TZ: ti.template(), DIAG: ti.template()):
    ti.loop_config(serialize=True)
    for _ in range(1):
        m0 = _meta(meta, 0)
        for i, j, k in ti.ndrange(m0[0], m0[1], m0[2]):
            F[m0[6] + (i * m0[1] + j) * m0[2] + k] = f0[i, j, k]
        for ph in range(2 * nlev - 1):
            q = ti.select(ph < nlev, ph, 2 * nlev - 2 - ph)
            m = _meta(meta, q)
            nx, ny, nz, rx, ry, rz = m[0], m[1], m[2], m[3], m[4], m[5]
            if ph < nlev:  # down, or the coarsest level: zero start
                for c in range(nx * ny * nz):
                    X[m[6] + c] = 0.0
            else:  # up: x_c += x of the parent (piecewise-constant prolongation)
                mc = _meta(meta, q + 1)
                for ij in range(nx * ny):
                    i, j = ij // ny, ij % ny
                    for k in range(nz):
                        X[m[6] + (i * ny + j) * nz + k] += X[mc[6] + ((i // rx) * mc[1] + j // ry) * mc[2] + k // rz]
            pairs = ti.select(ph == nlev - 1, 2 * coarse_sweeps, sweeps)
            for h in range(pairs):
                for cc in range(2):
                    colour = cc
                    if ph > nlev - 1 or (ph == nlev - 1 and h >= coarse_sweeps):
                        colour = 1 - cc
                    _pgs_colour(F, TX, TY, TZ, DIAG, X, m, colour, per)
            if ph < nlev - 1:  # restriction: f of the coarse cell = sum of its children's residuals
                mc = _meta(meta, q + 1)
                ncx, ncy, ncz = mc[0], mc[1], mc[2]
                for IJ in range(ncx * ncy):
                    I, J = IJ // ncy, IJ % ncy
                    for K in range(ncz):
                        s = 0.0
                        for a in range(rx):
                            for b in range(ry):
                                for c in range(rz):
                                    i, j, k = rx * I + a, ry * J + b, rz * K + c
                                    if i < nx and j < ny and k < nz:
                                        s += (F[m[6] + (i * ny + j) * nz + k]
                                              - _plap(TX, TY, TZ, DIAG, X, m, i, j, k, per))
                        F[mc[6] + (I * ncy + J) * ncz + K] = s
        for i, j, k in ti.ndrange(m0[0], m0[1], m0[2]):
            x0[i, j, k] = X[m0[6] + (i * m0[1] + j) * m0[2] + k]


# ----------------------------------------------------------------------------- a small grid's solve in one launch
# When every level is serial (fewer than serial_below cells on the fine grid), the whole CG solve
# (after the rhs is loaded) runs in one serial kernel: the diagonal and the packed levels'
# coefficients, the norms, every CG step and V-cycle and the convergence checks the host would do.
# The same funcs as the per-kernel path, so the same arithmetic in the same order; the host's
# tests (sqrt(max(rr, 0) / ff) in f64, finite or not, <= tol) repeated in f64. Out: _out64.
_A1D = ti.types.ndarray(dtype=ti.f64, ndim=1)
_ITERS, _REL, _STATUS = range(3)  # _out64 slots; status 0 solved, 1 bad coefficients, 2 rhs not finite
_TRUE, _START, _STEP, _DONE = range(4)  # phases of _whole_solve's CG loop


@ti.func
def _finite(v):
    return v - v == 0.0  # NaN and +-inf give NaN (strict IEEE on the CPU)


@ti.func
def _rel_of(rr, ff):
    """sqrt(max(rr, 0) / ff) in f64, as math.sqrt(max(float(rr), 0.0) / ff) (NaN stays NaN)."""
    v = ti.cast(rr, ti.f64)
    if 0.0 > v:
        v = ti.cast(0.0, ti.f64)
    return ti.sqrt(v / ff)


@ti.kernel
def _whole_solve(f: _A3, x: _A3, Tx: _A3, Ty: _A3, Tz: _A3, diag: _A3, per: _PER, r: _A3, z: _A3,
                 d: _A3, q: _A3, scal: _A1, meta: _MI, nlev: ti.i32, F: _A1, X: _A1, TX: _A1,
                 TY: _A1, TZ: _A1, DIAG: _A1, coeffs: ti.i32, inv_scale: float, sweeps: ti.i32,
                 coarse_sweeps: ti.i32, tol: ti.f64, max_iter: ti.i32, check_every: ti.i32,
                 out: _A1D, mg: ti.template(), pack: ti.template(), singular: ti.template()):
    """PressureSolver._solve_cg (mg: MGPCG, else Jacobi-PCG) with what solve() does around it,
    on one thread: with coeffs, the diagonal (and with pack the packed levels) from T* and the
    check of the diagonal; the mean-zero projections of an all-Neumann problem; ||f||^2; the
    CG loop with a check of the recursive residual every check_every steps and restarts from
    the true residual. x holds the warm start and gets the solution (not yet in p).
    Reads f, T*, meta; reads and writes x; writes diag, r, z, d, q, scal, F, X, TX, TY, TZ, DIAG
    (pack), out."""
    ti.loop_config(serialize=True)
    for _ in range(1):
        status = 0
        it = 0
        rel = ti.cast(0.0, ti.f64)
        if coeffs:
            _build_diag_f(Tx, Ty, Tz, diag, True)
            if ti.static(pack):
                _mg_pack_f(Tx, Ty, Tz, diag, meta, TX, TY, TZ, DIAG)
                _mg_serial_coarsen_f(meta, nlev, inv_scale, TX, TY, TZ, DIAG)
            _diag_check_f(diag, scal, True)
            if not (scal[_DMIN] > 0.0 and _finite(scal[_SUM])):
                status = 1
        if status == 0:
            if ti.static(singular):
                _project_mean_zero(scal, f, True)
                _project_mean_zero(scal, x, True)
            _norm2_f(f, _FF, scal, True)
            ff = ti.cast(scal[_FF], ti.f64)
            if ff == 0.0:
                _zero(x, True)
            elif not _finite(ff):
                status = 2
            else:
                # PressureSolver._solve_cg's loops as one loop through three phases, so that each
                # func is inlined once (a kernel half the size to compile): _TRUE the true
                # residual and the decision to (re)start; _START the restart's preconditioning
                # and direction; _STEP a CG step, preconditioning and direction, with the check
                # of the recursive residual after each block of check_every steps
                phase, first, n, cnt = _TRUE, 1, 0, 0
                while phase != _DONE:
                    if phase == _TRUE:
                        _residual_f(f, x, Tx, Ty, Tz, diag, per, r, scal, True)
                        rel = _rel_of(scal[_RR], ff)
                        if first == 0 and not _finite(rel):
                            phase = _DONE
                        elif rel > tol and it < max_iter:
                            phase = _START
                        else:
                            phase = _DONE
                        first = 0
                    else:
                        if phase == _STEP:
                            _cg_step_f(Tx, Ty, Tz, diag, per, d, q, x, r, scal, True)
                        if ti.static(mg):
                            _mg_serial_vcycle_f(r, z, meta, nlev, per, sweeps, coarse_sweeps, F, X, TX,
                                                TY, TZ, DIAG)
                        _cg_direction_f(diag, r, ti.select(phase == _START, 1, 0), ti.static(not mg),
                                        singular, z, d, scal, True)
                        if phase == _START:
                            phase, n, cnt = _STEP, ti.min(check_every, max_iter - it), 0
                        else:
                            cnt += 1
                            if cnt == n:
                                it += n
                                rec = _rel_of(scal[_RR], ff)
                                if not _finite(rec) or rec <= tol or it >= max_iter:
                                    phase = _TRUE
                                else:
                                    n, cnt = ti.min(check_every, max_iter - it), 0
                if ti.static(singular):
                    _project_mean_zero(scal, x, True)
        out[_ITERS] = ti.cast(it, ti.f64)
        out[_REL] = rel
        out[_STATUS] = ti.cast(status, ti.f64)


# ----------------------------------------------------------------------------- field <-> array

@ti.kernel
def _load_coeffs(a_x: ti.template(), a_y: ti.template(), a_z: ti.template(),
                 ihx2: float, ihy2: float, ihz2: float, dxm: ti.i32, dxp: ti.i32,
                 dym: ti.i32, dyp: ti.i32, dzm: ti.i32, dzp: ti.i32, per: _PER,
                 Tx: _A3, Ty: _A3, Tz: _A3):
    """T_f = a_f / h^2 on interior faces; on boundary faces 2 a_f / h^2 if Dirichlet (d* = 1),
    0 if Neumann; a periodic seam (faces 0 and n) a_0 / h^2. Reads a_x, a_y, a_z (fields);
    writes Tx, Ty, Tz."""
    nx, ny, nz = Tx.shape[0] - 1, Tx.shape[1], Tx.shape[2]
    for i, j, k in Tx:
        v = a_x[i, j, k] * ihx2
        if per[0] and (i == 0 or i == nx):
            v = a_x[0, j, k] * ihx2
        elif i == 0:
            v *= 2.0 * dxm
        elif i == nx:
            v *= 2.0 * dxp
        Tx[i, j, k] = v
    for i, j, k in Ty:
        v = a_y[i, j, k] * ihy2
        if per[1] and (j == 0 or j == ny):
            v = a_y[i, 0, k] * ihy2
        elif j == 0:
            v *= 2.0 * dym
        elif j == ny:
            v *= 2.0 * dyp
        Ty[i, j, k] = v
    for i, j, k in Tz:
        v = a_z[i, j, k] * ihz2
        if k == 0:
            v *= 2.0 * dzm
        elif k == nz:
            v *= 2.0 * dzp
        Tz[i, j, k] = v


@ti.kernel
def _load_rhs(b: ti.template(), p: ti.template(), Tx: _A3, Ty: _A3, Tz: _A3,
              gxm: float, gxp: float, gym: float, gyp: float, gzm: float, gzp: float,
              f: _A3, x: _A3):
    """f = g - b with g_c = sum over the Dirichlet boundary faces of c of T_f p_bc (Neumann
    faces have T_f = 0 and p_bc = 0); x = p (warm start). Reads b, p (fields), T*; writes f, x.
    """
    nx, ny, nz = f.shape[0], f.shape[1], f.shape[2]
    for i, j, k in f:
        g = 0.0
        if i == 0:
            g += Tx[0, j, k] * gxm
        if i == nx - 1:
            g += Tx[nx, j, k] * gxp
        if j == 0:
            g += Ty[i, 0, k] * gym
        if j == ny - 1:
            g += Ty[i, ny, k] * gyp
        if k == 0:
            g += Tz[i, j, 0] * gzm
        if k == nz - 1:
            g += Tz[i, j, nz] * gzp
        f[i, j, k] = g - b[i, j, k]
        x[i, j, k] = p[i, j, k]


@ti.kernel
def _store_p(x: _A3, p: ti.template()):
    """p = x. Reads x; writes p (field)."""
    for i, j, k in p:
        p[i, j, k] = x[i, j, k]


# ----------------------------------------------------------------------------- the solver

# a multigrid level of fewer cells runs its loops on one thread (module docstring): on the CPU,
# and on a GPU (where one thread is one GPU thread: kept small there, not measured)
SERIAL_BELOW = 32768
SERIAL_BELOW_GPU = 4096


class _Level:
    """One multigrid level: conductances, diagonal, rhs f and correction x (ndarrays)."""

    def __init__(self, shape, serial_below, ratio=None, f=None, x=None, T=None, diag=None):
        nx, ny, nz = shape
        self.shape = shape
        self.serial = bool(nx * ny * nz < serial_below)  # one thread for small levels
        self.ratio = ratio  # coarsening ratio from the finer level (None on level 0)
        self.Tx, self.Ty, self.Tz = T if T is not None else (
            ti.ndarray(float, (nx + 1, ny, nz)), ti.ndarray(float, (nx, ny + 1, nz)),
            ti.ndarray(float, (nx, ny, nz + 1)))
        self.diag = diag if diag is not None else ti.ndarray(float, shape)
        self.f = f if f is not None else ti.ndarray(float, shape)
        self.x = x if x is not None else ti.ndarray(float, shape)


def _parse_bc(bc) -> dict:
    bc = dict(bc or {})
    unknown = sorted(set(bc) - set(FACES))
    if unknown:
        raise ValueError(f"bc: unknown face(s) {unknown}; allowed {list(FACES)}")
    out = {}
    for face in FACES:
        spec = bc.get(face, "neumann")
        if isinstance(spec, str):
            spec = (spec,)
        kind = spec[0]
        if kind == "neumann" and len(spec) == 1:
            out[face] = ("neumann", 0.0)
        elif kind == "dirichlet" and len(spec) == 2:
            out[face] = ("dirichlet", float(spec[1]))
        else:
            raise ValueError(f"bc[{face!r}] = {spec!r}: expected 'neumann', ('neumann',) "
                             "or ('dirichlet', value)")
    return out


class PressureSolver:
    """Jacobi, Jacobi-PCG and MGPCG for div(a grad p) = b; see the module docstring.

    shape: cells (nx, ny, nz); spacing: (hx, hy, hz) in m; bc: {face: "neumann" |
    ("dirichlet", value)}, faces not named are Neumann; method: "jacobi" | "cg" | "mgpcg";
    reuse_coefficients: read a_* only on the first solve and after set_coefficients_changed();
    mg_sweeps: RBGS pairs before and after each coarse correction; coarse_sweeps: pairs on the
    coarsest level; mg_scale: coarse-operator over-correction factor; jacobi_weight: None ->
    1.0 (a Dirichlet face exists) or 0.9 (all Neumann); fuse_serial: run the serial levels
    in one launch (the same bits; False: a launch per level, kept to test that); whole_solve:
    on the CPU, when every level is serial, a cg or mgpcg solve in one launch (_whole_solve;
    the same bits as the per-kernel path; False: that path, kept to test it); serial_below:
    levels of fewer cells run on one thread (None: SERIAL_BELOW on the CPU, SERIAL_BELOW_GPU
    on a GPU).
    """

    def __init__(self, shape, spacing, bc=None, method: str = "mgpcg", *,
                 reuse_coefficients: bool = False, mg_sweeps: int = 3,
                 coarse_sweeps: int = 8, mg_scale: float = 2.0,
                 jacobi_weight: float | None = None, periodic=(), fuse_serial: bool = True,
                 whole_solve: bool = True, serial_below: int | None = None):
        shape = tuple(int(n) for n in shape)
        spacing = tuple(float(h) for h in spacing)
        if len(shape) != 3 or min(shape) < 1:
            raise ValueError(f"shape = {shape}: need three positive cell counts")
        if len(spacing) != 3 or min(spacing) <= 0.0:
            raise ValueError(f"spacing = {spacing}: need three positive spacings")
        if method not in METHODS:
            raise ValueError(f"method = {method!r} is not one of {', '.join(METHODS)}")
        self.shape, self.spacing, self.method = shape, spacing, method
        per = [0, 0, 0]
        for a in periodic:
            a = "xyz".index(a) if isinstance(a, str) else int(a)
            if a not in (0, 1):
                raise ValueError(f"periodic = {list(periodic)}: only x (0) and y (1) may wrap")
            per[a] = 1
        self.bc = _parse_bc(bc)
        named = sorted(f for f in FACES if per[FACES.index(f) // 2] and self.bc[f][0] == "dirichlet")
        if named:
            raise ValueError(f"bc: faces {named} lie on periodic axes (they have no boundary condition)")
        odd = [("xyz"[a], shape[a]) for a in range(3) if per[a] and shape[a] % 2]
        if odd and method == "mgpcg":
            raise ValueError(f"periodic axes need an even cell count for the multigrid's red-black "
                             f"smoother: {odd}")
        self.periodic = tuple(a for a in range(3) if per[a])
        self._pv = ti.Vector(per, ti.i32)
        self.singular = all(k == "neumann" for k, _ in self.bc.values())
        self.reuse_coefficients = bool(reuse_coefficients)
        self.mg_sweeps, self.coarse_sweeps = int(mg_sweeps), int(coarse_sweeps)
        self.mg_scale = float(mg_scale)
        self.jacobi_weight = (jacobi_weight if jacobi_weight is not None
                              else (0.9 if self.singular else 1.0))
        nx, ny, nz = shape

        # public fields
        self.a_x = ti.field(float, (nx + 1, ny, nz))
        self.a_y = ti.field(float, (nx, ny + 1, nz))
        self.a_z = ti.field(float, (nx, ny, nz + 1))
        self.b = ti.field(float, shape)
        self.p = ti.field(float, shape)

        # level 0 (fine) arrays and CG work arrays
        self._x = ti.ndarray(float, shape)   # iterate
        self._f = ti.ndarray(float, shape)   # rhs g - b
        self._r = ti.ndarray(float, shape)   # residual
        self._z = ti.ndarray(float, shape)   # preconditioned residual / Jacobi scratch
        self._d = ti.ndarray(float, shape)   # search direction
        self._q = ti.ndarray(float, shape)   # L d
        self._scal = ti.ndarray(float, (_NSCAL,))
        cpu = ti.lang.impl.current_cfg().arch in (ti.x64, ti.arm64)
        if serial_below is None:
            serial_below = SERIAL_BELOW if cpu else SERIAL_BELOW_GPU
        fine = _Level(shape, serial_below, f=self._r, x=self._z)
        self._levels = [fine]
        if method == "mgpcg":
            cur = shape
            while True:
                ratio = tuple((2 if n % 4 == 0 else 1) if per[a] else (2 if n > 2 else 1)
                              for a, n in enumerate(cur))
                if max(ratio) == 1:
                    break
                cur = tuple((n + r - 1) // r for n, r in zip(cur, ratio))
                self._levels.append(_Level(cur, serial_below, ratio=ratio))
        # the serial levels in one launch (see _mg_serial_vcycle) when there are two or more
        first = next((q for q, lev in enumerate(self._levels) if lev.serial), len(self._levels))
        self._fused_from = first if (fuse_serial and len(self._levels) - first >= 2) else None
        if self._fused_from is not None:
            self._pack_arrays(self._levels[first:])
        # the whole solve in one launch: every level serial (and packed, for mgpcg), on the CPU
        # (the kernel's NaN tests need strict IEEE arithmetic, which the GPU's fast math drops)
        self._whole = bool(whole_solve and cpu and all(lev.serial for lev in self._levels)
                           and (method == "cg" or self._fused_from == 0))
        if self._whole:
            self._out64 = ti.ndarray(ti.f64, (3,))
            if self._fused_from is None:  # (cg: no packed levels; placeholders, not read)
                self._meta = ti.ndarray(ti.i32, (1, _NMETA))
                self._nfused = 0
                self._F, self._X, self._DIAG, self._TX, self._TY, self._TZ = (
                    ti.ndarray(float, (1,)) for _ in range(6))
        self._coeffs_valid = False

    def _pack_arrays(self, levels):
        """meta (offsets, shapes, ratios) and the flat arrays of the packed serial levels."""
        meta = np.zeros((len(levels), _NMETA), np.int32)
        oc = ox = oy = oz = 0
        for q, lev in enumerate(levels):
            nx, ny, nz = lev.shape
            ratio = levels[q + 1].ratio if q + 1 < len(levels) else (1, 1, 1)
            meta[q] = (nx, ny, nz, *ratio, oc, ox, oy, oz)
            oc += nx * ny * nz
            ox += (nx + 1) * ny * nz
            oy += nx * (ny + 1) * nz
            oz += nx * ny * (nz + 1)
        self._meta = ti.ndarray(ti.i32, meta.shape)
        self._meta.from_numpy(meta)
        self._nfused = len(levels)
        self._F, self._X, self._DIAG = (ti.ndarray(float, (oc,)) for _ in range(3))
        self._TX, self._TY, self._TZ = (ti.ndarray(float, (n,)) for n in (ox, oy, oz))

    # ------------------------------------------------------------------ public
    @property
    def levels(self):
        """Grid shapes of the multigrid levels, finest first (one entry unless mgpcg)."""
        return [lev.shape for lev in self._levels]

    def set_coefficients_changed(self):
        """Mark a_x, a_y, a_z as changed: the next solve re-reads them and rebuilds the
        diagonal and the coarse levels (always done when reuse_coefficients is False)."""
        self._coeffs_valid = False

    def solve(self, tol: float = 1e-8, max_iter: int = 1000, check_every: int | None = None,
              method: str | None = None):
        """Solve div(a grad p) = b from the current p; returns (iterations, rel_res).

        rel_res = ||b - A(p)||_2 / ||b - A(0)||_2 of the returned p (module docstring).
        Raises SolverNotConverged (p then holds the last iterate) if rel_res > tol after
        max_iter iterations. check_every: host convergence check interval (None: jacobi 100,
        cg 10, mgpcg 2). Jacobi sweeps run in pairs, so its count is even and may exceed an odd
        max_iter by one."""
        method = method or self.method
        if method not in METHODS:
            raise ValueError(f"method = {method!r} is not one of {', '.join(METHODS)}")
        if method == "mgpcg" and self.method != "mgpcg":
            raise ValueError("method='mgpcg' needs a solver built with method='mgpcg' "
                             "(the coarse levels are allocated at construction)")
        if check_every is None:
            check_every = {"jacobi": 100, "cg": 10, "mgpcg": 2}[method]
        check_every = max(1, int(check_every))
        if self._whole and method != "jacobi":
            return self._solve_whole(tol, max_iter, check_every, method)
        if not (self._coeffs_valid and self.reuse_coefficients):
            self._prepare_coefficients()
        lev = self._levels[0]
        ser = lev.serial
        g = [self.bc[face][1] for face in FACES]
        _load_rhs(self.b, self.p, lev.Tx, lev.Ty, lev.Tz, *g, self._f, self._x)
        if self.singular:
            _mean_zero(self._scal, self._f, ser)
            _mean_zero(self._scal, self._x, ser)
        _norm2(self._f, _FF, self._scal, ser)
        ff = float(self._scal.to_numpy()[_FF])
        if ff == 0.0 or not math.isfinite(ff):
            if not math.isfinite(ff):
                raise SolverNotConverged(method, 0, float("nan"), tol)
            _fill(0.0, self._x)
            _store_p(self._x, self.p)
            return 0, 0.0
        if method == "jacobi":
            iters, rel = self._solve_jacobi(tol, max_iter, check_every, ff)
        else:
            iters, rel = self._solve_cg(tol, max_iter, check_every, ff, method == "mgpcg")
        if self.singular:
            _mean_zero(self._scal, self._x, ser)
        _store_p(self._x, self.p)
        if not (rel <= tol):
            raise SolverNotConverged(method, iters, rel, tol)
        return iters, rel

    # ------------------------------------------------------------------ internals
    def _load_level0_coeffs(self):
        lev = self._levels[0]
        hx, hy, hz = self.spacing
        dflags = [int(self.bc[face][0] == "dirichlet") for face in FACES]
        _load_coeffs(self.a_x, self.a_y, self.a_z, 1.0 / hx ** 2, 1.0 / hy ** 2, 1.0 / hz ** 2,
                     *dflags, self._pv, lev.Tx, lev.Ty, lev.Tz)

    def _bad_diag(self, sc):
        return ValueError("pressure solver: every cell needs a positive, finite sum of face "
                          f"coefficients (min {sc[_DMIN]:.3e}, sum {sc[_SUM]:.3e}); "
                          "a_x, a_y, a_z must be finite and > 0")

    def _solve_whole(self, tol, max_iter, check_every, method):
        """solve() in one launch (_whole_solve) after the coefficients' and rhs' loads."""
        lev = self._levels[0]
        coeffs = not (self._coeffs_valid and self.reuse_coefficients)
        if coeffs:
            self._load_level0_coeffs()
        g = [self.bc[face][1] for face in FACES]
        _load_rhs(self.b, self.p, lev.Tx, lev.Ty, lev.Tz, *g, self._f, self._x)
        _whole_solve(self._f, self._x, lev.Tx, lev.Ty, lev.Tz, lev.diag, self._pv, self._r, self._z,
                     self._d, self._q, self._scal, self._meta, self._nfused, self._F, self._X, self._TX,
                     self._TY, self._TZ, self._DIAG, int(coeffs), 1.0 / self.mg_scale, self.mg_sweeps,
                     self.coarse_sweeps, float(tol), int(max_iter), int(check_every), self._out64,
                     method == "mgpcg", self._fused_from == 0, self.singular)
        iters, rel, status = self._out64.to_numpy()
        if status == 1:
            raise self._bad_diag(self._scal.to_numpy())
        if coeffs:
            self._coeffs_valid = True
        if status == 2:
            raise SolverNotConverged(method, 0, float("nan"), tol)
        _store_p(self._x, self.p)
        iters, rel = int(iters), float(rel)
        if not (rel <= tol):
            raise SolverNotConverged(method, iters, rel, tol)
        return iters, rel

    def _prepare_coefficients(self):
        lev = self._levels[0]
        self._load_level0_coeffs()
        _build_diag(lev.Tx, lev.Ty, lev.Tz, lev.diag, lev.serial)
        last = len(self._levels) if self._fused_from is None else self._fused_from + 1
        for fine, coarse in zip(self._levels[:last - 1], self._levels[1:last]):
            _coarsen_coeffs(fine.Tx, fine.Ty, fine.Tz, *coarse.ratio, 1.0 / self.mg_scale,
                            coarse.Tx, coarse.Ty, coarse.Tz, coarse.diag)
        if self._fused_from is not None:
            top = self._levels[self._fused_from]
            _mg_pack(top.Tx, top.Ty, top.Tz, top.diag, self._meta, self._TX, self._TY, self._TZ,
                     self._DIAG)
            _mg_serial_coarsen(self._meta, self._nfused, 1.0 / self.mg_scale, self._TX, self._TY,
                               self._TZ, self._DIAG)
        _diag_check(lev.diag, self._scal, lev.serial)
        sc = self._scal.to_numpy()
        if not (sc[_DMIN] > 0.0 and math.isfinite(sc[_SUM])):
            raise self._bad_diag(sc)
        self._coeffs_valid = True

    def _true_residual(self, ff):
        """r = f - L x; returns ||r|| / ||f||."""
        lev = self._levels[0]
        _residual(self._f, self._x, lev.Tx, lev.Ty, lev.Tz, lev.diag, self._pv, self._r, self._scal,
                  lev.serial)
        return math.sqrt(max(float(self._scal.to_numpy()[_RR]), 0.0) / ff)

    def _solve_jacobi(self, tol, max_iter, check_every, ff):
        lev = self._levels[0]
        it = 0
        rel = self._true_residual(ff)
        while rel > tol and it < max_iter:
            n = min(check_every, max_iter - it)
            for _ in range((n + 1) // 2):  # two sweeps per launch
                _jacobi_pair(self._f, lev.Tx, lev.Ty, lev.Tz, lev.diag, self._pv, self.jacobi_weight,
                             self._x, self._z, self._scal)
            it += 2 * ((n + 1) // 2)
            if self.singular:
                _mean_zero(self._scal, self._x, lev.serial)
            rel = self._true_residual(ff)
            if not math.isfinite(rel):
                break
        return it, rel

    def _solve_cg(self, tol, max_iter, check_every, ff, mg):
        lev = self._levels[0]
        proj = self.singular
        it = 0
        rel = self._true_residual(ff)  # r = f - L x
        while rel > tol and it < max_iter:
            # (re)start CG from the current x (again only if the recursive residual drifted)
            if mg:
                self._vcycle()
            _cg_direction(lev.diag, self._r, 1, not mg, proj, self._z, self._d, self._scal, lev.serial)
            while it < max_iter:
                n = min(check_every, max_iter - it)
                for _ in range(n):
                    _cg_step(lev.Tx, lev.Ty, lev.Tz, lev.diag, self._pv, self._d, self._q, self._x,
                             self._r, self._scal, lev.serial)
                    if mg:
                        self._vcycle()
                    _cg_direction(lev.diag, self._r, 0, not mg, proj, self._z, self._d,
                                  self._scal, lev.serial)
                it += n
                rec = math.sqrt(max(float(self._scal.to_numpy()[_RR]), 0.0) / ff)
                if not math.isfinite(rec) or rec <= tol:
                    break
            rel = self._true_residual(ff)
            if not math.isfinite(rel):
                break
        return it, rel

    def _vcycle(self):
        """z = M r: one V-cycle with zero initial guess (level 0: f = r, x = z)."""
        nu = self.mg_sweeps
        q0 = self._fused_from
        levels = self._levels if q0 is None else self._levels[:q0 + 1]
        for fine, coarse in zip(levels[:-1], levels[1:]):
            _mg_down(fine.f, fine.Tx, fine.Ty, fine.Tz, fine.diag, self._pv, *coarse.ratio, nu,
                     fine.serial, fine.x, coarse.f)
        c = levels[-1]
        if q0 is None:
            _mg_coarsest(c.f, c.Tx, c.Ty, c.Tz, c.diag, self._pv, self.coarse_sweeps, c.x)
        else:  # the serial levels, c and below, in one launch
            _mg_serial_vcycle(c.f, c.x, self._meta, self._nfused, self._pv, nu, self.coarse_sweeps,
                              self._F, self._X, self._TX, self._TY, self._TZ, self._DIAG)
        for fine, coarse in zip(reversed(levels[:-1]), reversed(levels[1:])):
            _mg_up(coarse.x, *coarse.ratio, fine.f, fine.Tx, fine.Ty, fine.Tz, fine.diag, self._pv, nu,
                   fine.serial, fine.x)
