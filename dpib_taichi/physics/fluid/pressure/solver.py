"""PressureSolver: the host side of the pressure solve (levels, paths, iteration loops, checks).

Solves ``div(a grad p) = b`` (package docstring, eqs. 1-2) for the public fields::

    s = PressureSolver(shape=(nx, ny, nz), spacing=(hx, hy, hz),
                       bc={"z+": ("dirichlet", 0.0)},   # unnamed faces: neumann
                       method="mgpcg")                  # "jacobi" | "cg" | "mgpcg"
    s.a_x (nx+1, ny, nz), s.a_y (nx, ny+1, nz), s.a_z (nx, ny, nz+1), s.b (nx, ny, nz)
    s.p (nx, ny, nz)                 # Taichi fields (default float) owned by the solver
    iters, rel_res = s.solve(tol=1e-8, max_iter=1000, check_every=None, method=None)
    s.set_coefficients_changed()     # only needed with reuse_coefficients=True

The caller fills ``a_x, a_y, a_z`` (entries on boundary faces are used only by Dirichlet faces)
and ``b`` and reads ``p``. ``solve`` reads ``a_*`` (by default on every call; with
``reuse_coefficients=True`` only on the first call and after ``set_coefficients_changed()``),
``b`` and ``p`` (the warm start), and writes ``p``. ``method`` in ``solve`` may override the
construction method (``"mgpcg"`` only if the solver was built with it, since only then are the
coarse levels allocated). Convergence is checked every ``check_every`` iterations (defaults:
jacobi 100, cg 10, mgpcg 2) on the recursive residual, and the returned residual is the true one
of the returned ``p``; CG restarts from the true residual when the two disagree. With the default
``check_every`` a solve whose fine level is parallel (the per-kernel path on a GPU or a large
CPU grid) first checks after the iterations the last solve took (one less when that solve met
its own guess), then every iteration (cg: every 2): where the count holds steady from one flow
step to the next, a solve reads the device three times (the norms of the rhs and of the warm
start's residual, one check, the true residual), not once every two iterations. (That path's
reductions are float atomics, so its iterates are not bit-reproducible anyway; a serial fine
level, deterministic, keeps the fixed schedule, which a resume repeats.) If
``rel_res > tol`` after ``max_iter`` iterations, ``p`` holds the last iterate and
:class:`SolverNotConverged` is raised.

Round-off stop. The relative residual cannot fall below the rounding of its own evaluation:
computing r = f - L x in arithmetic of machine epsilon eps errs, row by row, by up to
gamma_8 (|f| + |L||x|) (8 terms, gamma_n ~ n eps / 2), which in norm is about
eps (||f|| + ||L|| ||x||). Where the rhs is small against L x term by term (a smooth rhs, the
lowest modes of a tall column: ||L|| ||x|| / ||f|| grows like the condition number, ~10^3-10^4
on the gas's grids), that floor lies above a relative tolerance that f32 reaches on other
right-hand sides. So a true residual with the normwise backward error

    omega = ||r|| / (||L||_inf ||x|| + ||f||) <= ROUNDOFF_EPS eps,   ||L||_inf <= 2 max_c D_c

(8 eps, twice gamma_8's bound) also ends the solve as converged: no iterate of this arithmetic
can be told apart from it by its residual. ``solve`` still returns the relative residual
(then > tol), and ``at_roundoff`` says that the last solve ended so. In f64 this stop needs
||L|| ||x|| / ||f|| > 5e6 at tol 1e-8, which the gas's grids do not reach; in f32 a uniform rhs
in a 8 x 8 x 32 column stalls at omega ~ 0.3 eps with rel_res 8e-5 > its tolerance 2e-5
(tests/validation/test_poisson.py).

Paths
-----
Every array is allocated in the constructor, never in ``solve``. The numerical kernels are
module-level and take ndarrays, so they compile once per process for every level and solver
(only the kernels that copy between the public fields and the arrays compile per instance).
Levels of fewer than ``serial_below`` cells run their loops on one thread. ``solve`` takes one
of three paths, each the same bits as the one before it:

* per kernel: krylov.py's kernels for each iteration, multigrid.py's two per level and V-cycle;
* ``fuse_serial`` (default on), when two or more levels are serial: those levels of the V-cycle
  in one launch (fused.py's packed levels), the levels above per kernel;
* ``whole_solve`` (default on), when every level is serial, on the CPU, for cg and mgpcg: the
  whole solve in one launch after the loads (fused.py's ``_whole_solve``).

Determinism: on a level of ``serial_below`` cells or more the dot products and norms are float
atomic reductions (one per column), so CG's alpha and beta, and with them the iterates, can
differ in the last bits between runs and thread counts; a grid whose fine level is serial adds
in one order. Jacobi and the multigrid sweeps are gather-only and deterministic.
"""

