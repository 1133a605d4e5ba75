"""Load a scene: TOML text + ``--set`` overrides -> validated Scene with derived numerics.

Every problem is collected (schema, cross-key rules, numerics) and raised at
once as a SceneError naming the key, its value and what is allowed. Nothing
is written and no Taichi object is built before a scene passes.
"""
from __future__ import annotations

import copy
import math
import os
from dataclasses import dataclass, field

import numpy as np

from ..errors import SceneError
from ..physics.dem import placement
from ..physics.dem.constants import NEIGHBOURS, PAIRS_PER_BEAD, cell_reach
from . import derived as dv
from . import schema
from . import toml_text

MIN_STEPS_PER_COLLISION = 8
F32_MIN_TOLERANCE = 1e-5  # the f32 pressure residual stalls near 1e-6..1e-5 (benchmarks/accuracy.py)
F32_FLOOR_PER_N2 = 2e-8  # ... and grows like n^2 (the operator's condition number): 1.3e-6 at 8^3, 8e-5 at 64^3


def f32_min_tolerance(cells) -> float:
    """The smallest relative pressure residual an f32 solve reliably reaches on a grid of `cells`:
    max(F32_MIN_TOLERANCE, F32_FLOOR_PER_N2 n_max^2), from the measured MGPCG floor (rounding of
    L p at relative eps_f32 times the condition number ~ n^2; benchmarks/RESULTS.md, accuracy
    report: 1.3e-6 at 8^3, 8e-5 at 64^3; a closed 34 x 34 x 54 tank stalled at 3.2e-5)."""
    return max(F32_MIN_TOLERANCE, F32_FLOOR_PER_N2 * max(int(c) for c in cells) ** 2)
IB_MIN_D_OVER_H = 3.0  # below this the 3-cell kernels of opposite markers overlap across the sphere


@dataclass
class Beads:
    """The initial bead set, in SI units, in particle-id order."""
    position: np.ndarray          # (n, 3) m
    velocity: np.ndarray          # (n, 3) m/s
    angular_velocity: np.ndarray  # (n, 3) rad/s
    radius: np.ndarray            # (n,) m

    @property
    def n(self) -> int:
        return int(self.radius.shape[0])


@dataclass
class Scene:
    """A validated scene: ``data`` (normalised tables), ``text`` (TOML as run), ``derived``."""
    name: str
    data: dict
    text: str
    source: str | None
    derived: dict = field(default_factory=dict)
    beads: Beads | None = None
    warnings: list = field(default_factory=list)  # limits passed over with unsafe=True

    def has(self, section: str) -> bool:
        return section in self.data

    @property
    def law_pp(self) -> dv.ContactLaw:
        return self.derived["law_pp"]

    @property
    def law_pw(self) -> dv.ContactLaw:
        return self.derived["law_pw"]


def parse_override(item: str) -> tuple[list[str], object]:
    """'section.key=value' -> (['section', 'key'], value); value in TOML syntax (bare words as strings)."""
    if "=" not in item:
        raise SceneError([f"--set {item!r}: expected KEY=VALUE, e.g. contact.k_n=200"])
    key, raw = item.split("=", 1)
    key, raw = key.strip(), raw.strip()
    if not key or any(not part for part in key.split(".")):
        raise SceneError([f"--set {item!r}: the key {key!r} is not a dotted key path"])
    try:
        value = toml_text.loads(f"v = {raw}")["v"]
    except toml_text.TOMLDecodeError:
        value = raw  # a bare word: take it as a string
    return key.split("."), value


def apply_overrides(data: dict, overrides) -> dict:
    data = copy.deepcopy(data)
    for item in overrides or ():
        path, value = parse_override(item)
        d = data
        for part in path[:-1]:
            nxt = d.setdefault(part, {})
            if not isinstance(nxt, dict):
                raise SceneError([f"--set {item!r}: {part} is a value, not a table"])
            d = nxt
        d[path[-1]] = value
    return data


