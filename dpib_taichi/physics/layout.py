"""Field tables: what a physics part allocates, as data, so that its memory can be counted
without building it.

A part describes its Taichi fields as a list of :class:`Field` (name, element type, shape,
vector components, placement group) in a pure function that imports no Taichi (the scene
loader calls it for the memory estimate of ``dpib check`` and the size checks at load); its
``_alloc_*`` method allocates exactly that list with :func:`allocate`. Estimate and
allocation therefore read the same sizes:

    bytes = sum over fields of  prod(shape) * max(1, components) * size(element type)

with size 8 (f64, i64), 4 (f32, i32), 1 (u8) and the two float roles resolved by the run's
precision (``time.precision``, :func:`role_bytes`):

    precision   "real"   "low"
    f64         f64      f64
    mixed       f64      f32
    f32         f32      f32

"real" is Taichi's default float (kernel arithmetic and locals: f64 under mixed); "low" is a
field that only carries a per-step increment or a rate, where f32's relative 6e-8 is far below
the scheme's own error (the DEM's O(dt^2) integration, the contact laws' fitted constants, the
drag closures' 10-20 %): bead velocities v, w and their half-step copies vp, wp; bead forces
and torques f, t, f_ext and the inbox of partner forces; the pair store's damping factor
pair_sm = sqrt(m_eff); the tangential spring histories (hist_dt, pair_dt, wall_dt, int_dt: an
elastic displacement of at most mu f_n / k_t, a fraction of the overlap, never added to a
position); the exchange's per-face coefficients and
forces beta_*, bv_*, f_ib_* and its per-bead scratch (u_p, gradp_p, eps_p, beta_p, f_drag,
f_press). Everything a difference of nearly equal numbers is taken from stays "real":
positions x and radius (an overlap of 1e-3 d on a position of 1e2-1e3 d needs 1e-6-1e-8
relative), the positions of the last list build x_ref, masses and inverse inertias, every sum
and reduction (energies, momenta, the voidage deposit solid, the intruder's contact sum
c_f/c_t and its block sums), the gas velocities, voidage and pressure, and the pressure solver's iterate and operator (an f32 iterate
stalls near 1e-7 relative residual, the scenes ask 1e-8). Kernels read "low" fields into f64
arithmetic and store into them with an explicit ``ti.cast(..., field.dtype)`` (:func:`put`
on the host), so the compiler is never asked to narrow silently.

Fields of one ``group`` share a shape and are placed side by side in one dense
node (``ti.root.dense(ti.i, N).place(...)``: an array of structures, the layout the pair loop
reads), the others each in their own; the bytes do not depend on the grouping.
"""
from __future__ import annotations

from dataclasses import dataclass

SIZES = {"f64": 8, "i64": 8, "f32": 4, "i32": 4, "u8": 1}


@dataclass(frozen=True)
class Field:
    """One field of a table: attribute name, element type ("real" | "low" | "i32" | "f64" | ...),
    shape (() for a 0-d field), vector components (0: a scalar field), placement group (a
    one-dimensional shape), index offset (() for none; not with a group)."""
    name: str
    dtype: str
    shape: tuple = ()
    n: int = 0
    group: str = ""
    offset: tuple = ()


PRECISIONS = ("f64", "f32", "mixed")
ROLES = {"f64": {"real": "f64", "low": "f64"}, "f32": {"real": "f32", "low": "f32"},
         "mixed": {"real": "f64", "low": "f32"}}


def role_types(precision: str) -> dict:
    """The element type of each float role under ``precision`` (module docstring's table)."""
    if precision not in ROLES:
        raise ValueError(f"precision = {precision!r} is not one of {', '.join(PRECISIONS)}")
    return ROLES[precision]


def real_bytes(precision: str) -> int:
    """Bytes of the run's real type: 8 for "f64" and "mixed", 4 for "f32"."""
    return SIZES[role_types(precision)["real"]]


def role_bytes(precision: str) -> dict:
    """Bytes of each float role under ``precision``: {"real": 8|4, "low": 8|4}."""
    return {k: SIZES[v] for k, v in role_types(precision).items()}


def field_bytes(table, precision: str) -> int:
    """Bytes of the fields of ``table`` under ``precision`` (module docstring)."""
    sizes = dict(SIZES, **role_bytes(precision))
    total = 0
    for f in table:
        count = 1
        for s in f.shape:
            count *= int(s)
        total += count * max(1, f.n) * sizes[f.dtype]
    return total


def on_cpu() -> bool:
    """Whether Taichi runs on the CPU (x64 or arm64): the parts choose their CPU or GPU kernel
    forms by it (Taichi must be initialised)."""
    import taichi as ti
    return ti.lang.impl.current_cfg().arch in (ti.x64, ti.arm64)


def allocate(owner, table):
    """Allocate the fields of ``table`` as attributes of ``owner`` (Taichi initialised; the
    roles "real" and "low" resolved by backend.precision())."""
    import taichi as ti

    from .. import backend
    types = {"f64": ti.f64, "f32": ti.f32, "i64": ti.i64, "i32": ti.i32, "u8": ti.u8}
    low = role_types(backend.precision() or "f64")["low"]
    types.update(real=float, low=ti.f32 if low == "f32" else float)  # float: Taichi's default_fp
    groups: dict = {}
    for f in table:
        dtype = types[f.dtype]
        if f.group:
            fld = ti.Vector.field(f.n, dtype) if f.n else ti.field(dtype)
            groups.setdefault(f.group, (f.shape, []))[1].append(fld)
        else:
            off = tuple(f.offset) if f.offset else None
            fld = (ti.Vector.field(f.n, dtype, f.shape, offset=off) if f.n
                   else ti.field(dtype, f.shape, offset=off))
        setattr(owner, f.name, fld)
    for shape, members in groups.values():
        if len(shape) != 1:
            raise ValueError(f"a placement group is one-dimensional, not of shape {shape}")
        ti.root.dense(ti.i, shape[0]).place(*members)


def np_type(field):
    """The numpy element type of a Taichi field (f32 for a "low" field under mixed)."""
    from taichi.lang.util import to_numpy_type
    return to_numpy_type(field.dtype)


def put(field, array):
    """field.from_numpy(array) in the field's own element type: a "low" field is written from an
    f64 array by numpy's rounding, not by a narrowing store in Taichi's copy kernel."""
    import numpy as np
    field.from_numpy(np.ascontiguousarray(array, dtype=np_type(field)))


# the intruder's state and forces (physics/intruder.py: checkpointed, read by the host in one
# transfer through its field packed)
INTRUDER_STATE = ("x", "v", "w", "vp", "wp", "f_contact", "t_contact", "f_fluid", "t_fluid")


def intruder_fields() -> list:
    """physics/intruder.py, the intruder's 0-d fields: INTRUDER_STATE and g (vectors),
    radius_f, inv_mass, inv_inertia, mode_f; packed (the state side by side, one vector each)."""
    return ([Field(k, "real", (), 3) for k in INTRUDER_STATE + ("g",)]
            + [Field(k, "real", ()) for k in ("radius_f", "inv_mass", "inv_inertia")] + [Field("mode_f", "i32", ())]
            + [Field("packed", "real", (len(INTRUDER_STATE),), 3)])
