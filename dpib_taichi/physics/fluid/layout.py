"""The gas's fields as tables (physics.layout) and the pressure solver's arrays, counted from
the shapes the grid and the solver allocate. Importing this module imports no Taichi, so the
scene loader counts the gas's memory from the same sizes (:func:`gas_bytes`).

cells: (nx, ny, nz); faces normal to x, y, z: (nx+1, ny, nz), (nx, ny+1, nz), (nx, ny, nz+1).
"""
from __future__ import annotations

from ..layout import Field, field_bytes

NSCAL = 11  # scalars of the Krylov iteration (pressure/stencil.py)
NMETA = 10  # entries of a multigrid level descriptor (pressure/stencil.py)
SERIAL_BELOW = 32768  # levels of fewer cells run on one thread on the CPU (pressure/solver.py)
SERIAL_BELOW_GPU = 4096  # ... on a GPU


def face_shapes(cells) -> tuple:
    nx, ny, nz = (int(c) for c in cells)
    return (nx + 1, ny, nz), (nx, ny + 1, nz), (nx, ny, nz + 1)


def grid_fields(cells, ib: bool) -> list:
    """grid.py: eps, eps_old, eps_u (the eps_old of the step that made u), p, div per cell; u, v,
    w, u_star, v_star, w_star, beta_x/y/z, bv_x/y/z on faces, and with an intruder f_ib_x/y/z.
    The exchange's beta_*, bv_* and f_ib_* are "low" (physics/layout.py: f32 under time.precision
    = "mixed"); the gas's velocities, voidage and pressure "real"."""
    shape = tuple(int(c) for c in cells)
    fx, fy, fz = face_shapes(shape)
    r = [Field(k, "real", shape) for k in ("eps", "eps_old", "eps_u", "p", "div")]
    for names in (("u", "v", "w"), ("u_star", "v_star", "w_star")):
        r += [Field(k, "real", s) for k, s in zip(names, (fx, fy, fz))]
    for names in (("beta_x", "beta_y", "beta_z"), ("bv_x", "bv_y", "bv_z")) + ((("f_ib_x", "f_ib_y", "f_ib_z"),)
                                                                                if ib else ()):
        r += [Field(k, "low", s) for k, s in zip(names, (fx, fy, fz))]
    return r


def coarse_levels(shape, per, method: str) -> list:
    """The multigrid's levels as (shape, ratio from the finer level), finest first (ratio None;
    just that one unless mgpcg): each coarsens by 2 along an axis of more than 2 cells (a
    periodic axis only while its count is a multiple of 4), until no axis coarsens."""
    cur = tuple(int(n) for n in shape)
    levels = [(cur, None)]
    if method != "mgpcg":
        return levels
    while True:
        ratio = tuple((2 if n % 4 == 0 else 1) if per[a] else (2 if n > 2 else 1) for a, n in enumerate(cur))
        if max(ratio) == 1:
            return levels
        cur = tuple((n + r - 1) // r for n, r in zip(cur, ratio))
        levels.append((cur, ratio))


def pressure_fields(shape, method: str, per, serial_below: int, cpu: bool = True) -> list:
    """Every array of a PressureSolver (pressure/solver.py): the fields a_x, a_y, a_z, b, p;
    the ndarrays of the iteration (_x, _f, _r, _z, _d, _q, _scal), of each level (Tx, Ty, Tz,
    diag; f and x on the coarse levels, the fine level's are _r and _z), and of the packed
    serial levels (meta, F, X, DIAG, TX, TY, TZ) when two or more are serial, and of the whole
    solve in one launch (_out64, and its placeholders without packed levels)."""
    shape = tuple(int(n) for n in shape)
    fx, fy, fz = face_shapes(shape)
    r = [Field("a_x", "real", fx), Field("a_y", "real", fy), Field("a_z", "real", fz),
         Field("b", "real", shape), Field("p", "real", shape)]
    r += [Field(k, "real", shape) for k in ("_x", "_f", "_r", "_z", "_d", "_q")] + [Field("_scal", "real", (NSCAL,))]
    levels = [lev for lev, _ in coarse_levels(shape, per, method)]
    for q, lev in enumerate(levels):
        lx, ly, lz = face_shapes(lev)
        r += [Field(f"level{q}.Tx", "real", lx), Field(f"level{q}.Ty", "real", ly), Field(f"level{q}.Tz", "real", lz),
              Field(f"level{q}.diag", "real", lev)]
        if q:
            r += [Field(f"level{q}.f", "real", lev), Field(f"level{q}.x", "real", lev)]
    serial = [lev[0] * lev[1] * lev[2] < serial_below for lev in levels]
    first = next((q for q, s in enumerate(serial) if s), len(levels))
    fused = len(levels) - first >= 2
    if fused:
        packed = levels[first:]
        oc = sum(a * b * c for a, b, c in packed)
        ox, oy, oz = (sum(f[i][0] * f[i][1] * f[i][2] for f in map(face_shapes, packed)) for i in range(3))
        r += [Field("_meta", "i32", (len(packed), NMETA))]
        r += [Field(k, "real", (oc,)) for k in ("_F", "_X", "_DIAG")]
        r += [Field(k, "real", (n,)) for k, n in (("_TX", ox), ("_TY", oy), ("_TZ", oz))]
    if cpu and all(serial) and (method == "cg" or (fused and first == 0)):
        r.append(Field("_out64", "f64", (4,)))
        if not fused:
            r += [Field("_meta", "i32", (1, NMETA))] + [Field(k, "real", (1,)) for k in ("_F", "_X", "_DIAG", "_TX",
                                                                                         "_TY", "_TZ")]
    return r


def flow_fields(cells) -> list:
    """flow.py, the FlowSolver's own fields: _out (a 0-d result), _mom (the momentum budget: the
    gas momentum in 0-2, the walls' force in 3-5),
    and the predictor's scratch: _nu0.._nu2, the added diffusivity per face and direction (a
    3-vector per face of each component), and _phi0.._phi8, the momentum flux of component c
    across direction d at [3 c + d], with one more entry along d (index -1: the first lower
    face)."""
    fs = face_shapes(tuple(int(c) for c in cells))
    r = [Field("_out", "real", ()), Field("_mom", "real", (6,))]
    r += [Field(f"_nu{c}", "real", fs[c], 3) for c in range(3)]
    for c in range(3):
        for d in range(3):
            shape = list(fs[c])
            shape[d] += 1
            offset = [0, 0, 0]
            offset[d] = -1
            r.append(Field(f"_phi{3 * c + d}", "real", tuple(shape), offset=tuple(offset)))
    return r


def gas_bytes(cells, method: str, periodic, ib: bool, precision: str, cpu: bool = True) -> int:
    """Bytes of a scene's gas under ``precision`` (time.precision): the Grid, the FlowSolver
    and its PressureSolver."""
    per = [1 if "xyz"[a] in periodic else 0 for a in range(3)]
    serial_below = SERIAL_BELOW if cpu else SERIAL_BELOW_GPU
    table = grid_fields(cells, ib) + flow_fields(cells) + pressure_fields(cells, method, per, serial_below, cpu)
    return field_bytes(table, precision)
