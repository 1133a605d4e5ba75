"""The fast paths for small levels and small grids: the serial levels of a V-cycle in one launch,
and a whole CG solve in one launch.

Both do what the reference path (multigrid.py's per-level kernels, krylov.py's kernels driven by
``PressureSolver._solve_cg``) does, with the same funcs, so the same arithmetic in the same order
and the same bits; tests/validation/test_poisson.py compares the two paths bit for bit.

Packed serial levels
--------------------
The levels that run on one thread (fewer than ``serial_below`` cells) are stored one after
another in flat arrays: ``F``, ``X``, ``DIAG`` per cell (rhs, correction, diagonal) and ``TX``,
``TY``, ``TZ`` per face. Row q of ``meta`` is packed level q's descriptor (stencil.py: cell
counts, the ratio to level q + 1, the offsets of its cells and faces); level 0 is the first
serial level.

* :func:`_mg_pack`: level 0's conductances and diagonal from its 3-D arrays
  (reads Tx, Ty, Tz, diag; writes TX, TY, TZ, DIAG of level 0);
* :func:`_mg_serial_coarsen`: levels 1 .. nlev - 1, each from the one above (multigrid.py's
  ``_coarsen``; reads and writes TX, TY, TZ, DIAG);
* :func:`_mg_serial_vcycle`: the V-cycle from level 0 down and back up (multigrid.py's
  sequence: zero start, (red, black) pairs, restriction; the coarsest level's palindrome;
  prolongation, (black, red) pairs); reads f0 (level 0's rhs), meta, TX, TY, TZ, DIAG; writes
  F, X and x0 (level 0's correction).

Whole solve
-----------
:func:`_whole_solve` runs ``PressureSolver.solve`` for cg and mgpcg, after the loads of the
coefficients and the rhs, in one serial kernel: the diagonal and the packed levels, the check of
the diagonal, the mean-zero projections of an all-Neumann problem, ``||f||^2``, every CG step and
V-cycle, and the host's convergence tests (``sqrt(max(rr, 0) / ff)`` in f64, finite or not,
``<= tol``) and restarts from the true residual, also in f64. It is used when every level is
serial and only on the CPU: its NaN tests need strict IEEE arithmetic, which the GPU's fast math
drops. Results go to ``out`` (f64): the iteration count, the relative residual, a status
(0 solved, 1 bad coefficients, 2 rhs not finite) and 1 where the last true residual met the
round-off stop (solver.py).
"""
import taichi as ti

from .krylov import _cg_direction_f, _cg_step_f
from .multigrid import _coarsen, _gs_pairs, _prolong, _restrict
from .stencil import (_A1, _A3, _DMAX, _DMIN, _FF, _MI, _NMETA, _PER, _RR, _SUM, _XX, _build_diag_f, _cell,
                      _diag_check_f, _grid, _norm2_f, _project_mean_zero, _residual_f, _xface,
                      _yface, _zero, _zface)

# Why one launch for the serial levels: from Python a launch with ndarray arguments costs
# ~50-150 us on the CPU (an empty kernel with _mg_down's 13 arguments 140 us), the loops of a
# level of a few hundred cells a few us, so on a small grid the launches, not the work, cost the
# time: on the 4 x 4 x 18 grid of tests/validation/test_minimum_fluidization.py (5 levels) a
# V-cycle takes 0.20-0.23 ms in one launch against 2.0-2.7 ms in nine.
# One Gauss-Seidel body serves every phase of the kernel: inlined once per phase it took ~4 s to
# compile (first call in a process) and ran slower; as it is, 1.2-3 s.

_A1D = ti.types.ndarray(dtype=ti.f64, ndim=1)
_ITERS, _REL, _STATUS, _ROUNDOFF = range(4)  # slots of _whole_solve's out
_TRUE, _START, _STEP, _DONE = range(4)  # phases of _whole_solve's CG loop


@ti.func
def _meta(meta: ti.template(), q):
    """Packed level q's descriptor m."""
    return ti.Vector([meta[q, c] for c in ti.static(range(_NMETA))], ti.i32)


# ----------------------------------------------------------------------------- packed serial levels

