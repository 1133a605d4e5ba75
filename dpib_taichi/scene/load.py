"""Load a scene: TOML text + ``--set`` overrides -> validated Scene with derived numerics.

The public entry point of the scene package: :func:`load_scene`, and from here also
:class:`Scene`, :class:`Beads`, :func:`describe`, :func:`derived_attrs`, :func:`read_beads`.
Every problem is collected (schema, cross-section rules, numerics) and raised at once as a
SceneError naming the key, its value and what is allowed. Nothing is written and no Taichi
object is built before a scene passes.

The stages, each in its own module: reading the file and its extends chain and applying
the overrides (``files``), the schema (``schema``), the rules between sections
(``rules``), where the beads come from (``beads``), the derived numerics (``numerics``),
and what ``dpib check`` and the run file report (``report``).
"""
from __future__ import annotations

import math
import os

from ..errors import SceneError
from ..physics.dem.constants import LIST_MARGIN, PAIRS_PER_BEAD, cell_reach
from . import beads as bead_sources
from . import numerics, rules, schema, toml_text
from .beads import read_beads
from .files import apply_overrides, parse_override  # noqa: F401  (part of the interface)
from .files import parse, read_text, resolve_extends
from .numerics import F32_MIN_TOLERANCE, IB_MIN_D_OVER_H, MIN_STEPS_PER_COLLISION, f32_min_tolerance  # noqa: F401
from .report import MEASURED_COUPLED_THROUGHPUT, MEASURED_THROUGHPUT, derived_attrs, describe  # noqa: F401
from .report import memory_bytes, memory_parts
from .types import Beads, Scene

DENSEST = math.pi / math.sqrt(18.0)  # the densest packing of equal spheres (Kepler, Hales)
MAX_BEADS = (2 ** 31 - 1) // PAIRS_PER_BEAD  # the pair store's 32-bit indices

__all__ = ["Beads", "Scene", "apply_overrides", "derived_attrs", "describe", "load_scene", "parse_override",
           "read_beads"]


def load_scene(path: str | None = None, overrides=(), text: str | None = None,
               name: str | None = None, place: bool = True, unsafe: bool = False,
               limits: bool = True) -> Scene:
    """Read, override, validate and derive; raises SceneError listing every problem.

    text: the scene's TOML instead of reading ``path`` (``path`` still places its relative
    paths: extends, particles.prepare, particles.from).
    unsafe: the stability limits of the DEM step (t_c/8, dem_steps_per_collision >= 8) become
    warnings in ``scene.warnings`` instead of refusals (``dpib run --unsafe``: for testing the
    run-time guards; the result is not to be trusted).
    limits: the memory estimate must fit this machine's memory (:mod:`dpib_taichi.machine`);
    False where the scene runs elsewhere (a sweep on a Dask cluster). The bead count must fit
    the box and the DEM's 32-bit indices either way; both are checked before any bead is placed."""
    source = path
    if text is None:
        if path is None:
            raise SceneError(["no scene given"])
        text = read_text(path)
    data = resolve_extends(parse(text, source), path)
    data = apply_overrides(data, overrides)
    norm, problems = schema.validate(data)
    if not problems:
        problems = rules.periodic_walls(norm, data)
    if problems:
        raise SceneError(problems, source)
    if name is None:
        name = norm.get("name") or (os.path.splitext(os.path.basename(path))[0] if path else "scene")
    scene = Scene(name=name, data=norm, text="", source=source)
    problems, inherited = _derive(scene, place, unsafe, limits)
    if problems:
        raise SceneError(problems, source)
    for dotted, value in inherited.items():  # the scene as run names what it took from the bed
        section, key = dotted.split(".")
        data.setdefault(section, {})[key] = value
    scene.text = toml_text.dumps(data)
    return scene


def _load_prepared(path: str) -> Scene:
    return load_scene(path, place=False)


