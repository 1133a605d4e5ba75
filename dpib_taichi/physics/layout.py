"""Field tables: what a physics part allocates, as data, so that its memory can be counted
without building it.

A part describes its Taichi fields as a list of :class:`Field` (name, element type, shape,
vector components, placement group) in a pure function that imports no Taichi (the scene
loader calls it for the memory estimate of ``dpib check`` and the size checks at load); its
``_alloc_*`` method allocates exactly that list with :func:`allocate`. Estimate and
allocation therefore read the same sizes:

    bytes = sum over fields of  prod(shape) * max(1, components) * size(element type)

with size 8 (f64, i64), 4 (f32, i32), 1 (u8) and the real type ("real") that of the run's
precision. Fields of one ``group`` share a shape and are placed side by side in one dense
node (``ti.root.dense(ti.i, N).place(...)``: an array of structures, the layout the pair loop
reads), the others each in their own; the bytes do not depend on the grouping.
"""
from __future__ import annotations

from dataclasses import dataclass

SIZES = {"f64": 8, "i64": 8, "f32": 4, "i32": 4, "u8": 1}


@dataclass(frozen=True)
class Field:
    """One field of a table: attribute name, element type ("real" | "i32" | "f64" | ...),
    shape (() for a 0-d field), vector components (0: a scalar field), placement group (a
    one-dimensional shape), index offset (() for none; not with a group)."""
    name: str
    dtype: str
    shape: tuple = ()
    n: int = 0
    group: str = ""
    offset: tuple = ()


def real_bytes(precision: str) -> int:
    """Bytes of the run's real type: 8 for "f64", 4 for "f32"."""
    return 8 if precision == "f64" else 4


def field_bytes(table, real: int) -> int:
    """Bytes of the fields of ``table`` with reals of ``real`` bytes (module docstring)."""
    total = 0
    for f in table:
        count = 1
        for s in f.shape:
            count *= int(s)
        total += count * max(1, f.n) * (real if f.dtype == "real" else SIZES[f.dtype])
    return total


def allocate(owner, table):
    """Allocate the fields of ``table`` as attributes of ``owner`` (Taichi initialised)."""
    import taichi as ti
    types = {"real": float, "f64": ti.f64, "f32": ti.f32, "i64": ti.i64, "i32": ti.i32, "u8": ti.u8}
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


# the intruder's state and forces (physics/intruder.py: checkpointed, read by the host in one
# transfer through its field packed)
INTRUDER_STATE = ("x", "v", "w", "vp", "wp", "f_contact", "t_contact", "f_fluid", "t_fluid")


def intruder_fields() -> list:
    """physics/intruder.py, the intruder's 0-d fields: INTRUDER_STATE and g (vectors),
    radius_f, inv_mass, inv_inertia, mode_f; packed (the state side by side, one vector each)."""
    return ([Field(k, "real", (), 3) for k in INTRUDER_STATE + ("g",)]
            + [Field(k, "real", ()) for k in ("radius_f", "inv_mass", "inv_inertia")] + [Field("mode_f", "i32", ())]
            + [Field("packed", "real", (len(INTRUDER_STATE),), 3)])
