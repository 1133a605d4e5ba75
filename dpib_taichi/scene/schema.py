"""The one schema every scene file is checked against: every key, its type, range, default and meaning.

A scene is TOML with every physical value in SI units. Each key has a type, a
range and a default; unknown keys are rejected with a "did you mean" hint, and
all problems are collected and reported together with their key paths
(:class:`dpib_taichi.errors.SceneError`). :data:`SCHEMA` below is the reference
of the scene keys (the help text of each); :data:`FILE_KEYS` are the two keys a
scene file may have on top of them (``extends``, ``without``).

Sections. [time] is required, and [domain] unless a bed gives the box
(particles.prepare, particles.from). [particles] is optional: a scene without it
has no beads (it reads as ``count = 0``). [contact] is optional where nothing
can touch (no beads and no intruder, or one bead and no walls...; the loader
says which pairs need it otherwise). [fluid], [intruder] and [render] switch
their physics on; [output] only holds settings with defaults.

Inherited values. With ``particles.prepare`` the scene takes the prepared
bed's ``particles.density`` and ``domain.size`` when it leaves them out (given,
they must equal the bed's); with ``particles.from`` it takes them from the scene
stored in that file when it leaves them out.

Variants (``extends``). ``extends = "other.toml"`` (a path relative to this
file) makes the scene the other scene with this file's keys merged over it:
tables merged key by key, values (lists included) replaced; ``without =
["fluid"]`` first leaves out sections or dotted keys of the other scene. A
chain of extends works, a cycle is an error naming the files. ``name`` is not
inherited (a variant is its own run: its ``name``, or its file's stem). Paths
in the other scene (``particles.prepare``, ``particles.from``) stay relative to
the file that wrote them.

Intruder velocity. ``intruder.velocity`` is a vector [vx, vy, vz] (z up:
[0, 0, -1] moves down at 1 m/s) or a number v >= 0, the speed straight down
(``velocity = 1.0`` is [0, 0, -1.0]); sweeps use numbers.
"""
from __future__ import annotations

import copy
import difflib
import math
from dataclasses import dataclass
from typing import Any, Callable

from ..constants import FACES, GRAVITY

ALWAYS_PRESENT = ("output",)  # sections that only hold settings with defaults (no physics)
# required sections, each unless one of these keys is given (a bed gives the box)
REQUIRED_SECTIONS = {"domain": ("particles.prepare", "particles.from"), "time": ()}
# optional sections whose keys other modules read whatever the scene: filled with their defaults
# when absent (required keys None), with these values on top
FILLED_WHEN_ABSENT = {"particles": {"count": 0, "density": 0.0},  # no beads (no bead mass)
                      "contact": {},  # no contact law: contact.k_n None
                      "domain": {}}  # the defaults, the bed's box
REQUIRED = object()


@dataclass
class Key:
    """One scene key: kind (see _check_kind), default, extra check, help text.

    unless: dotted keys of the scene; a REQUIRED key is not required when one of them is
    given (the value then comes from elsewhere, e.g. the prepared bed's density)."""
    kind: str
    default: Any = None
    check: Callable[[Any], str | None] | None = None
    help: str = ""
    choices: tuple = ()
    unless: tuple = ()


# Keys of a scene file that are resolved when the file is read, before the schema sees the
# scene (dpib_taichi/scene/files.py): they are not scene keys and cannot be set with --set.
FILE_KEYS = {
    "extends": "another scene file (path relative to this one) that this scene is a variant of: "
               "its keys, with this file's merged over them (tables key by key, values replaced)",
    "without": "with extends: sections or dotted keys of the extended scene to leave out, "
               "e.g. [\"fluid\"] (a list of strings)",
}


def positive(v):
    return None if v > 0 else "must be > 0"


def non_negative(v):
    return None if v >= 0 else "must be >= 0"


def restitution(v):
    return None if 0 < v <= 1 else "must be in (0, 1]"


def fraction_open(v):
    return None if 0 < v < 1 else "must be in (0, 1)"


def at_least(n):
    def check(v):
        return None if v >= n else f"must be >= {n}"
    return check