import math

import numpy as np
import taichi as ti

from .fused import _mg_pack, _mg_serial_coarsen, _mg_serial_vcycle, _whole_solve
from ....constants import FACES
from ...layout import on_cpu
from ..layout import SERIAL_BELOW, SERIAL_BELOW_GPU, coarse_levels  # (the memory estimate reads them there)
from .krylov import _cg_direction, _cg_step, _jacobi_pair
from .multigrid import _coarsen_coeffs, _mg_coarsest, _mg_down, _mg_up
from .stencil import (_DMAX, _DMIN, _FF, _NMETA, _NSCAL, _RR, _SUM, _XX, _build_diag, _diag_check, _fill,
                      _load_coeffs, _load_rhs, _mean_zero, _norm2, _residual, _store_p)

METHODS = ("jacobi", "cg", "mgpcg")
ROUNDOFF_EPS = 8.0  # the round-off stop's backward error, in machine epsilons (module docstring)

# A multigrid level of fewer cells than this runs its loops on one thread; a grid whose every
# level does so solves in one launch on the CPU. Why 32768 on the CPU: an MGPCG solve (tol 1e-8,
# a Dirichlet top, random coefficients, 2 threads) with every level on one thread in one launch
# takes 0.35x (min) of the time of the per-kernel path with parallel loops on the levels of 4096
# cells or more at 16^3, 0.63x at 32^3, 0.77x at 30 x 30 x 60 and 1.08x at 48^3
# (a one-off experiment, kept in git history): the parallel loops' launches and thread wake-ups outweigh the
# second core up to ~10^5 cells. 32768 takes the clear cases and keeps the fine level of grids
# from 32^3 on parallel, where a machine with more cores may do better; their coarser levels
# join the serial kernel. On a GPU one thread is one GPU thread, so the threshold is kept small
# there (4096, not measured on a GPU).
# (SERIAL_BELOW = 32768, SERIAL_BELOW_GPU = 4096: fluid/layout.py)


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
    """Jacobi, Jacobi-PCG and MGPCG for div(a grad p) = b; see the package and module docstrings.

    shape: cells (nx, ny, nz); spacing: (hx, hy, hz) in m; bc: {face: "neumann" |
    ("dirichlet", value)}, faces not named are Neumann; method: "jacobi" | "cg" | "mgpcg";
    reuse_coefficients: read a_* only on the first solve and after set_coefficients_changed();
    mg_sweeps: RBGS pairs before and after each coarse correction; coarse_sweeps: pairs on the
    coarsest level; mg_scale: coarse-operator over-correction factor; jacobi_weight: None ->
    1.0 (a Dirichlet face exists) or 0.9 (all Neumann); fuse_serial: run the serial levels
    in one launch (the same bits; False: a launch per level, kept to test that); whole_solve:
    on the CPU, when every level is serial, a cg or mgpcg solve in one launch (the same bits
    as the per-kernel path; False: that path, kept to test it); serial_below:
    levels of fewer cells run on one thread (None: SERIAL_BELOW on the CPU, SERIAL_BELOW_GPU
    on a GPU).
    """

    # mg_sweeps = 3: to 1e-10 on 64^3, 1 pair per side took 34 iterations, 2 pairs 13, 3 pairs 9,
    # the fewest seconds. Along a periodic axis choose 4 * 2^k cells: such an axis coarsens only
    # while its count is a multiple of 4, and a large coarsest level costs iterations (tol 1e-8:
    # 30 x 30 x 60 periodic in x and y, 30 x 30 x 2 coarsest, 30 iterations; 32 x 32 x 64, 6).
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
        cpu = on_cpu()
        if serial_below is None:
            serial_below = SERIAL_BELOW if cpu else SERIAL_BELOW_GPU
        fine = _Level(shape, serial_below, f=self._r, x=self._z)
        self._levels = [fine]
        for cur, ratio in coarse_levels(shape, per, method)[1:]:  # the shapes the memory estimate counts
            self._levels.append(_Level(cur, serial_below, ratio=ratio))
        # the serial levels in one launch (fused.py) when there are two or more
        first = next((q for q, lev in enumerate(self._levels) if lev.serial), len(self._levels))
        self._fused_from = first if (fuse_serial and len(self._levels) - first >= 2) else None
        if self._fused_from is not None:
            self._pack_arrays(self._levels[first:])
        # the whole solve in one launch: every level serial (and packed, for mgpcg), on the CPU
        # (the kernel's NaN tests need strict IEEE arithmetic, which the GPU's fast math drops)
        self._whole = bool(whole_solve and cpu and all(lev.serial for lev in self._levels)
                           and (method == "cg" or self._fused_from == 0))
        if self._whole:
            self._out64 = ti.ndarray(ti.f64, (4,))
            if self._fused_from is None:  # (cg: no packed levels; placeholders, not read)
                self._meta = ti.ndarray(ti.i32, (1, _NMETA))
                self._nfused = 0
                self._F, self._X, self._DIAG, self._TX, self._TY, self._TZ = (
                    ti.ndarray(float, (1,)) for _ in range(6))
        self._coeffs_valid = False
        self._eps = float(np.finfo(np.float32 if self.p.dtype == ti.f32 else np.float64).eps)
        self.at_roundoff = False  # the last solve ended at the round-off stop (module docstring)
        self._dmax = 0.0  # max D_c of the loaded coefficients (the round-off stop's ||L||)
        self._predicted = {}  # method: the per-kernel path's first check (iterations), from the last solve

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
        max_iter iterations, unless the residual is at the arithmetic's round-off (then
        rel_res > tol is returned and at_roundoff is True; module docstring). check_every: host
        convergence check interval (None: jacobi 100,
        cg 10, mgpcg 2). Jacobi sweeps run in pairs, so its count is even and may exceed an odd
        max_iter by one."""
        method = method or self.method
        if method not in METHODS:
            raise ValueError(f"method = {method!r} is not one of {', '.join(METHODS)}")
        if method == "mgpcg" and self.method != "mgpcg":
            raise ValueError("method='mgpcg' needs a solver built with method='mgpcg' "
                             "(the coarse levels are allocated at construction)")
        predicted = None
        if check_every is None:
            check_every = {"jacobi": 100, "cg": 10, "mgpcg": 2}[method]
            if not self._levels[0].serial:  # (a serial fine level keeps its fixed schedule: below)
                predicted = self._predicted.get(method)  # the per-kernel path's first check
                if predicted is not None:
                    check_every = {"jacobi": 100, "cg": 2, "mgpcg": 1}[method]
        check_every = max(1, int(check_every))
        self.at_roundoff = False
        if self._whole and method != "jacobi":
            return self._solve_whole(tol, max_iter, check_every, method)
        fresh = not (self._coeffs_valid and self.reuse_coefficients)
        if fresh:
            self._prepare_coefficients()  # checked below, in the same read as the norms
        lev = self._levels[0]
        ser = lev.serial
        g = [self.bc[face][1] for face in FACES]
        _load_rhs(self.b, self.p, lev.Tx, lev.Ty, lev.Tz, *g, self._f, self._x)
        if self.singular:
            _mean_zero(self._scal, self._f, ser)
            _mean_zero(self._scal, self._x, ser)
        _norm2(self._f, _FF, self._scal, ser)
        _residual(self._f, self._x, lev.Tx, lev.Ty, lev.Tz, lev.diag, self._pv, self._r, self._scal, ser)
        sc = self._scal.to_numpy()  # the diagonal's check, ||f||^2 and the warm start's ||r||^2 in one read
        if fresh:
            if not (sc[_DMIN] > 0.0 and math.isfinite(sc[_SUM])):
                raise self._bad_diag(sc)
            self._coeffs_valid = True
            self._dmax = float(sc[_DMAX])
        ff = float(sc[_FF])
        if ff == 0.0 or not math.isfinite(ff):
            if not math.isfinite(ff):
                raise SolverNotConverged(method, 0, float("nan"), tol)
            _fill(0.0, self._x)
            _store_p(self._x, self.p)
            return 0, 0.0
        rel0 = math.sqrt(max(float(sc[_RR]), 0.0) / ff)
        if rel0 > tol and self._roundoff(sc, ff):
            iters, rel = 0, rel0
        elif method == "jacobi":
            iters, rel = self._solve_jacobi(tol, max_iter, check_every, ff, rel0)
        else:
            iters, rel = self._solve_cg(tol, max_iter, check_every, ff, method == "mgpcg", rel0,
                                        predicted)
        if self.singular:
            _mean_zero(self._scal, self._x, ser)
        _store_p(self._x, self.p)
        self.at_roundoff = self.at_roundoff and not (rel <= tol)
        if not (rel <= tol or self.at_roundoff):
            self._predicted.pop(method, None)
            raise SolverNotConverged(method, iters, rel, tol)
        if method != "jacobi" and not lev.serial:
            # the next solve's first check: this one's count, one less when this one converged at
            # its predicted first check (so the prediction follows a count that falls)
            self._predicted[method] = max(1, iters - 1 if iters == predicted else iters)
        return iters, rel

    # ------------------------------------------------------------------ internals
    def _load_level0_coeffs(self):
        lev = self._levels[0]
        hx, hy, hz = self.spacing
        dflags = [int(self.bc[face][0] == "dirichlet") for face in FACES]
        _load_coeffs(self.a_x, self.a_y, self.a_z, 1.0 / hx ** 2, 1.0 / hy ** 2, 1.0 / hz ** 2,
                     *dflags, self._pv, lev.Tx, lev.Ty, lev.Tz)

    def _roundoff(self, sc, ff) -> bool:
        """The round-off stop (module docstring) on the true residual in sc (_RR, _XX): sets and
        returns at_roundoff."""
        rr, xx = float(sc[_RR]), float(sc[_XX])
        self.at_roundoff = bool(math.sqrt(max(rr, 0.0)) <= ROUNDOFF_EPS * self._eps * (
            2.0 * self._dmax * math.sqrt(max(xx, 0.0)) + math.sqrt(ff)))
        return self.at_roundoff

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
                     self.coarse_sweeps, float(tol), ROUNDOFF_EPS * self._eps, int(max_iter),
                     int(check_every), self._out64, method == "mgpcg", self._fused_from == 0,
                     self.singular)
        iters, rel, status, roundoff = self._out64.to_numpy()
        if status == 1:
            raise self._bad_diag(self._scal.to_numpy())
        if coeffs:
            self._coeffs_valid = True
        if status == 2:
            raise SolverNotConverged(method, 0, float("nan"), tol)
        _store_p(self._x, self.p)
        iters, rel = int(iters), float(rel)
        self.at_roundoff = bool(roundoff and rel > tol)
        if not (rel <= tol or self.at_roundoff):
            raise SolverNotConverged(method, iters, rel, tol)
        return iters, rel

    def _prepare_coefficients(self):
        """Level 0's coefficients and diagonal, the coarse levels; the diagonal's check into
        _scal (solve() reads it with the norms)."""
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

    def _true_residual(self, ff):
        """r = f - L x; returns ||r|| / ||f|| (and sets at_roundoff: the round-off stop)."""
        lev = self._levels[0]
        _residual(self._f, self._x, lev.Tx, lev.Ty, lev.Tz, lev.diag, self._pv, self._r, self._scal,
                  lev.serial)
        sc = self._scal.to_numpy()
        self._roundoff(sc, ff)
        return math.sqrt(max(float(sc[_RR]), 0.0) / ff)

    def _solve_jacobi(self, tol, max_iter, check_every, ff, rel):
        lev = self._levels[0]
        it = 0
        while rel > tol and it < max_iter:
            n = min(check_every, max_iter - it)
            for _ in range((n + 1) // 2):  # two sweeps per launch
                _jacobi_pair(self._f, lev.Tx, lev.Ty, lev.Tz, lev.diag, self._pv, self.jacobi_weight,
                             self._x, self._z, self._scal)
            it += 2 * ((n + 1) // 2)
            if self.singular:
                _mean_zero(self._scal, self._x, lev.serial)
            rel = self._true_residual(ff)
            if not math.isfinite(rel) or self.at_roundoff:
                break
        return it, rel

    def _solve_cg(self, tol, max_iter, check_every, ff, mg, rel, predicted=None):
        """CG (mg: MG-preconditioned) from r = f - L x (rel its norm over ||f||). The recursive
        residual is read every check_every iterations, the first time after ``predicted`` (the
        per-kernel path's guess from the last solve: one read where the count holds steady)."""
        lev = self._levels[0]
        proj = self.singular
        it = 0
        block = predicted
        while rel > tol and it < max_iter:
            # (re)start CG from the current x (again only if the recursive residual drifted)
            if mg:
                self._vcycle()
            _cg_direction(lev.diag, self._r, 1, not mg, proj, self._z, self._d, self._scal, lev.serial)
            while it < max_iter:
                n = min(block or check_every, max_iter - it)
                block = None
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
            if not math.isfinite(rel) or self.at_roundoff:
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