def _no_bead_size(box) -> float:
    """With no beads and no diameter: the size that sets the (empty) neighbour grid, 4 cells
    along the box's shortest side (at least 3 along every axis, as a periodic one needs)."""
    return min(box) / (4.0 * (1.0 + LIST_MARGIN))


def _neighbour_cells(box, d_min: float | None, d_max: float | None) -> list:
    """The DEM's binning cells along x, y, z: the box over the cell reach (at least 1)."""
    if d_max is None:
        d_min = d_max = _no_bead_size(box)
    return [max(1, int(box[i] // cell_reach(d_max, d_min))) for i in range(3)]


def _size_problems(d: dict, way: str, src, limits: bool) -> list[str]:
    """Sizes this scene cannot have, from its bead count before any bead is placed: more beads
    than the box holds at the densest packing of spheres of the smallest diameter (pi/sqrt(18)
    = 0.7405 of its volume), than the DEM's 32-bit pair store indexes (MAX_BEADS), and (with
    limits) a memory estimate above this machine's memory."""
    n = src.beads.n if src.beads is not None else src.n
    keys = {"count": "particles.count", "fill_height": "particles.fill_height", "positions": "particles.positions",
            "from": "particles.from", "prepare": "particles.prepare"}.get(way, f"particles.{way}")
    box = d["domain"]["size"]
    if n and src.d_min:
        v_box = box[0] * box[1] * box[2]
        v_beads = n * math.pi / 6.0 * src.d_min ** 3
        if v_beads > DENSEST * v_box:
            return [f"{keys}: the box cannot hold the beads: {n} beads of at least {src.d_min:g} m are "
                    f"{v_beads:.4g} m^3 of spheres, more than the densest packing fits in domain.size's "
                    f"{v_box:.4g} m^3 ({DENSEST:.4f} of it); use fewer beads or a larger domain.size"]
    problems = []
    from ..machine import memory_limit
    lim = memory_limit() if limits else None
    if lim is not None:
        parts = memory_parts(d, n, _neighbour_cells(box, src.d_min, src.d_max))
        need = sum(parts.values())
        if need > lim[0]:
            fix = [f"fewer beads ({keys})"] + (["fewer fluid.cells"] if "fluid" in d else []) \
                + ([f"a lower contact.slots ({d['contact']['slots']} now)"] if d["contact"]["slots"] > 8 else []) \
                + ({"f64": ['time.precision = "mixed" (f32 bead velocities, forces and histories)',
                            'time.precision = "f32" (half the bytes of every real)'],
                    "mixed": ['time.precision = "f32" (half the bytes of every real)']}.get(d["time"]["precision"], []))
            problems.append(f"{keys}: {n} beads need about {need / 2**30:.4g} GiB of memory ("
                            + ", ".join(f"{k} {v / 2**30:.4g} GiB" for k, v in parts.items())
                            + f"), more than {lim[1]} ({lim[0] / 2**30:.4g} GiB); use {', '.join(fix)}, or a "
                            "machine with more memory")
    if n > MAX_BEADS:
        problems.append(f"{keys}: {n} beads; the DEM indexes its pair store ({PAIRS_PER_BEAD} pairs a bead) with "
                        f"32-bit integers: at most {MAX_BEADS} beads")
    return problems


def _derive(scene: Scene, place: bool, unsafe: bool, limits: bool = True) -> tuple[list[str], dict]:
    """Rules between sections, the initial bead set and the numerics, in order; stops at the
    first stage with problems (beads outside the box or cut by a wall are reported with the
    next stage's). Returns (problems, values taken from a bed).

    Without beads and a diameter, d_min = d_mean = d_max = _no_bead_size (the DEM still bins
    its empty grid) and the masses are 0; without a contact law there are no collision times
    (t_c_min = inf) and no dashpots."""
    d = scene.data
    way, problems = rules.placement(d)
    if problems:
        return problems, {}
    src, problems = bead_sources.source(scene, way, _load_prepared)
    if problems:
        return problems, {}
    problems = rules.geometry(d, way, src.d_min, src.d_max)
    if problems:
        return problems, {}
    problems = _size_problems(d, way, src, limits)  # before any bead is placed or field allocated
    if problems:
        return problems, {}
    problems = bead_sources.place(d, way, src, place)
    if problems:
        return problems, {}
    problems = bead_sources.wall_problems(d, way, src.beads)  # reported with the numerics' problems
    n_beads = src.beads.n if src.beads is not None else src.n
    need = rules.contact_needed(d, n_beads)
    if need:
        return problems + need, {}
    box = d["domain"]["size"]
    contact = d["contact"]["k_n"] is not None
    sized = src.d_mean is not None
    d_min, d_mean, d_max = (src.d_min, src.d_mean, src.d_max) if sized else (_no_bead_size(box),) * 3

    law_pp, law_pw = numerics.contact_laws(d)
    bead = numerics.bead_numerics(law_pp, law_pw, d["particles"]["density"], d_min, d_mean, d_max,
                                  contact and sized)
    if not sized:
        bead.update(m_min=0.0, m_mean=0.0, m_max=0.0)
    times = [bead[k] for k in ("t_c_pp_min", "t_c_pw_min") if k in bead]
    intr = {}
    if "intruder" in d:
        intr, intr_problems = numerics.intruder_numerics(
            d, src.beads, box, law_pp, law_pw, bead["m_min"] if sized else None, src.d_mean, src.std,
            None if src.beads is not None else src.n, contact)
        problems += intr_problems
        if problems:
            return problems, {}
        # no beads: only the intruder-wall contact sets the step (a sphere settling in a liquid)
        times = [intr[k] for k in ("t_c_pi_min", "t_c_iw") if k in intr] + times if n_beads \
            else [intr[k] for k in ("t_c_iw",) if k in intr]
    tc_min = min(times) if times else math.inf
    fluid_d = d_mean if sized else None  # the bead size the gas cells must exceed
    flow = None
    if "fluid" in d and math.isinf(tc_min) and d["time"]["dem_dt"] is None:  # the flow step sets dt
        flow, fluid_problems = numerics.fluid_numerics(d, box, fluid_d, intr)
        problems += fluid_problems
        if problems:
            return problems, {}
    dt, step_problems = numerics.time_step(d, tc_min, flow["flow_dt_max"] if flow else None, unsafe,
                                           scene.warnings)
    problems += step_problems
    if problems:
        return problems, {}
    if "fluid" in d and flow is None:
        flow, problems = numerics.fluid_numerics(d, box, fluid_d, intr)
        if problems:
            return problems, {}
    flow = numerics.flow_substeps(flow, dt) if flow is not None else {}

    cells = _neighbour_cells(box, d_min, d_max)
    memory = memory_bytes(d, n_beads, cells, flow.get("n_markers"))
    scene.beads = src.beads
    derived = dict(n_beads=n_beads, d_min=d_min, d_mean=d_mean, d_max=d_max,
                   m_min=bead["m_min"], m_mean=bead["m_mean"], m_max=bead["m_max"],
                   law_pp=law_pp, law_pw=law_pw)
    if "t_c_pp" in bead:
        derived.update(t_c_pp=bead["t_c_pp"], t_c_pw=bead["t_c_pw"], t_c_pp_min=bead["t_c_pp_min"],
                       t_c_pw_min=bead["t_c_pw_min"])
    derived.update(t_c_min=tc_min, dt=dt, steps_per_collision=tc_min / dt)
    if "t_c_pp" in bead:
        derived.update(numerics.dashpots(law_pp, law_pw, bead["m_mean"]))
    derived.update(numerics.output_steps(d, dt), memory_bytes=memory, cells=cells, **flow, **intr)
    if src.bed_file:
        derived["bed_file"] = src.bed_file
    scene.derived = derived
    return [], src.inherited