def in_range(lo, hi):
    def check(v):
        return None if lo <= v <= hi else f"must be in [{lo}, {hi}]"
    return check


def each_positive(v):
    return None if all(x > 0 for x in v) else "every entry must be > 0"


def ramp_check(v):
    if isinstance(v, (int, float)):
        return None
    times = [p[0] for p in v]
    if any(b <= a for a, b in zip(times, times[1:])):
        return "ramp times must increase strictly"
    return None


CONTACT_KEYS = {
    "k_n": Key("float", REQUIRED, positive, "normal spring stiffness, N/m"),
    "k_t": Key("float", None, positive, "tangential stiffness, N/m (default: from e_t)"),
    "e_n": Key("float", REQUIRED, restitution, "normal restitution coefficient"),
    "e_t": Key("float", REQUIRED, restitution, "tangential restitution coefficient"),
    "friction": Key("float", REQUIRED, non_negative, "Coulomb friction coefficient"),
}

SCHEMA: dict[str, Any] = {
    "name": Key("str", None, None, "run name (default: the file's stem)"),
    "domain": {
        "size": Key("vec3", REQUIRED, each_positive, "box size [Lx, Ly, Lz], m (with particles.prepare or "
                    "particles.from: the bed's box when left out)", unless=("particles.prepare", "particles.from")),
        "walls": Key("faces", ["x-", "x+", "y-", "y+", "z-"], None,
                     "box faces that are walls (default: all but z+, less the faces of periodic axes)"),
        "periodic": Key("axes", [], None, "side axes that wrap around (x, y): a bead or the gas leaving "
                        "through one face re-enters through the opposite one"),
        "gravity": Key("vec3", list(GRAVITY), None, "gravity, m/s^2"),
        "on_escape": Key("choice", "stop", None,
                         "a bead leaving through a face that is not a wall (an open top): stop the run "
                         "with a failure, or remove the bead from the run (ejecta of an impact; counted "
                         "in /series/escaped); through a wall face it is always a failure",
                         ("stop", "remove")),
    },
    "particles": {
        "diameter": Key("float", None, positive, "mean bead diameter, m"),
        "diameter_std": Key("float", 0.0, non_negative, "Gaussian std of the diameter, m (truncated at 3 std)"),
        "density": Key("float", REQUIRED, positive, "bead density, kg/m^3 (with particles.prepare or "
                       "particles.from: the bed's when left out)", unless=("particles.prepare", "particles.from")),
        "seed": Key("int", 0, non_negative, "random seed for diameters and placement"),
        "count": Key("int", None, non_negative, "number of beads placed on a jittered lattice from the floor up (0: no beads, as "
                     "a scene without [particles])"),
        "fill_height": Key("float", None, positive, "target settled bed height, m (count from a solid fraction of 0.6)"),
        "positions": Key("vec3list", None, None, "explicit bead centres, m"),
        "velocities": Key("vec3list", None, None, "explicit bead velocities, m/s"),
        "angular_velocities": Key("vec3list", None, None, "explicit angular velocities, rad/s"),
        "diameters": Key("floatlist", None, each_positive, "explicit diameters, m"),
        "from": Key("str", None, None, "run or bed file (HDF5) whose latest snapshot gives the beads"),
        "prepare": Key("str", None, None, "bed-preparation scene (path relative to this file): its settled bed, "
                       "prepared once and cached (dpib_taichi/bedcache.py), gives the beads"),
        "fixed": Key("bool", False, None, "hold every bead in place"),
        "lattice": Key("choice", "cubic", None, "start lattice of count/fill_height placement", ("cubic", "fcc")),
        "velocity": Key("vec3", [0.0, 0.0, 0.0], None, "initial velocity of every placed bead, m/s"),
    },
    "contact": {
        **CONTACT_KEYS,
        "max_overlap": Key("float", 0.1, fraction_open, "run-time guard: overlap limit, fraction of the smaller diameter"),
        "slots": Key("int", 16, in_range(4, 31), "contact-history slots per bead"),
        "wall": {k: Key(v.kind, None, v.check, v.help + " (walls; default: as beads)") for k, v in CONTACT_KEYS.items()},
    },
    "fluid": {
        "density": Key("float", REQUIRED, positive, "gas density, kg/m^3"),
        "viscosity": Key("float", REQUIRED, positive, "gas dynamic viscosity, Pa s"),
        "cells": Key("ivec3", REQUIRED, each_positive, "grid cells [nx, ny, nz]"),
        "inflow_velocity": Key("ramp", 0.0, ramp_check, "superficial inflow velocity, m/s, or [[t, U], ...]"),
        "solver": Key("choice", "mgpcg", None, "pressure solver", ("jacobi", "cg", "mgpcg")),
        "tolerance": Key("float", None, positive,
                         "relative residual of the pressure solve (default 1e-8 in f64, 1e-5 in f32)"),
        "max_iterations": Key("int", 500, at_least(1), "iteration cap of the pressure solve"),
        "side_walls": Key("choice", "no-slip", None, "gas condition on the wall faces", ("no-slip", "free-slip")),
        "eps_min": Key("float", 0.3, fraction_open, "lower clamp of the gas volume fraction"),
        "max_clamped_fraction": Key("float", 0.05, fraction_open,
                                    "run-time guard: largest fraction of cells clamped at eps_min"),
    },
    "intruder": {
        "diameter": Key("float", REQUIRED, positive, "intruder diameter, m"),
        "density": Key("float", REQUIRED, positive, "intruder density, kg/m^3"),
        "position": Key("vec3", None, None, "initial centre, m (or give above_bed)"),
        "above_bed": Key("float", None, non_negative,
                         "start this far above the bed (centred in x, y; the gap to the highest bead under it), m"),
        "velocity": Key("velocity", [0.0, 0.0, 0.0], None,
                        "initial velocity [vx, vy, vz], m/s (z up), or a number v0 >= 0: the speed straight "
                        "down, [0, 0, -v0]"),
        "angular_velocity": Key("vec3", [0.0, 0.0, 0.0], None, "initial angular velocity, rad/s"),
        "mode": Key("choice", "free", None, "free, fixed or prescribed velocity", ("free", "fixed", "prescribed")),
        "forcing_iterations": Key("int", 3, in_range(1, 20),
                                  "multi-direct-forcing passes per flow step (1: Uhlmann's single forcing)"),
        "end_after_stop": Key("float", None, non_negative,
                              "end the run this long after the intruder stops, s: after the first series row "
                              "at which its vertical velocity has turned from down to up or zero (the paper's "
                              "stopping time), the run ends this much later (unset: at time.end)"),
        "retraction": Key("float", 0.5, non_negative,
                          "IB markers retracted this fraction of a cell inside the surface (Breugem 2012)"),
    },
    "time": {
        "end": Key("float", REQUIRED, positive, "simulated end time, s"),
        "dem_steps_per_collision": Key("int", 20, None, "DEM steps per collision time t_c (>= 8)"),
        "dem_dt": Key("float", None, positive, "explicit DEM step, s (default: t_c / dem_steps_per_collision)"),
        "flow_dt_max": Key("float", None, positive, "largest flow step, s"),
        "precision": Key("choice", "f64", None,
                          "floating-point precision: f64, f32, or mixed (f64 arithmetic, positions, masses, "
                          "sums, gas and pressure; f32 bead velocities, forces, spring histories and "
                          "exchange fields)", ("f64", "f32", "mixed")),
        "reorder_steps": Key("int", 100, non_negative, "re-sort beads by cell every this many steps (0: never)"),
        "max_energy_rise": Key("float", 0.05, positive,
                               "run-time guard: largest rise of the total mechanical energy without a source "
                               "(no inflow, no prescribed intruder), fraction of the energy scale"),
    },
    "output": {
        "series_interval": Key("float", None, positive, "time-series interval, s (default: end/100)"),
        "snapshot_interval": Key("float", None, positive, "snapshot interval, s (default: end/10)"),
        "checkpoint_interval": Key("float", None, positive, "checkpoint/flush interval, s (default: the snapshot interval)"),
        "checkpoint_wall_seconds": Key("float", 300.0, positive, "also flush after this much wall time, s"),
        "plots": Key("bool", False, None, "after a finished run, write the paper-style plots to DIR/plots"),
    },
    "render": {
        "interval": Key("float", None, positive, "frame interval, s"),
        "width": Key("int", 640, at_least(16), "frame width, px"),
        "height": Key("int", 480, at_least(16), "frame height, px"),
        "camera": Key("choice", "oblique", None, "camera preset", ("side", "oblique", "top")),
        "colour_by": Key("choice", "velocity_z", None, "bead colour",
                         ("velocity_z", "speed", "height", "radius", "voidage")),
        "cutaway": Key("bool", True, None, "remove the beads in front of the intruder's centre plane"),
    },
}


