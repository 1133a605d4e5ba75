"""The pressure equation's operator, its coefficients and right-hand side, and the vector kernels.

Operator
--------
On a level of ``(nx, ny, nz)`` cells with face conductances ``Tx (nx+1, ny, nz)``,
``Ty (nx, ny+1, nz)``, ``Tz (nx, ny, nz+1)`` (``T_f = a_f / h^2``, package docstring, eq. 2)
the solvers apply the positive form

    (L x)_c = D_c x_c - sum over the interior (and periodic) faces f of c  T_f x_nb(f),
    D_c = sum of the six face conductances of c (boundary faces included),

:func:`_lap`. The boundary conditions live in the conductances of the boundary faces, written
by :func:`_load_coeffs`: ``2 a_f / h^2`` on a Dirichlet face, 0 on a Neumann face; on a periodic
axis faces 0 and n both hold ``a_0 / h^2`` and couple cell 0 to cell n - 1. The right-hand side
``f = g - b`` with ``g_c = sum over the Dirichlet faces of c of T_f p_bc`` is written by
:func:`_load_rhs`.

Layouts
-------
A level lives either in 3-D ndarrays (cells ``x[i, j, k]``, faces ``Tx[i, j, k]``; every level of
the per-level multigrid and the fine grid) or in flat 1-D arrays that hold several levels one
after another (the packed serial levels of fused.py). A level is described by an i32 vector of
``_NMETA`` entries, ``m = (nx, ny, nz, rx, ry, rz, oc, ox, oy, oz)``: its cell counts, the
coarsening ratio to the next coarser level, and, for flat arrays, the offsets of its cells and
of its x-, y- and z-faces. :func:`_cell`, :func:`_xface`, :func:`_yface`, :func:`_zface` turn
(i, j, k) into an index of either layout (chosen at compile time by the array's dimension), so
the operator and the multigrid's funcs are written once for both and do the same arithmetic in
the same order in both (the bits of the two layouts are the same: tests/validation/test_poisson.py).

Loop shape
----------
Every loop over a level runs in parallel over the (i, j) columns with a serial inner loop over
k, and a reduction adds one float atomic per column. ``serial`` (a template flag) runs a func's
loops on one thread (small levels; their reductions then add in one order).

Scalars
-------
Reductions and the CG scalars live in a small device array ``scal`` (slots ``_RR`` .. ``_DMIN``),
so an iteration needs no host round trip.

Kernels (on the fine grid's 3-D arrays; reads -> writes)
-------------------------------------------------------
* :func:`_load_coeffs`: the fields a_x, a_y, a_z -> Tx, Ty, Tz;
* :func:`_load_rhs`: the fields b, p and T* -> f (= g - b), x (= p, the warm start);
* :func:`_store_p`: x -> the field p;
* :func:`_build_diag`: T* -> diag; :func:`_diag_check`: diag -> scal[_DMIN] (min D),
  scal[_DMAX] (max D), scal[_SUM] (sum D, which NaN or inf in a coefficient makes non-finite);
* :func:`_fill`: -> x; :func:`_mean_zero`: x -> x; :func:`_norm2`: x -> scal[slot];
  :func:`_residual`: f, x, T*, diag -> r = f - L x, scal[_RR] = ||r||^2, scal[_XX] = ||x||^2
  (for the round-off test, solver.py).
"""
import taichi as ti

from ..layout import NMETA as _NMETA  # noqa: F401  (entries of a level descriptor m; fused.py, solver.py)
from ..layout import NSCAL as _NSCAL

# slots of the per-solver scalar array
_RR, _FF, _RZ, _RZN, _DQ, _ALPHA, _BETA, _SUM, _DMIN, _DMAX, _XX = range(_NSCAL)

_A3 = ti.types.ndarray(ndim=3)
_A1 = ti.types.ndarray(ndim=1)
_PER = ti.types.vector(3, ti.i32)  # 1 on a periodic axis
_MI = ti.types.ndarray(dtype=ti.i32, ndim=2)  # rows of level descriptors (fused.py)


# ----------------------------------------------------------------------------- layouts

@ti.func
def _grid(x: ti.template(), rx=1, ry=1, rz=1):
    """The descriptor m of a level stored in the 3-D array x (offsets unused)."""
    return ti.Vector([x.shape[0], x.shape[1], x.shape[2], rx, ry, rz, 0, 0, 0, 0], ti.i32)