@ti.func
def _mg_pack_f(Tx: ti.template(), Ty: ti.template(), Tz: ti.template(), diag: ti.template(),
               meta: ti.template(), TX: ti.template(), TY: ti.template(), TZ: ti.template(),
               DIAG: ti.template()):
    ti.loop_config(serialize=True)
    for _ in range(1):
        m = _meta(meta, 0)
        nx, ny, nz = m[0], m[1], m[2]
        for i, j, k in ti.ndrange(nx + 1, ny, nz):
            TX[_xface(TX, m, i, j, k)] = Tx[i, j, k]
        for i, j, k in ti.ndrange(nx, ny + 1, nz):
            TY[_yface(TY, m, i, j, k)] = Ty[i, j, k]
        for i, j, k in ti.ndrange(nx, ny, nz + 1):
            TZ[_zface(TZ, m, i, j, k)] = Tz[i, j, k]
        for i, j, k in ti.ndrange(nx, ny, nz):
            DIAG[_cell(DIAG, m, i, j, k)] = diag[i, j, k]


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
            _coarsen(TX, TY, TZ, _meta(meta, q - 1), inv_scale, TX, TY, TZ, DIAG, _meta(meta, q))


@ti.kernel
def _mg_serial_coarsen(meta: _MI, nlev: ti.i32, inv_scale: float, TX: _A1, TY: _A1, TZ: _A1,
                       DIAG: _A1):
    """Packed levels 1 .. nlev - 1's conductances and diagonals, each from the one above, on one
    thread. Reads and writes TX, TY, TZ, DIAG."""
    _mg_serial_coarsen_f(meta, nlev, inv_scale, TX, TY, TZ, DIAG)


@ti.func
def _mg_serial_vcycle_f(f0: ti.template(), x0: ti.template(), meta: ti.template(), nlev, per, sweeps,
                        coarse_sweeps, F: ti.template(), X: ti.template(), TX: ti.template(),
                        TY: ti.template(), TZ: ti.template(), DIAG: ti.template()):
    ti.loop_config(serialize=True)
    for _ in range(1):
        m0 = _meta(meta, 0)
        for i, j, k in ti.ndrange(m0[0], m0[1], m0[2]):
            F[_cell(F, m0, i, j, k)] = f0[i, j, k]
        # phases ph = 0 .. 2 nlev - 2 on level q = ph going down and back up; ph = nlev - 1 is
        # the coarsest level
        for ph in range(2 * nlev - 1):
            q = ti.select(ph < nlev, ph, 2 * nlev - 2 - ph)
            m = _meta(meta, q)
            if ph < nlev:  # down, or the coarsest level: zero start
                _zero(X, m, True)
            else:  # up: the coarser level's correction
                _prolong(X, _meta(meta, q + 1), X, m, True)
            # (red, black) pairs going down, (black, red) going up, the palindrome on the coarsest
            pairs, flip_at = sweeps, sweeps
            if ph == nlev - 1:
                pairs, flip_at = 2 * coarse_sweeps, coarse_sweeps
            elif ph > nlev - 1:
                flip_at = 0
            _gs_pairs(F, TX, TY, TZ, DIAG, X, m, pairs, flip_at, per)
            if ph < nlev - 1:  # down: the residual's restriction is the next level's rhs
                _restrict(F, TX, TY, TZ, DIAG, X, m, F, _meta(meta, q + 1), True, per)
        for i, j, k in ti.ndrange(m0[0], m0[1], m0[2]):
            x0[i, j, k] = X[_cell(X, m0, i, j, k)]


@ti.kernel
def _mg_serial_vcycle(f0: _A3, x0: _A3, meta: _MI, nlev: ti.i32, per: _PER, sweeps: ti.i32,
                      coarse_sweeps: ti.i32, F: _A1, X: _A1, TX: _A1, TY: _A1, TZ: _A1, DIAG: _A1):
    """The V-cycle below (and including) the first serial level, in one launch: f0 (that level's
    rhs) into packed level 0, the V-cycle through the packed levels (`sweeps` pairs per level,
    `coarse_sweeps` (red, black) and as many (black, red) pairs on the coarsest), packed level
    0's correction into x0. Reads f0, meta, TX, TY, TZ, DIAG; writes F, X, x0."""
    _mg_serial_vcycle_f(f0, x0, meta, nlev, per, sweeps, coarse_sweeps, F, X, TX, TY, TZ, DIAG)