def _is_num(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _fmt(v):
    s = repr(v)
    return s if len(s) <= 60 else s[:57] + "..."


def _check_kind(key: Key, v) -> tuple[Any, str | None]:
    """Return (normalised value, problem or None)."""
    k = key.kind
    if k == "float":
        if not _is_num(v):
            return v, "must be a number"
        if not math.isfinite(v):
            return v, "must be finite"
        return float(v), None
    if k == "int":
        if not isinstance(v, int) or isinstance(v, bool):
            return v, "must be an integer"
        return v, None
    if k == "bool":
        return (v, None) if isinstance(v, bool) else (v, "must be true or false")
    if k == "str":
        return (v, None) if isinstance(v, str) else (v, "must be a string")
    if k == "choice":
        if v not in key.choices:
            return v, "must be one of " + ", ".join(repr(c) for c in key.choices)
        return v, None
    if k in ("vec3", "ivec3"):
        if not (isinstance(v, list) and len(v) == 3):
            return v, "must be a list of 3 numbers"
        if k == "ivec3" and not all(isinstance(x, int) and not isinstance(x, bool) for x in v):
            return v, "must be a list of 3 integers"
        if not all(_is_num(x) and math.isfinite(x) for x in v):
            return v, "must be a list of 3 finite numbers"
        return ([float(x) for x in v] if k == "vec3" else list(v)), None
    if k == "velocity":
        if _is_num(v):
            if not math.isfinite(v) or v < 0:
                return v, "a speed must be a finite number >= 0 (it points down, -z)"
            return [0.0, 0.0, 0.0 - float(v)], None  # 0.0 - v: a speed of 0 is [0, 0, +0.0], as written out
        if not (isinstance(v, list) and len(v) == 3 and all(_is_num(x) and math.isfinite(x) for x in v)):
            return v, "must be a list of 3 finite numbers or one number >= 0 (a downward speed)"
        return [float(x) for x in v], None
    if k == "vec3list":
        if not (isinstance(v, list) and len(v) > 0 and all(
                isinstance(p, list) and len(p) == 3 and all(_is_num(x) and math.isfinite(x) for x in p)
                for p in v)):
            return v, "must be a non-empty list of [x, y, z] number triples"
        return [[float(x) for x in p] for p in v], None
    if k == "floatlist":
        if not (isinstance(v, list) and len(v) > 0 and all(_is_num(x) and math.isfinite(x) for x in v)):
            return v, "must be a non-empty list of finite numbers"
        return [float(x) for x in v], None
    if k == "faces":
        if not (isinstance(v, list) and all(isinstance(x, str) for x in v)):
            return v, "must be a list of face names"
        bad = [x for x in v if x not in FACES]
        if bad:
            return v, f"unknown face(s) {bad}; allowed: {', '.join(FACES)}"
        if len(set(v)) != len(v):
            return v, "lists a face twice"
        return list(v), None
    if k == "axes":
        if not (isinstance(v, list) and all(isinstance(x, str) for x in v)):
            return v, "must be a list of axis names"
        bad = [x for x in v if x not in ("x", "y")]
        if bad:
            return v, f"unknown or non-periodic axis {bad}; allowed: 'x', 'y' (z carries gravity and the inflow)"
        if len(set(v)) != len(v):
            return v, "lists an axis twice"
        return list(v), None
    if k == "ramp":
        if _is_num(v):
            return float(v), None
        if isinstance(v, list) and len(v) >= 1 and all(
                isinstance(p, list) and len(p) == 2 and all(_is_num(x) for x in p) for p in v):
            return [[float(a), float(b)] for a, b in v], None
        return v, "must be a number or a list of [time, velocity] pairs"
    raise AssertionError(k)


def _unknown(path: str, name: str, allowed) -> str:
    # every key tied for the best match, in schema order (k_m -> k_n or k_t, not just one of them)
    allowed = list(allowed)
    score = {a: difflib.SequenceMatcher(None, name, a).ratio() for a in allowed}
    best = max(score.values(), default=0.0)
    hint = [a for a in allowed if score[a] >= 0.6 and score[a] == best]
    where = f"{path}.{name}" if path else name
    msg = f"{where}: unknown key"
    if hint:
        msg += " (did you mean " + " or ".join(repr(h) for h in hint) + "?)"
    else:
        msg += " (allowed: " + ", ".join(sorted(allowed)) + ")"
    return msg


def _given(data: dict, dotted: str) -> bool:
    d = data
    for part in dotted.split("."):
        if not isinstance(d, dict) or part not in d:
            return False
        d = d[part]
    return True


def _defaults(spec: dict) -> dict:
    """The defaults of a section (required keys None, sub-tables left out)."""
    return {k: (None if v.default is REQUIRED else copy.deepcopy(v.default)) for k, v in spec.items()
            if isinstance(v, Key)}


def validate(data: dict) -> tuple[dict, list[str]]:
    """Check a parsed scene against SCHEMA; return (normalised scene, problems).

    The normalised scene has every section that was present with defaults filled, the
    sections of ALWAYS_PRESENT and FILLED_WHEN_ABSENT whether present or not, and no other
    (an absent optional section means that physics is off). A REQUIRED key whose ``unless``
    keys are given is None when absent (the loader fills it in).
    """
    problems: list[str] = []
    out: dict = {}

    def walk(spec: dict, d: dict, path: str, dst: dict):
        for name in d:
            if name not in spec:
                problems.append(_unknown(path, name, spec.keys()))
        for name, sub in spec.items():
            where = f"{path}.{name}" if path else name
            if isinstance(sub, dict):
                if name in d:
                    if not isinstance(d[name], dict):
                        problems.append(f"{where}: must be a table [{where}]")
                        continue
                    dst[name] = {}
                    walk(sub, d[name], where, dst[name])
                elif where in ALWAYS_PRESENT:
                    dst[name] = {}
                    walk(sub, {}, where, dst[name])
                elif where in FILLED_WHEN_ABSENT:
                    dst[name] = {**_defaults(sub), **FILLED_WHEN_ABSENT[where]}
                continue
            if name not in d:
                if sub.default is REQUIRED and not any(_given(data, u) for u in sub.unless):
                    problems.append(f"{where}: missing (required: {sub.help})")
                else:
                    dst[name] = None if sub.default is REQUIRED else sub.default
                continue
            v, err = _check_kind(sub, d[name])
            if err is None and sub.check is not None:
                err = sub.check(v)
            if err:
                problems.append(f"{where} = {_fmt(d[name])}: {err} ({sub.help})")
            else:
                dst[name] = v

    if not isinstance(data, dict):
        return {}, ["scene: must be a TOML table"]
    for req, unless in REQUIRED_SECTIONS.items():
        if req not in data and not any(_given(data, u) for u in unless):
            problems.append(f"[{req}]: missing section (required)")
    for key in FILE_KEYS:
        if key in data:  # only through --set: a scene file's are resolved when it is read
            problems.append(f"{key} = {_fmt(data[key])}: a scene file's key, resolved when the file is read "
                            f"({FILE_KEYS[key]}); it cannot be given with --set")
    walk(SCHEMA, {k: v for k, v in data.items() if k not in FILE_KEYS}, "", out)
    return out, problems