@ti.func
def _cell(x: ti.template(), m, i, j, k):
    """Index of cell (i, j, k) of level m in x (3-D: (i, j, k); flat: oc + (i ny + j) nz + k)."""
    if ti.static(len(x.shape) == 1):
        return m[6] + (i * m[1] + j) * m[2] + k
    else:
        return ti.Vector([i, j, k])


@ti.func
def _xface(T: ti.template(), m, i, j, k):
    """Index of x-face (i, j, k), 0 <= i <= nx (flat: ox + (i ny + j) nz + k)."""
    if ti.static(len(T.shape) == 1):
        return m[7] + (i * m[1] + j) * m[2] + k
    else:
        return ti.Vector([i, j, k])


@ti.func
def _yface(T: ti.template(), m, i, j, k):
    """Index of y-face (i, j, k), 0 <= j <= ny (flat: oy + (i (ny + 1) + j) nz + k)."""
    if ti.static(len(T.shape) == 1):
        return m[8] + (i * (m[1] + 1) + j) * m[2] + k
    else:
        return ti.Vector([i, j, k])


@ti.func
def _zface(T: ti.template(), m, i, j, k):
    """Index of z-face (i, j, k), 0 <= k <= nz (flat: oz + (i ny + j)(nz + 1) + k)."""
    if ti.static(len(T.shape) == 1):
        return m[9] + (i * m[1] + j) * (m[2] + 1) + k
    else:
        return ti.Vector([i, j, k])


# ----------------------------------------------------------------------------- the operator
# Why columns: on the CPU a loop over the (i, j) columns with a serial loop over k is about 3x
# faster than a 3-D loop over ndarray shapes (which pays integer divisions per cell), and a sum
# with one float atomic per column about 20x faster than one per cell (64^3 cells, 2 cores).

@ti.func
def _lap(Tx: ti.template(), Ty: ti.template(), Tz: ti.template(), diag: ti.template(),
         x: ti.template(), m, i, j, k, per):
    """(L x)_ijk = D_c x_c - sum over the interior (and periodic) faces T_f x_nb on level m."""
    nx, ny, nz = m[0], m[1], m[2]
    s = diag[_cell(diag, m, i, j, k)] * x[_cell(x, m, i, j, k)]
    if i > 0:
        s -= Tx[_xface(Tx, m, i, j, k)] * x[_cell(x, m, i - 1, j, k)]
    elif per[0]:
        s -= Tx[_xface(Tx, m, 0, j, k)] * x[_cell(x, m, nx - 1, j, k)]
    if i < nx - 1:
        s -= Tx[_xface(Tx, m, i + 1, j, k)] * x[_cell(x, m, i + 1, j, k)]
    elif per[0]:
        s -= Tx[_xface(Tx, m, nx, j, k)] * x[_cell(x, m, 0, j, k)]
    if j > 0:
        s -= Ty[_yface(Ty, m, i, j, k)] * x[_cell(x, m, i, j - 1, k)]
    elif per[1]:
        s -= Ty[_yface(Ty, m, i, 0, k)] * x[_cell(x, m, i, ny - 1, k)]
    if j < ny - 1:
        s -= Ty[_yface(Ty, m, i, j + 1, k)] * x[_cell(x, m, i, j + 1, k)]
    elif per[1]:
        s -= Ty[_yface(Ty, m, i, ny, k)] * x[_cell(x, m, i, 0, k)]
    if k > 0:
        s -= Tz[_zface(Tz, m, i, j, k)] * x[_cell(x, m, i, j, k - 1)]
    if k < nz - 1:
        s -= Tz[_zface(Tz, m, i, j, k + 1)] * x[_cell(x, m, i, j, k + 1)]
    return s


@ti.func
def _diag_at(Tx: ti.template(), Ty: ti.template(), Tz: ti.template(), m, i, j, k):
    """D_c of cell (i, j, k) of level m: the sum of its six face conductances, in this order."""
    return (Tx[_xface(Tx, m, i, j, k)] + Tx[_xface(Tx, m, i + 1, j, k)]
            + Ty[_yface(Ty, m, i, j, k)] + Ty[_yface(Ty, m, i, j + 1, k)]
            + Tz[_zface(Tz, m, i, j, k)] + Tz[_zface(Tz, m, i, j, k + 1)])