# ----------------------------------------------------------------------------- a small grid's solve
# Why one launch for a small grid's solve: a CG iteration is ~4 launches (~30 per solve) of
# ~50-150 us each from Python, against a few us of work per loop on a small grid. On the
# 4 x 4 x 18 grid of tests/validation/test_minimum_fluidization.py a solve of 6 MGPCG iterations
# takes 1.48 ms in one launch against 5.81 ms per kernel (min of 8 blocks, 2 threads). The CG loop is one loop through three phases so that each
# func is inlined once: written as _solve_cg's two loops, the kernel took 6.9 s to compile (first
# call in a process), as it is 3.65 s.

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


@ti.func
def _at_roundoff(scal: ti.template(), ff, roundoff):
    """1 where the true residual in scal (_RR, _XX) is at the round-off stop, in f64, as
    PressureSolver._roundoff (NaN gives 0)."""
    rr = ti.max(ti.cast(scal[_RR], ti.f64), 0.0)
    xx = ti.max(ti.cast(scal[_XX], ti.f64), 0.0)
    dmax = ti.cast(scal[_DMAX], ti.f64)
    return ti.select(ti.sqrt(rr) <= roundoff * (2.0 * dmax * ti.sqrt(xx) + ti.sqrt(ff)), 1, 0)


@ti.kernel
def _whole_solve(f: _A3, x: _A3, Tx: _A3, Ty: _A3, Tz: _A3, diag: _A3, per: _PER, r: _A3, z: _A3,
                 d: _A3, q: _A3, scal: _A1, meta: _MI, nlev: ti.i32, F: _A1, X: _A1, TX: _A1,
                 TY: _A1, TZ: _A1, DIAG: _A1, coeffs: ti.i32, inv_scale: float, sweeps: ti.i32,
                 coarse_sweeps: ti.i32, tol: ti.f64, roundoff: ti.f64, max_iter: ti.i32,
                 check_every: ti.i32, out: _A1D, mg: ti.template(), pack: ti.template(),
                 singular: ti.template()):
    """PressureSolver._solve_cg (mg: MGPCG, else Jacobi-PCG) with what solve() does around it,
    on one thread: with coeffs, the diagonal (and with pack the packed levels) from T* and the
    check of the diagonal; the mean-zero projections of an all-Neumann problem; ||f||^2; the
    CG loop with a check of the recursive residual every check_every steps and restarts from
    the true residual, which also ends the solve at the round-off stop (solver.py: ||r|| <=
    roundoff (2 max D ||x|| + ||f||), roundoff = ROUNDOFF_EPS eps). x holds the warm start and
    gets the solution (not yet in p).
    Reads f, T*, meta; reads and writes x; writes diag, r, z, d, q, scal, F, X, TX, TY, TZ, DIAG
    (pack), out."""
    ti.loop_config(serialize=True)
    for _ in range(1):
        status = 0
        it = 0
        at_ro = 0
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
                _zero(x, _grid(x), True)
            elif not _finite(ff):
                status = 2
            else:
                # phases: _TRUE the true residual and the decision to (re)start; _START the
                # restart's preconditioning and direction; _STEP a CG step, preconditioning and
                # direction, with the check of the recursive residual after each block of
                # check_every steps
                phase, first, n, cnt = _TRUE, 1, 0, 0
                while phase != _DONE:
                    if phase == _TRUE:
                        _residual_f(f, x, Tx, Ty, Tz, diag, per, r, scal, True)
                        rel = _rel_of(scal[_RR], ff)
                        at_ro = _at_roundoff(scal, ff, roundoff)
                        if first == 0 and not _finite(rel):
                            phase = _DONE
                        elif rel > tol and it < max_iter and at_ro == 0:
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
        out[_ROUNDOFF] = ti.cast(at_ro, ti.f64)
