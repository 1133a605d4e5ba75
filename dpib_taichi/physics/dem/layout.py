"""The DEM's fields as tables (physics.layout): one pure function per part of the DEM, which
that part's ``_alloc_*`` method allocates from, and :func:`dem_fields`, all of them for one
DEM. Importing this module imports no Taichi, so the scene loader counts the DEM's memory
from the same sizes the DEM allocates.

N: bead capacity; S: contact-history slots per bead; NB: neighbour-list entries per bead;
C: binning-cell capacity; P = N * PAIRS_PER_BEAD: the pair store.

Roles (physics/layout.py): "low" (f32 under time.precision = "mixed") are v, w, vp, wp, f, t,
f_ext, the inbox of partner forces, the pair coefficient pair_sm (sqrt(m_eff)) and the spring
histories hist_dt, pair_dt, wall_dt, int_dt; "real" the rest: x, radius, mass, inv_mass,
inv_inertia, x_ref, allow, the reorder scratch tmp_v, tmp_s (x passes through them), the laws, the
intruder's contact sums c_f, c_t, blk_* and its wall history int_wall_dt (6 entries), and the
guards' sums.
"""
from __future__ import annotations

from ..layout import Field
from .constants import (LEAVING_CAPACITY, N_FLAGS, PAIRS_PER_BEAD, REDUCE_BLOCKS_CPU, REDUCE_BLOCKS_GPU,
                        SCAN_BLOCKS_CPU, SCAN_BLOCKS_GPU, level_sizes)


def state_fields(N: int, ext_force: bool) -> list:
    """state.py: x and radius side by side, then v, w, vp, wp (what a contact reads of its
    partner, next to each other); inv_mass, pid, f, t, mass, inv_inertia, f_ext (with gas
    forces); n; the reorder scratch tmp_v, tmp_s, tmp_i, perm."""
    r = [Field("x", "real", (N,), 3, "xr"), Field("radius", "real", (N,), 0, "xr")]
    r += [Field(k, "low", (N,), 3, "vw") for k in ("v", "w", "vp", "wp")]
    r += [Field("inv_mass", "real", (N,)), Field("pid", "i32", (N,)), Field("f", "low", (N,), 3),
          Field("t", "low", (N,), 3), Field("mass", "real", (N,)), Field("inv_inertia", "real", (N,))]
    if ext_force:
        r.append(Field("f_ext", "low", (N,), 3))
    r += [Field("n", "i32", ()), Field("tmp_v", "real", (N,), 3), Field("tmp_s", "real", (N,)),
          Field("tmp_i", "i32", (N,)), Field("perm", "i32", (N,))]
    return r


def scan_fields(prefix: str, m: int, blocks) -> list:
    """The scratch of a blocked exclusive scan of m entries: a field of block totals per level,
    named prefix0, prefix1, ... (cells.py collects them into a tuple)."""
    return [Field(f"{prefix}{lev}", "i32", (n + 1,)) for lev, n in enumerate(level_sizes(m, blocks))]


def list_fields(N: int, S: int, NB: int, scan=SCAN_BLOCKS_CPU) -> list:
    """lists.py: the history slots (hist_n, hist_pid, hist_dt: by owner, by pid, between list
    builds and in checkpoints), the row lists nbr_n, nbr (the build's scratch), the packed half
    lists own_start, pair_j, pair_owner, rpos, pair_dt, pair_sm (sqrt(m_eff)), the reverse
    index rev_n, rev_fill, rev_start, rev and the scan scratch bead_block, the inbox of forces
    and torques on partners, x_ref (positions at the last build) beside allow (how far each bead
    may move before the lists are rebuilt), the build's largest radius and allowance r_big,
    a_big, rebuild and margin."""
    P = N * PAIRS_PER_BEAD
    return [Field("hist_n", "i32", (N,)), Field("hist_pid", "i32", (N, S)), Field("hist_dt", "low", (N, S), 3),
            Field("nbr_n", "i32", (N,)), Field("nbr", "i32", (N, NB)), Field("own_start", "i32", (N + 1,)),
            Field("pair_j", "i32", (P,)), Field("pair_owner", "i32", (P,)), Field("rpos", "i32", (P,)),
            Field("pair_dt", "low", (P,), 3), Field("pair_sm", "low", (P,)), Field("rev_n", "i32", (N,)),
            Field("rev_fill", "i32", (N,)), Field("rev_start", "i32", (N + 1,)),
            Field("rev", "i32", (P,)), Field("inbox", "low", (P,), 6),
            Field("x_ref", "real", (N,), 3, "ref"), Field("allow", "real", (N,), 0, "ref"),
            Field("r_big", "real", ()), Field("a_big", "real", ()), Field("rebuild", "i32", ()),
            Field("margin", "real", ())] + scan_fields("bead_block", N, scan)