def load_scene(path: str | None = None, overrides=(), text: str | None = None,
               name: str | None = None, place: bool = True, unsafe: bool = False) -> Scene:
    """Read, override, validate and derive; raises SceneError listing every problem.

    unsafe: the stability limits of the DEM step (t_c/8, dem_steps_per_collision >= 8) become
    warnings in ``scene.warnings`` instead of refusals (``dpib run --unsafe``: for testing the
    run-time guards; the result is not to be trusted)."""
    source = path
    if text is None:
        if path is None:
            raise SceneError(["no scene given"])
        try:
            with open(path, "rb") as fh:
                raw_bytes = fh.read()
            text = raw_bytes.decode("utf-8")
        except FileNotFoundError:
            raise SceneError([f"{path}: no such file"], source) from None
        except (OSError, UnicodeDecodeError) as exc:
            raise SceneError([f"{path}: cannot read the file ({exc})"], source) from None
    try:
        data = toml_text.loads(text)
    except toml_text.TOMLDecodeError as exc:
        raise SceneError([f"{source or 'scene'}: not valid TOML ({exc})"], source) from None
    data = apply_overrides(data, overrides)
    norm, problems = schema.validate(data)
    if not problems:
        problems = _periodic_walls(norm, data)
    if problems:
        raise SceneError(problems, source)
    if name is None:
        name = norm.get("name") or (os.path.splitext(os.path.basename(path))[0] if path else "scene")
    scene = Scene(name=name, data=norm, text=toml_text.dumps(data), source=source)
    problems = _cross_checks(scene, place, unsafe)
    if problems:
        raise SceneError(problems, source)
    return scene


def _periodic_walls(norm: dict, raw: dict) -> list[str]:
    """domain.periodic: the default walls lose the faces of the periodic axes; walls named
    explicitly must not include them."""
    dom = norm["domain"]
    per = dom["periodic"]
    if not per:
        return []
    faces = [f for a in per for f in (a + "-", a + "+")]
    if "walls" not in raw.get("domain", {}):
        dom["walls"] = [f for f in dom["walls"] if f not in faces]
        return []
    both = [f for f in dom["walls"] if f in faces]
    if both:
        return [f"domain.walls = {dom['walls']}: {both} lie on the periodic axes {per} (domain.periodic); "
                "a periodic axis has no faces: leave them out of walls"]
    return []


