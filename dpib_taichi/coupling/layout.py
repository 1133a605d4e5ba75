"""The exchange's fields as a table (physics.layout), which coupling/exchange.py allocates
from. Importing this module imports no Taichi (the scene loader's memory estimate reads it).
"""
from __future__ import annotations

from ..physics.fluid.layout import face_shapes
from ..physics.layout import Field


# The CPU's scatters (voidage, drag spreading) add into SCATTER_CHUNKS private copies of the grid,
# one per chunk of consecutive beads, each chunk on one thread without atomics, and then sum the
# copies in chunk order (coupling/exchange.py, "Scatters"); a GPU scatters with float atomics
# (chunks = 0). A fixed count, so that the sums do not depend on the thread count: 16 keeps 16
# threads busy and costs 16 grid copies (0.2 MB a field at 16^3 cells, 7 MB at the paper's 30 x
# 30 x 60).
SCATTER_CHUNKS_CPU = 16


def exchange_fields(N: int, cells, chunks: int = SCATTER_CHUNKS_CPU) -> list:
    """exchange.py, per bead (N: the DEM's capacity): u_p (gas velocity at the bead), gradp_p
    (pressure gradient there), eps_p (voidage there), beta_p (beta_a, kg/s), f_drag, f_press (the
    bead's drag and pressure forces); per cell solid (unclamped 1 - eps) and gradp_c (the cell's
    pressure gradient the beads interpolate); n_clamped (cells at eps_min), rho_g, mu_g, eps_min;
    with chunks > 0 the chunks' private copies part_solid (cells) and part_beta_x/y/z,
    part_bv_x/y/z (faces), each of shape (chunks, ...). The per-bead fields are "low"
    (physics/layout.py: f32 under time.precision = "mixed"), solid (a sum of bead volumes) and
    gradp_c "real", the copies as what they sum into."""
    shape = tuple(int(c) for c in cells)
    r = [Field("u_p", "low", (N,), 3), Field("gradp_p", "low", (N,), 3), Field("eps_p", "low", (N,)),
         Field("beta_p", "low", (N,)), Field("f_drag", "low", (N,), 3), Field("f_press", "low", (N,), 3),
         Field("solid", "real", shape), Field("gradp_c", "real", shape, 3), Field("n_clamped", "i32", ()),
         Field("rho_g", "real", ()), Field("mu_g", "real", ()), Field("eps_min", "real", ())]
    K = int(chunks)
    if K:
        r.append(Field("part_solid", "real", (K,) + shape))
        for axis, fs in zip("xyz", face_shapes(shape)):
            r += [Field(f"part_beta_{axis}", "low", (K,) + fs), Field(f"part_bv_{axis}", "low", (K,) + fs)]
    return r


def ib_fields(n_markers: int, columns: int = 0) -> list:
    """ib.py: per marker r_l (its offset from the centre), u_l, F_l; force_ib, torque_ib, v_prev,
    w_prev, u_int, l_int, u_int_prev, l_int_prev (0-d vectors); with columns > 0 (the support
    box's integrals a thread per column of faces, a GPU's form) their column sums _col_p,
    _col_l per component."""
    N = int(n_markers)
    r = ([Field(k, "real", (N,), 3) for k in ("r_l", "u_l", "F_l")]
         + [Field(k, "real", (), 3) for k in ("force_ib", "torque_ib", "v_prev", "w_prev", "u_int", "l_int",
                                               "u_int_prev", "l_int_prev")])
    if columns:
        r += [Field("_col_p", "real", (3, int(columns))), Field("_col_l", "real", (3, int(columns)), 3)]
    return r