def force_fields(N: int, body: bool, reduce=REDUCE_BLOCKS_CPU) -> list:
    """forces.py: the bead-wall history wall_dt (N, 6) and its mask, gravity, wall_on, the
    contact laws law (4 pair types x k_n, k_t, c_n, c_t, friction), skin; with an intruder its
    bead history int_dt, c_on, the per-bead force and torque c_f, c_t, their block sums blk_f0,
    blk_t0, blk_f1, ... (reduce: the block sizes of each level), the intruder-wall history
    int_wall_dt and int_overlap."""
    r = [Field("wall_dt", "low", (N, 6), 3), Field("wall_mask", "i32", (N,)), Field("gravity", "real", (), 3),
         Field("wall_on", "i32", (6,)), Field("law", "real", (4, 5)), Field("skin", "real", ())]
    if body:
        r += [Field("int_dt", "low", (N,), 3), Field("c_on", "i32", (N,)), Field("c_f", "real", (N,), 3),
              Field("c_t", "real", (N,), 3), Field("int_wall_dt", "real", (6,), 3), Field("int_overlap", "real", ())]
        for lev, nb in enumerate(level_sizes(N, reduce)):
            r += [Field(f"blk_f{lev}", "real", (nb,), 3), Field(f"blk_t{lev}", "real", (nb,), 3)]
    return r


def cell_fields(N: int, C: int, scan=SCAN_BLOCKS_CPU) -> list:
    """cells.py: per bead cell_id, cell_rank, cell_list; per cell cell_count, cell_start,
    col_rank and the scan's block_off0, ...; the grid and its order (grid, col_stride, fast_axis),
    inv_h, box, per_on."""
    return [Field("cell_id", "i32", (N,)), Field("cell_rank", "i32", (N,)), Field("cell_list", "i32", (N,)),
            Field("cell_count", "i32", (C,)), Field("cell_start", "i32", (C + 1,)),
            Field("grid", "i32", (), 3), Field("col_stride", "i32", (), 3), Field("fast_axis", "i32", (), 3),
            Field("col_rank", "i32", (C,)), Field("inv_h", "real", (), 3), Field("box", "real", (), 3),
            Field("per_on", "i32", (3,))] + scan_fields("block_off", C, scan)


def integration_fields() -> list:
    """integration.py: fixed (a fixed bed)."""
    return [Field("fixed", "i32", ())]


def guard_fields() -> list:
    """guards.py: overlap_limit, d_max, max_overlap, the failure flags, n_escaped, the energy
    sums, and the beads park_escaped is taking out (leaving, n_leaving)."""
    return [Field("overlap_limit", "real", ()), Field("d_max", "real", ()), Field("max_overlap", "real", ()),
            Field("flags", "i32", (N_FLAGS,)), Field("n_escaped", "i32", ()), Field("sums", "real", (12,)),
            Field("leaving", "i32", (LEAVING_CAPACITY,)), Field("n_leaving", "i32", ())]


def dem_fields(capacity: int, cell_capacity: int, slots: int, neighbours: int, ext_force: bool,
               body: bool, gpu: bool = False) -> list:
    """Every field of a DEM(capacity, cell_capacity, slots, ext_force, neighbours, body) on the
    CPU (gpu: with a GPU's block sizes)."""
    N, C, S, NB = int(capacity), int(cell_capacity), int(slots), int(neighbours)
    scan = SCAN_BLOCKS_GPU if gpu else SCAN_BLOCKS_CPU
    reduce = REDUCE_BLOCKS_GPU if gpu else REDUCE_BLOCKS_CPU
    return (state_fields(N, ext_force) + list_fields(N, S, NB, scan) + force_fields(N, body, reduce)
            + cell_fields(N, C, scan) + integration_fields() + guard_fields())


def dem_capacities(n_beads: int, cells) -> tuple:
    """(bead capacity, cell capacity) of the DEM that model.build allocates for n_beads beads and
    the scene's neighbour cells: at least one bead (a field needs an entry); cells capped at
    max(4096, 8 n) (a grid much finer than the bead count only costs binning time: a falling
    bead in a tall box; configure() coarsens the grid to the capacity)."""
    n = int(n_beads)
    n_cells = 1
    for c in cells:
        n_cells *= int(c)
    return max(n, 1), min(n_cells, max(4096, 8 * n))
