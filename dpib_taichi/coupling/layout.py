"""The exchange's fields as a table (physics.layout), which coupling/exchange.py allocates
from. Importing this module imports no Taichi (the scene loader's memory estimate reads it).
"""
from __future__ import annotations

from ..physics.layout import Field


def exchange_fields(N: int, cells) -> list:
    """exchange.py, per bead (N: the DEM's capacity): u_p (gas velocity at the bead), gradp_p
    (pressure gradient there), eps_p (voidage there), beta_p (beta_a, kg/s), f_drag, f_press (the
    bead's drag and pressure forces); per cell solid (unclamped 1 - eps); n_clamped (cells at
    eps_min), rho_g, mu_g, eps_min. The per-bead fields are "low" (physics/layout.py: f32 under
    time.precision = "mixed"), solid (a sum of bead volumes) "real"."""
    shape = tuple(int(c) for c in cells)
    return [Field("u_p", "low", (N,), 3), Field("gradp_p", "low", (N,), 3), Field("eps_p", "low", (N,)),
            Field("beta_p", "low", (N,)), Field("f_drag", "low", (N,), 3), Field("f_press", "low", (N,), 3),
            Field("solid", "real", shape), Field("n_clamped", "i32", ()), Field("rho_g", "real", ()),
            Field("mu_g", "real", ()), Field("eps_min", "real", ())]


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