def _cross_checks(scene: Scene, place: bool, unsafe: bool = False) -> list[str]:
    """Rules between keys, the initial bead set and the time-step numerics."""
    d = scene.data
    problems: list[str] = []
    p, box = d["particles"], d["domain"]["size"]
    ways = [k for k in ("count", "fill_height", "positions", "from", "prepare") if p.get(k) is not None]
    if len(ways) != 1:
        problems.append("particles: give exactly one of count, fill_height, positions, from, prepare "
                        f"(found {', '.join(ways) if ways else 'none'})")
        return problems
    way = ways[0]
    for k in ("velocities", "angular_velocities", "diameters"):
        if p.get(k) is not None and way != "positions":
            problems.append(f"particles.{k}: only allowed with particles.positions")
    if way in ("count", "fill_height") and p.get("diameter") is None:
        problems.append(f"particles.diameter: missing (required with particles.{way})")
    if way == "positions" and p.get("diameter") is None and p.get("diameters") is None:
        problems.append("particles.diameter: missing (give diameter or diameters with positions)")
    if "render" in d and d["render"]["colour_by"] == "voidage" and "fluid" not in d:
        problems.append("render.colour_by = 'voidage': needs a gas ([fluid] section); use velocity_z, speed, "
                        "height or radius")
    if "intruder" in d:
        ways_i = [k for k in ("position", "above_bed") if d["intruder"].get(k) is not None]
        if len(ways_i) != 1:
            problems.append("intruder: give exactly one of position, above_bed "
                            f"(found {', '.join(ways_i) if ways_i else 'none'})")
    if problems:
        return problems

    rng = np.random.default_rng(p["seed"])
    beads = None
    if way == "positions":
        pos = np.asarray(p["positions"], dtype=float)
        n = pos.shape[0]
        diam = np.asarray(p["diameters"], dtype=float) if p.get("diameters") is not None \
            else np.full(n, p["diameter"])
        for k, arr in (("velocities", p.get("velocities")), ("angular_velocities", p.get("angular_velocities")),
                       ("diameters", p.get("diameters"))):
            if arr is not None and len(arr) != n:
                problems.append(f"particles.{k}: has {len(arr)} entries, positions has {n}")
        if problems:
            return problems
        vel = np.asarray(p["velocities"], dtype=float) if p.get("velocities") is not None \
            else np.tile(p["velocity"], (n, 1))
        ang = np.asarray(p["angular_velocities"], dtype=float) if p.get("angular_velocities") is not None \
            else np.zeros((n, 3))
        beads = Beads(pos, vel, ang, 0.5 * diam)
        d_min, d_max, d_mean = float(diam.min()), float(diam.max()), float(diam.mean())
    elif way == "prepare":
        from .. import bedcache
        prep_path = bedcache.resolve(p["prepare"], os.path.dirname(scene.source) if scene.source else None)
        try:
            prep = load_scene(prep_path, place=False)
        except SceneError as exc:
            problems.append(f"particles.prepare = {p['prepare']!r}: the preparation scene {prep_path} is not valid: "
                            + "; ".join(exc.problems))
            return problems
        if "intruder" in prep.data or prep.data["particles"].get("prepare"):
            problems.append(f"particles.prepare = {p['prepare']!r}: a preparation scene has no intruder and "
                            "places its own beads (count, fill_height, positions or from)")
            return problems
        if prep.data["particles"]["density"] != p["density"]:
            problems.append(f"particles.density = {p['density']:g}: differs from the prepared bed's "
                            f"{prep.data['particles']['density']:g} kg/m^3 ({prep_path})")
            return problems
        if list(prep.data["domain"]["size"]) != list(box):
            problems.append(f"domain.size = {box}: differs from the prepared bed's box "
                            f"{prep.data['domain']['size']} ({prep_path})")
            return problems
        if list(prep.data["domain"]["periodic"]) != list(d["domain"]["periodic"]):
            problems.append(f"domain.periodic = {d['domain']['periodic']}: differs from the prepared bed's "
                            f"{prep.data['domain']['periodic']} ({prep_path}); a periodic bed has beads across "
                            "the seams, a walled one is packed against its walls")
            return problems
        bed_file = bedcache.bed_path(prep)
        scene.derived["bed_file"] = bed_file
        if os.path.exists(bed_file):
            beads = read_beads(bed_file)
            diam = 2.0 * beads.radius
            # the distribution's mean (as the preparation scene had it), not the sample's
            d_min, d_max, d_mean = float(diam.min()), float(diam.max()), prep.derived["d_mean"]
        else:  # not prepared yet (`dpib run` prepares it first): numbers from the preparation scene
            pd = prep.derived
            n, d_min, d_max, d_mean = pd["n_beads"], pd["d_min"], pd["d_max"], pd["d_mean"]
    elif way == "from":
        try:
            beads = read_beads(p["from"], base=os.path.dirname(scene.source) if scene.source else None)
        except (OSError, KeyError, ValueError) as exc:
            problems.append(f"particles.from = {p['from']!r}: cannot read beads ({exc})")
            return problems
        diam = 2.0 * beads.radius
        d_min, d_max, d_mean = float(diam.min()), float(diam.max()), float(diam.mean())
    else:
        d_mean, std = p["diameter"], p["diameter_std"]
        if std > 0 and 3.0 * std >= d_mean:
            problems.append(f"particles.diameter_std = {std}: must be below diameter/3 = {d_mean / 3:g} "
                            "(the distribution is truncated at 3 std and must stay positive)")
            return problems
        d_min, d_max = placement.diameter_bounds(d_mean, std)
        n = p["count"] if way == "count" else placement.count_for_height(p["fill_height"], box, d_mean, std)

    # geometry
    small = [f"{'xyz'[i]} = {box[i]:g} m" for i in range(3) if box[i] < d_max]
    if small:
        problems.append(f"domain.size = {box}: smaller than a bead ({', '.join(small)} < "
                        f"the largest diameter {d_max:g} m)")
        return problems
    per = d["domain"]["periodic"]
    if per:
        if "intruder" in d:
            problems.append(f"domain.periodic = {per}: not supported with an [intruder] (the immersed "
                            "boundary and the bead-intruder contact do not wrap); use side walls")
        reach = cell_reach(d_max, d_min)
        short = [f"{a} = {box['xyz'.index(a)]:g} m" for a in per if box["xyz".index(a)] < 3.0 * reach]
        if short:
            problems.append(f"domain.size = {box}: a periodic axis must be at least 3 neighbour cells of "
                            f"{reach:.4g} m (the largest diameter plus the skins) long: {', '.join(short)}")
        if p.get("lattice") == "fcc" and way in ("count", "fill_height"):
            problems.append(f"particles.lattice = \"fcc\": not with domain.periodic = {per} (its margins "
                            "leave less than a site spacing across the seam); use the cubic lattice")
        if "fluid" in d and d["fluid"]["solver"] == "mgpcg":
            odd = [f"{a}: {d['fluid']['cells']['xyz'.index(a)]}" for a in per
                   if d["fluid"]["cells"]["xyz".index(a)] % 2]
            if odd:
                problems.append(f"fluid.cells = {d['fluid']['cells']}: a periodic axis needs an even cell count "
                                f"with solver = \"mgpcg\" (red-black smoothing across the seam): {', '.join(odd)}")
        if problems:
            return problems
    if way in ("count", "fill_height"):
        need = placement.lattice_height(n, box, d_max, d["domain"]["walls"], p["lattice"])
        if need > box[2]:
            problems.append(f"particles.{way}: the box cannot hold the beads: {n} beads on a loose lattice "
                            f"need {need:g} m of height, domain.size z is {box[2]:g} m "
                            "(use a taller box or fewer beads)")
            return problems
        if place:
            diam = placement.sample_diameters(n, d_mean, p["diameter_std"], rng)
            pos = placement.lattice_fill(n, box, diam, rng, d["domain"]["walls"], p["lattice"]) if n \
                else np.zeros((0, 3))
            beads = Beads(pos, np.tile(p["velocity"], (n, 1)), np.zeros((n, 3)), 0.5 * diam)
    if beads is not None and way in ("positions", "from", "prepare"):
        lo = beads.position - beads.radius[:, None]
        hi = beads.position + beads.radius[:, None]
        out = np.nonzero(np.any(beads.position < 0, axis=1) | np.any(beads.position > np.asarray(box), axis=1))[0]
        if out.size:
            i = int(out[0])
            problems.append(f"particles.positions[{i}] = {beads.position[i].tolist()}: outside the box "
                            f"[0, {box}] ({out.size} bead(s) outside)")
        # beads cut by a wall (a bed from a box with other walls, e.g. a periodic one)
        limit = d["contact"]["max_overlap"]
        for face in d["domain"]["walls"]:
            a = "xyz".index(face[0])
            dist = beads.position[:, a] if face[1] == "-" else box[a] - beads.position[:, a]
            frac = (beads.radius - dist) / (2.0 * beads.radius)
            bad = np.nonzero(frac > limit)[0]
            if bad.size:
                k = int(bad[np.argmax(frac[bad])])
                problems.append(f"particles.{way}: {bad.size} bead(s) overlap the wall {face} by more than "
                                f"contact.max_overlap = {limit:g} of a diameter (bead {k} at "
                                f"{beads.position[k].tolist()}: {frac[k]:.3g}); the beads come from a box "
                                "with other walls (a periodic bed?)")
        del lo, hi

    # contact numerics
    c = d["contact"]
    law_pp = dv.contact_law(c)
    law_pw = dv.contact_law(c.get("wall", {}), fallback=c)
    rho = p["density"]
    m_min, m_mean, m_max = (dv.sphere_mass(x, rho) for x in (d_min, d_mean, d_max))
    tc_pp_mean = law_pp.t_c(dv.reduced_mass(m_mean, m_mean))
    tc_pw_mean = law_pw.t_c(m_mean)
    tc_pp_min = law_pp.t_c(dv.reduced_mass(m_min, m_min))
    tc_pw_min = law_pw.t_c(m_min)
    tc_min = min(tc_pp_min, tc_pw_min)
    intr = {}
    if "intruder" in d:
        intr, intr_problems = _intruder_numerics(d, beads, box, law_pp, law_pw, m_min, d_mean,
                                                 p["diameter_std"] if way in ("count", "fill_height") else 0.0,
                                                 None if beads is not None else n)
        problems += intr_problems
        if problems:
            return problems
        no_beads = (beads.n if beads is not None else n) == 0
        # no beads: only the intruder-wall contact sets the step (a sphere settling in a liquid)
        tc_min = intr["t_c_iw"] if no_beads else min(tc_min, intr["t_c_pi_min"], intr["t_c_iw"])
    t = d["time"]
    nsteps = t["dem_steps_per_collision"]
    stability = []
    if nsteps < 1:
        problems.append(f"time.dem_steps_per_collision = {nsteps}: must be >= 1")
    elif nsteps < MIN_STEPS_PER_COLLISION:
        stability.append(f"time.dem_steps_per_collision = {nsteps}: must be >= {MIN_STEPS_PER_COLLISION}; "
                        "fewer steps per collision time mis-integrate the spring-dashpot (restitution and "
                        "contact duration drift) and go unstable")
    if t.get("dem_dt") is not None:
        dt = t["dem_dt"]
        if dt > tc_min / MIN_STEPS_PER_COLLISION:
            stability.append(f"time.dem_dt = {dt:g} s: exceeds t_c/{MIN_STEPS_PER_COLLISION} = "
                            f"{tc_min / MIN_STEPS_PER_COLLISION:g} s for the stiffest pair "
                            f"(t_c = {tc_min:g} s); use a smaller step")
    else:
        dt = tc_min / max(nsteps, 1)
    if unsafe:
        scene.warnings += [f"{w} [passed over: --unsafe]" for w in stability]
    else:
        problems += stability
    if problems:
        return problems

    n_beads = beads.n if beads is not None else n
    end = t["end"]
    o = d["output"]
    series = o["series_interval"] or end / 100.0
    snap = o["snapshot_interval"] or end / 10.0
    ckpt = o["checkpoint_interval"] or snap
    slots = c["slots"]
    real = 8 if t["precision"] == "f64" else 4
    # x v w f t vp wp x_ref (vec3) + radius mass 1/m 1/I (+ f_ext), wall history, slots, list rows
    # (nbr), the pair store (packed lists: partner, owner, inbox position, tangential displacement,
    # sqrt(m_eff); rev, stamp, inbox force + torque), cell and scan scratch
    per_bead = (real * (3 * 8 + 4 + 6 * 3) + 4 * 7 + slots * (4 + 3 * real) + NEIGHBOURS * 4
                + PAIRS_PER_BEAD * (4 * 3 + 4 * real + 4 + 4 + 6 * real) + 4 * 9)
    cells = [max(1, int(box[i] // cell_reach(d_max, d_min))) for i in range(3)]
    n_cells = int(np.prod(cells))
    memory = int(n_beads * per_bead + n_cells * 4 * 3)
    flow = {}
    if "fluid" in d:
        flow, fluid_problems = _fluid_numerics(d, box, d_mean, d_max, dt, end, intr)
        problems += fluid_problems
        if problems:
            return problems
        per_bead += real * 3 * 6  # exchange: u, grad p, drag, pressure force at the bead, f_ext
        memory = int(n_beads * per_bead + n_cells * 4 * 3 + flow["grid_bytes"])
    scene.beads = beads
    bed_file = scene.derived.get("bed_file")
    scene.derived = dict(
        n_beads=n_beads, d_min=d_min, d_mean=d_mean, d_max=d_max,
        m_min=m_min, m_mean=m_mean, m_max=m_max,
        law_pp=law_pp, law_pw=law_pw,
        t_c_pp=tc_pp_mean, t_c_pw=tc_pw_mean, t_c_pp_min=tc_pp_min, t_c_pw_min=tc_pw_min, t_c_min=tc_min,
        dt=dt, steps_per_collision=tc_min / dt,
        eta_n_pp=law_pp.eta_n(m_mean / 2), eta_t_pp=law_pp.eta_t(m_mean / 2),
        eta_n_pw=law_pw.eta_n(m_mean), eta_t_pw=law_pw.eta_t(m_mean),
        series_steps=max(1, int(round(series / dt))), snapshot_steps=max(1, int(round(snap / dt))),
        checkpoint_steps=max(1, int(round(ckpt / dt))), end_steps=int(math.ceil(end / dt - 1e-9)),
        memory_bytes=memory, cells=cells, **flow, **intr,
    )
    if bed_file:
        scene.derived["bed_file"] = bed_file
    if intr:
        scene.derived["memory_bytes"] += n_beads * (4 + 9 * real)  # bead-intruder history, reaction buffer
    return []


def _intruder_numerics(d: dict, beads, box, law_pp, law_pw, m_min: float, d_mean: float, std: float,
                       n_unplaced):
    """The intruder's start position (from above_bed and the bed surface when asked), checks
    that it is inside the box and free of beads, and its collision times: bead-intruder with
    m_eff = m_b m_I/(m_b + m_I) (the bead law), intruder-wall with m_eff = m_I (the wall law)."""
    from ..analysis.kinematics import bed_surface_from_particles
    i = d["intruder"]
    problems = []
    D = i["diameter"]
    R = 0.5 * D
    m_I = dv.sphere_mass(D, i["density"])
    out = dict(intruder_mass=m_I, intruder_inertia=0.4 * m_I * R * R)
    if i.get("above_bed") is not None:
        if beads is not None:
            surface = bed_surface_from_particles(beads.position, beads.radius)
        else:  # not placed (a resume or a dry check): the fill height at the lattice solid fraction
            v_mean = math.pi / 6.0 * (d_mean ** 3 + 3.0 * d_mean * std ** 2)
            surface = n_unplaced * v_mean / (placement.PHI_FILL * box[0] * box[1])
        z_c = surface + R
        if beads is not None and beads.n:
            # lowest centre height clear of every bead under the footprint (beads stick out of
            # the half-bulk surface): z_i + sqrt((R + r_i)^2 - rho_i^2) for rho_i < R + r_i
            rho2 = (beads.position[:, 0] - 0.5 * box[0]) ** 2 + (beads.position[:, 1] - 0.5 * box[1]) ** 2
            reach2 = (R + beads.radius) ** 2
            under = rho2 < reach2
            if under.any():
                z_c = max(z_c, float(np.max(beads.position[under, 2] + np.sqrt(reach2[under] - rho2[under]))))
        pos = [0.5 * box[0], 0.5 * box[1], z_c + i["above_bed"]]
        out["bed_surface"] = float(surface)
        where = f"intruder.above_bed = {i['above_bed']:g}"
    else:
        pos = list(i["position"])
        where = f"intruder.position = {pos}"
    out["intruder_position"] = [float(x) for x in pos]
    outside = [f"{'xyz'[k]}" for k in range(3) if pos[k] - R < 0.0 or pos[k] + R > box[k]]
    if outside:
        problems.append(f"{where}: the intruder (centre {[round(x, 6) for x in pos]} m, radius {R:g} m) "
                        f"is not inside the box {box} along {', '.join(outside)}; start it inside")
    elif beads is not None and beads.n:
        dist = np.linalg.norm(beads.position - np.asarray(pos), axis=1)
        over = beads.radius + R - dist
        bad = np.nonzero(over > 0.0)[0]
        if bad.size:
            problems.append(f"{where}: the intruder overlaps {bad.size} bead(s) at the start (deepest "
                            f"{over.max():.3g} m, bead {int(bad[np.argmax(over[bad])])}); start it higher "
                            "(intruder.above_bed places it above the bed surface)")
    out["t_c_pi_min"] = law_pp.t_c(dv.reduced_mass(m_min, m_I))
    out["t_c_iw"] = law_pw.t_c(m_I)
    return out, problems


def _fluid_numerics(d: dict, box, d_mean: float, d_max: float, dt: float, end: float, intr=None):
    """Flow step and grid checks: dt_f from the CFL and viscous limits and time.flow_dt_max,
    holding an integer n_sub of DEM steps; cells at least 3 mean diameters (Deen et al. 2007).

    With an intruder the CFL speed is the larger of the inflow bound U/eps_min and the
    intruder's bound: |V0| + sqrt(2 |g| L_z) when free (the speed after falling the box
    height), |V0| when prescribed, 0 when fixed; and the intruder must span at least
    IB_MIN_D_OVER_H cells (h = (hx hy hz)^(1/3))."""
    from types import SimpleNamespace

    from ..physics.fluid.flow import flow_dt
    f = d["fluid"]
    problems = []
    f32 = d["time"]["precision"] == "f32"
    tol32 = f32_min_tolerance(f["cells"])
    if f["tolerance"] is None:
        f["tolerance"] = tol32 if f32 else 1e-8
    elif f32 and f["tolerance"] < tol32:
        problems.append(f"fluid.tolerance = {f['tolerance']:g}: below what the pressure solve reaches in f32 "
                        f"(time.precision = \"f32\"; the residual stalls near max(1e-5, 2e-8 n^2) for "
                        f"{max(f['cells'])} cells along the longest axis); use at least {tol32:.2g}, or f64")
    cells = f["cells"]
    h = [box[i] / cells[i] for i in range(3)]
    if min(h) < 3.0 * d_mean * (1.0 - 1e-12):  # 1e-12: the rounding of L/n, not a physical slack
        problems.append(f"fluid.cells = {cells}: cells of {min(h):.4g} m are smaller than 3 bead diameters "
                        f"({3 * d_mean:.4g} m); the unresolved drag closures need cells >= 3 d (use at most "
                        f"{[max(1, int(box[i] // (3 * d_mean))) for i in range(3)]} cells)")
    ramp = f["inflow_velocity"]
    u_in = abs(ramp) if isinstance(ramp, float) else max(abs(b) for _, b in ramp)
    if isinstance(ramp, list) and ramp and ramp[0][0] < 0:
        problems.append(f"fluid.inflow_velocity = {ramp}: ramp times must be >= 0")
    u_max = u_in / f["eps_min"]
    extra = {}
    if intr:
        i = d["intruder"]
        v0 = float(np.linalg.norm(i["velocity"]))
        g = float(np.linalg.norm(d["domain"]["gravity"]))
        u_int = {"free": v0 + math.sqrt(2.0 * g * box[2]), "prescribed": v0, "fixed": 0.0}[i["mode"]]
        if i["mode"] == "free" and g > 0.0:
            # in a fluid it cannot pass its terminal speed (Schiller-Naumann) unless it starts
            # faster: bound max(v0, 1.2 v_t), v_t for the density difference (rising or sinking)
            from ..coupling.drag_laws import terminal_velocity
            d_rho = abs(i["density"] - f["density"])
            v_t = terminal_velocity(i["diameter"], f["density"] + d_rho, f["density"], f["viscosity"], g) \
                if d_rho > 0.0 else 0.0
            u_int = min(u_int, max(v0, 1.2 * v_t))
        u_max = max(u_max, u_int)
        h_eff = (h[0] * h[1] * h[2]) ** (1.0 / 3.0)
        ratio = i["diameter"] / h_eff
        from ..coupling.ib import marker_count
        extra = dict(intruder_d_over_h=ratio, n_markers=marker_count(i["diameter"], h_eff), flow_u_intruder=u_int)
        if ratio < IB_MIN_D_OVER_H * (1.0 - 1e-12):
            problems.append(f"intruder.diameter = {i['diameter']:g}: spans {ratio:.3g} gas cells (h = {h_eff:.4g} m); "
                            f"the immersed boundary needs D/h >= {IB_MIN_D_OVER_H:g} (the paper uses 5; "
                            "use more fluid.cells or a larger intruder)")
        if i["retraction"] >= 0.5 * ratio:
            problems.append(f"intruder.retraction = {i['retraction']:g}: must be below D/(2h) = {0.5 * ratio:.3g} cells")
    lim = flow_dt(SimpleNamespace(h=h), u_max, f["density"], f["viscosity"])
    dt_f_max = min(lim["dt"], d["time"]["flow_dt_max"] or 1e-4)
    if intr:
        extra["flow_cfl_intruder"] = 0.5 * min(h)  # |V| dt_f must stay below this (run-time guard)
    n_sub = max(1, int(math.floor(dt_f_max / dt + 1e-9)))
    nx, ny, nz = cells
    n_faces = (nx + 1) * ny * nz + nx * (ny + 1) * nz + nx * ny * (nz + 1)
    real = 8 if d["time"]["precision"] == "f64" else 4
    grid_bytes = real * (4 * nx * ny * nz + 6 * n_faces) * 2  # grid + solver work fields (estimate)
    return dict(flow_dt=n_sub * dt, n_sub=n_sub, flow_dt_cfl=lim["dt_cfl"], flow_dt_visc=lim["dt_visc"],
                flow_u_max=u_max, flow_h=h, grid_bytes=grid_bytes, **extra), problems


def read_beads(path: str, base: str | None = None) -> Beads:
    """The latest snapshot of a run or bed file (HDF5), in particle-id order."""
    import h5py
    if base and not os.path.isabs(path) and not os.path.exists(path):
        path = os.path.join(base, path)
    with h5py.File(path, "r") as f:
        snaps = f["snapshots"]
        if not len(snaps):
            raise ValueError(f"{path} has no snapshots")
        last = sorted(snaps.keys())[-1]
        g = snaps[last]["particles"]
        return Beads(np.asarray(g["position"]), np.asarray(g["velocity"]),
                     np.asarray(g["angular_velocity"]), np.asarray(g["radius"]))


# throughput measured on a 2-core machine like CI's (benchmarks/RESULTS.md, "DEM throughput",
# 2026-12-13), the basis of `dpib check`'s run-time estimate: DEM only (dem_throughput.py, 32768
# beads: 8.5e6 particle-steps/s at e863534); a coupled step with gas (and intruder), the crater
# (scenes/crater.toml, 47,296 beads, 18.2-18.7 ms a step at 00f8445: 2.6e6)
MEASURED_THROUGHPUT = 8.5e6
MEASURED_COUPLED_THROUGHPUT = 2.6e6


def _hours(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


def describe(scene: Scene) -> str:
    """The derived quantities, one per line, as `dpib check` prints them."""
    dd = scene.derived
    lpp, lpw = dd["law_pp"], dd["law_pw"]
    coupled = scene.has("fluid")
    rate = MEASURED_COUPLED_THROUGHPUT if coupled else MEASURED_THROUGHPUT
    lines = [
        f"scene            {scene.name}",
        f"beads            {dd['n_beads']}  (d = {dd['d_mean']:.4g} m, range {dd['d_min']:.4g} .. {dd['d_max']:.4g} m)",
        f"bead mass        {dd['m_mean']:.4g} kg (mean)",
        f"bead-bead        k_n = {lpp.k_n:.4g} N/m  k_t = {lpp.k_t:.4g} N/m  e_n = {lpp.e_n:g}  e_t = {lpp.e_t:g}  mu = {lpp.friction:g}",
        f"                 eta_n = {dd['eta_n_pp']:.4g} kg/s  eta_t = {dd['eta_t_pp']:.4g} kg/s  t_c = {dd['t_c_pp']:.4g} s (mean pair), {dd['t_c_pp_min']:.4g} s (smallest pair)",
        f"bead-wall        k_n = {lpw.k_n:.4g} N/m  k_t = {lpw.k_t:.4g} N/m  e_n = {lpw.e_n:g}  e_t = {lpw.e_t:g}  mu = {lpw.friction:g}",
        f"                 eta_n = {dd['eta_n_pw']:.4g} kg/s  eta_t = {dd['eta_t_pw']:.4g} kg/s  t_c = {dd['t_c_pw']:.4g} s (mean bead), {dd['t_c_pw_min']:.4g} s (smallest)",
        f"DEM step         dt = {dd['dt']:.4g} s = t_c,min / {dd['steps_per_collision']:.4g}",
        f"steps            {dd['end_steps']} to t = {scene.data['time']['end']:g} s",
        f"box              {' x '.join(f'{x:g}' for x in scene.data['domain']['size'])} m; walls "
        f"{', '.join(scene.data['domain']['walls']) or 'none'}"
        + (f"; periodic {', '.join(scene.data['domain']['periodic'])}" if scene.data["domain"]["periodic"] else ""),
        f"neighbour cells  {dd['cells'][0]} x {dd['cells'][1]} x {dd['cells'][2]}",
        f"memory estimate  {dd['memory_bytes'] / 2**20:.3g} MiB ({dd['memory_bytes']} bytes)",
        f"run-time est.    {_hours(dd['n_beads'] * dd['end_steps'] / rate):s} of stepping on 2 CPU cores at the "
        f"measured {rate:.2g} particle-steps/s of {'a coupled crater step' if coupled else 'the DEM alone'} "
        "(benchmarks/RESULTS.md; rendering adds to it; GPU throughput not measured yet)",
    ]
    if scene.has("intruder"):
        i = scene.data["intruder"]
        lines.insert(-3, f"intruder         D = {i['diameter']:g} m  m = {dd['intruder_mass']:.4g} kg  mode {i['mode']}  "
                         f"start {[round(x, 6) for x in dd['intruder_position']]} m  v0 = {i['velocity']} m/s"
                         + (f"  (bed surface {dd['bed_surface']:.5g} m)" if "bed_surface" in dd else ""))
        lines.insert(-3, f"                 t_c = {dd['t_c_pi_min']:.4g} s (bead-intruder, smallest bead), "
                         f"{dd['t_c_iw']:.4g} s (intruder-wall)")
    if scene.has("fluid"):
        fl = scene.data["fluid"]
        lines += [
            f"gas              rho = {fl['density']:g} kg/m^3  mu = {fl['viscosity']:g} Pa s  cells {fl['cells']} "
            f"(h = {', '.join(f'{x:.4g}' for x in dd['flow_h'])} m)",
            f"flow step        dt_f = {dd['flow_dt']:.4g} s = {dd['n_sub']} DEM steps (CFL limit {dd['flow_dt_cfl']:.4g} s at "
            f"u_max = {dd['flow_u_max']:.4g} m/s, viscous limit {dd['flow_dt_visc']:.4g} s)",
            f"pressure solve   {fl['solver']}, relative residual {fl['tolerance']:g}, at most {fl['max_iterations']} iterations",
        ]
        slow = [f"{a}: {fl['cells']['xyz'.index(a)]}" for a in scene.data["domain"]["periodic"]
                if fl["cells"]["xyz".index(a)] % 4 and fl["cells"]["xyz".index(a)] > 2]
        if slow and fl["solver"] == "mgpcg":
            lines.append(f"                 note: the multigrid does not coarsen a periodic axis whose cell count is not "
                         f"a multiple of 4 ({', '.join(slow)}): more iterations; 4 * 2^k cells solve fastest")
        if scene.has("intruder"):
            i = scene.data["intruder"]
            lines.append(f"immersed bound.  D/h = {dd['intruder_d_over_h']:.3g}, {dd['n_markers']} markers, "
                         f"{i['forcing_iterations']} forcing passes, retraction {i['retraction']:g} h")
    lines += [
        f"physics          DEM" + (" + gas" if scene.has("fluid") else "") + (" + intruder" if scene.has("intruder") else "")
        + (" + renderer" if scene.has("render") else ""),
    ]
    return "\n".join(lines)


def derived_attrs(scene: Scene) -> dict:
    """Derived quantities as flat HDF5-friendly attributes (SI units)."""
    out = {}
    for k, v in scene.derived.items():
        if isinstance(v, dv.ContactLaw):
            for f in ("k_n", "k_t", "e_n", "e_t", "friction"):
                out[f"{k}.{f}"] = getattr(v, f)
        elif isinstance(v, (int, float, np.integer, np.floating)):
            out[k] = v
        elif isinstance(v, list):
            out[k] = np.asarray(v)
    return out