@ti.func
def _zero(x: ti.template(), m, serial: ti.template()):
    """x = 0 on the cells of level m."""
    nx, ny, nz = m[0], m[1], m[2]
    ti.loop_config(serialize=serial)
    for ij in range(nx * ny):
        i, j = ij // ny, ij % ny
        for k in range(nz):
            x[_cell(x, m, i, j, k)] = 0.0


# ----------------------------------------------------------------------------- coefficients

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


@ti.func
def _build_diag_f(Tx: ti.template(), Ty: ti.template(), Tz: ti.template(), diag: ti.template(),
                  serial: ti.template()):
    m = _grid(diag)
    nx, ny, nz = m[0], m[1], m[2]
    ti.loop_config(serialize=serial)
    for ij in range(nx * ny):
        i, j = ij // ny, ij % ny
        for k in range(nz):
            diag[i, j, k] = _diag_at(Tx, Ty, Tz, m, i, j, k)


@ti.kernel
def _build_diag(Tx: _A3, Ty: _A3, Tz: _A3, diag: _A3, serial: ti.template()):
    """D_c = sum of the six face conductances of c (boundary faces: 2a/h^2 or 0).
    Reads Tx, Ty, Tz; writes diag."""
    _build_diag_f(Tx, Ty, Tz, diag, serial)


@ti.func
def _diag_check_f(diag: ti.template(), scal: ti.template(), serial: ti.template()):
    nx, ny, nz = diag.shape[0], diag.shape[1], diag.shape[2]
    scal[_DMIN] = diag[0, 0, 0]
    scal[_DMAX] = diag[0, 0, 0]
    scal[_SUM] = 0.0
    ti.loop_config(serialize=serial)
    for ij in range(nx * ny):
        i, j = ij // ny, ij % ny
        s = 0.0
        mn = diag[i, j, 0]
        mx = diag[i, j, 0]
        for k in range(nz):
            s += diag[i, j, k]
            mn = ti.min(mn, diag[i, j, k])
            mx = ti.max(mx, diag[i, j, k])
        ti.atomic_min(scal[_DMIN], mn)
        ti.atomic_max(scal[_DMAX], mx)
        scal[_SUM] += s


@ti.kernel
def _diag_check(diag: _A3, scal: _A1, serial: ti.template()):
    """scal[_DMIN] = min D_c, scal[_DMAX] = max D_c, scal[_SUM] = sum D_c (NaN/inf propagate
    into the sum). Reads diag; writes scal[_DMIN], scal[_DMAX], scal[_SUM]."""
    _diag_check_f(diag, scal, serial)


# ----------------------------------------------------------------------------- field <-> array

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


# ----------------------------------------------------------------------------- vector kernels

@ti.kernel
def _fill(value: float, x: _A3):
    """x = value. Writes x."""
    nx, ny, nz = x.shape[0], x.shape[1], x.shape[2]
    for ij in range(nx * ny):
        i, j = ij // ny, ij % ny
        for k in range(nz):
            x[i, j, k] = value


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
    m = _grid(x)
    nx, ny, nz = m[0], m[1], m[2]
    scal[_RR] = 0.0
    scal[_XX] = 0.0
    ti.loop_config(serialize=serial)
    for ij in range(nx * ny):
        i, j = ij // ny, ij % ny
        s = 0.0
        sx = 0.0
        for k in range(nz):
            v = f[i, j, k] - _lap(Tx, Ty, Tz, diag, x, m, i, j, k, per)
            r[i, j, k] = v
            s += v * v
            sx += x[i, j, k] * x[i, j, k]
        scal[_RR] += s
        scal[_XX] += sx


@ti.kernel
def _residual(f: _A3, x: _A3, Tx: _A3, Ty: _A3, Tz: _A3, diag: _A3, per: _PER, r: _A3, scal: _A1,
              serial: ti.template()):
    """r = f - L x, scal[_RR] = ||r||^2, scal[_XX] = ||x||^2. Reads f, x, T*, diag; writes r,
    scal[_RR], scal[_XX]."""
    _residual_f(f, x, Tx, Ty, Tz, diag, per, r, scal, serial)
