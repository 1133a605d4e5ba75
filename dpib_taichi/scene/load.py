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
from ..physics.dem.constants import LIST_MARGIN, cell_reach
from . import beads as bead_sources
from . import numerics, rules, schema, toml_text
from .beads import read_beads
from .files import apply_overrides, parse_override  # noqa: F401  (part of the interface)
from .files import parse, read_text, resolve_extends
from .numerics import F32_MIN_TOLERANCE, IB_MIN_D_OVER_H, MIN_STEPS_PER_COLLISION, f32_min_tolerance  # noqa: F401
from .report import MEASURED_COUPLED_THROUGHPUT, MEASURED_THROUGHPUT, derived_attrs, describe  # noqa: F401
from .report import memory_bytes
from .types import Beads, Scene

__all__ = ["Beads", "Scene", "apply_overrides", "derived_attrs", "describe", "load_scene", "parse_override",
           "read_beads"]


def load_scene(path: str | None = None, overrides=(), text: str | None = None,
               name: str | None = None, place: bool = True, unsafe: bool = False) -> Scene:
    """Read, override, validate and derive; raises SceneError listing every problem.

    text: the scene's TOML instead of reading ``path`` (``path`` still places its relative
    paths: extends, particles.prepare, particles.from).
    unsafe: the stability limits of the DEM step (t_c/8, dem_steps_per_collision >= 8) become
    warnings in ``scene.warnings`` instead of refusals (``dpib run --unsafe``: for testing the
    run-time guards; the result is not to be trusted)."""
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
    problems, inherited = _derive(scene, place, unsafe)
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


def _derive(scene: Scene, place: bool, unsafe: bool) -> tuple[list[str], dict]:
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

    cells = [max(1, int(box[i] // cell_reach(d_max, d_min))) for i in range(3)]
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
