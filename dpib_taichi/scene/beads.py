"""Where a scene's beads come from: a count or a fill height placed on a lattice, explicit
positions, the latest snapshot of a bed or run file (``particles.from``), or a prepared bed
(``particles.prepare``, cached by :mod:`dpib_taichi.bedcache`).

:func:`source` finds the count and the diameter range (and the beads themselves where they
are read, not placed), :func:`place` puts count/fill_height beads on the lattice once the
box has been checked against them, and :func:`wall_problems` checks beads that were read
against this scene's box and walls. A prepared-bed or bed-file scene that leaves out
``particles.density`` or ``domain.size`` takes the bed's (``BeadSource.inherited``).
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from ..errors import SceneError
from ..physics.dem import placement
from . import toml_text
from .types import Beads


@dataclass
class BeadSource:
    """The bead set of a scene before the numerics: its count and diameter range (None with no
    beads and no diameter), the std of a placed distribution (0 otherwise), the beads when
    read or placed, the prepared bed's file, and the values taken from the bed."""
    n: int
    d_min: float | None
    d_mean: float | None
    d_max: float | None
    std: float = 0.0
    beads: Beads | None = None
    bed_file: str | None = None
    inherited: dict = field(default_factory=dict)  # {"particles.density": v, "domain.size": v}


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
        if snaps.get(last) is None:  # an external link to a snapshot file that is not there
            link = snaps.get(last, getlink=True)
            raise ValueError(f"{path}: its snapshot {last} is in {getattr(link, 'filename', '?')}, which is "
                             "missing (a run is its folder: copy run.h5 with its snapshots/)")
        g = snaps[last]["particles"]
        return Beads(np.asarray(g["position"]), np.asarray(g["velocity"]),
                     np.asarray(g["angular_velocity"]), np.asarray(g["radius"]))


def _stored_scene(path: str, base: str | None) -> dict | None:
    """The scene stored in a run or bed file (root attribute ``scene``, TOML), or None."""
    import h5py
    if base and not os.path.isabs(path) and not os.path.exists(path):
        path = os.path.join(base, path)
    try:
        with h5py.File(path, "r") as f:
            text = f.attrs.get("scene")
        return toml_text.loads(str(text)) if text is not None else None
    except (OSError, toml_text.TOMLDecodeError):
        return None


def _stats(diam: np.ndarray) -> tuple[float, float, float]:
    return float(diam.min()), float(diam.max()), float(diam.mean())


def source(scene, way: str, load_prepared) -> tuple[BeadSource | None, list[str]]:
    """The count and diameter range of the beads of ``way`` (rules.placement), and the beads
    where they are given or read. load_prepared(path) loads a preparation scene without
    placing its beads (load_scene(path, place=False)). Fills in the density and the box a
    prepared-bed or bed-file scene leaves out (in scene.data and BeadSource.inherited)."""
    d = scene.data
    p = d["particles"]
    base = os.path.dirname(scene.source) if scene.source else None
    if way == "positions":
        return _positions(p)
    if way == "prepare":
        return _prepared(scene, p, base, load_prepared)
    if way == "from":
        try:
            beads = read_beads(p["from"], base=base)
        except (OSError, KeyError, ValueError) as exc:
            return None, [f"particles.from = {p['from']!r}: cannot read beads ({exc})"]
        src = BeadSource(beads.n, *_stats_ordered(2.0 * beads.radius), beads=beads)
        problems = _inherit_from_file(d, src, p["from"], base)
        return src, problems
    # count or fill_height: placed on a lattice later (place)
    d_mean, std = p["diameter"], p["diameter_std"]
    if d_mean is None:  # count = 0 without a diameter: no beads, no sizes
        return BeadSource(0, None, None, None), []
    if std > 0 and 3.0 * std >= d_mean:
        return None, [f"particles.diameter_std = {std}: must be below diameter/3 = {d_mean / 3:g} "
                      "(the distribution is truncated at 3 std and must stay positive)"]
    d_min, d_max = placement.diameter_bounds(d_mean, std)
    n = p["count"] if way == "count" else placement.count_for_height(p["fill_height"], d["domain"]["size"], d_mean, std)
    return BeadSource(n, d_min, d_mean, d_max, std=std), []


def _stats_ordered(diam: np.ndarray) -> tuple[float, float, float]:
    """(d_min, d_mean, d_max) of a sample."""
    lo, hi, mean = _stats(diam)
    return lo, mean, hi


def _positions(p: dict) -> tuple[BeadSource | None, list[str]]:
    pos = np.asarray(p["positions"], dtype=float)
    n = pos.shape[0]
    diam = np.asarray(p["diameters"], dtype=float) if p.get("diameters") is not None \
        else np.full(n, p["diameter"])
    problems = []
    for k, arr in (("velocities", p.get("velocities")), ("angular_velocities", p.get("angular_velocities")),
                   ("diameters", p.get("diameters"))):
        if arr is not None and len(arr) != n:
            problems.append(f"particles.{k}: has {len(arr)} entries, positions has {n}")
    if problems:
        return None, problems
    vel = np.asarray(p["velocities"], dtype=float) if p.get("velocities") is not None \
        else np.tile(p["velocity"], (n, 1))
    ang = np.asarray(p["angular_velocities"], dtype=float) if p.get("angular_velocities") is not None \
        else np.zeros((n, 3))
    beads = Beads(pos, vel, ang, 0.5 * diam)
    return BeadSource(n, *_stats_ordered(diam), beads=beads), []


def _prepared(scene, p: dict, base: str | None, load_prepared) -> tuple[BeadSource | None, list[str]]:
    """particles.prepare: the preparation scene's bed (read when it is in the cache, else its
    numbers from the preparation scene: `dpib run` prepares it first)."""
    from .. import bedcache
    d = scene.data
    box = d["domain"]["size"]
    prep_path = bedcache.resolve(p["prepare"], base)
    try:
        prep = load_prepared(prep_path)
    except SceneError as exc:
        return None, [f"particles.prepare = {p['prepare']!r}: the preparation scene {prep_path} is not valid: "
                      + "; ".join(exc.problems)]
    if "intruder" in prep.data or prep.data["particles"].get("prepare"):
        return None, [f"particles.prepare = {p['prepare']!r}: a preparation scene has no intruder and "
                      "places its own beads (count, fill_height, positions or from)"]
    inherited = {}
    bed_density = prep.data["particles"]["density"]
    if p["density"] is None:
        p["density"] = inherited["particles.density"] = bed_density
    elif bed_density != p["density"]:
        return None, [f"particles.density = {p['density']:g}: differs from the prepared bed's "
                      f"{bed_density:g} kg/m^3 ({prep_path}); leave it out to take the bed's"]
    bed_box = list(prep.data["domain"]["size"])
    if box is None:
        d["domain"]["size"] = inherited["domain.size"] = bed_box
    elif list(box) != bed_box:
        return None, [f"domain.size = {box}: differs from the prepared bed's box "
                      f"{prep.data['domain']['size']} ({prep_path}); leave it out to take the bed's"]
    if list(prep.data["domain"]["periodic"]) != list(d["domain"]["periodic"]):
        return None, [f"domain.periodic = {d['domain']['periodic']}: differs from the prepared bed's "
                      f"{prep.data['domain']['periodic']} ({prep_path}); a periodic bed has beads across "
                      "the seams, a walled one is packed against its walls"]
    bed_file = bedcache.bed_path(prep)
    if os.path.exists(bed_file):
        beads = read_beads(bed_file)
        diam = 2.0 * beads.radius
        # the distribution's mean (as the preparation scene had it), not the sample's
        src = BeadSource(beads.n, float(diam.min()), prep.derived["d_mean"], float(diam.max()), beads=beads)
    else:  # not prepared yet (`dpib run` prepares it first): numbers from the preparation scene
        pd = prep.derived
        src = BeadSource(pd["n_beads"], pd["d_min"], pd["d_mean"], pd["d_max"])
    src.bed_file = bed_file
    src.inherited = inherited
    return src, []


def _inherit_from_file(d: dict, src: BeadSource, name: str, base: str | None) -> list[str]:
    """particles.from: the density and the box the scene leaves out, from the file's scene."""
    p = d["particles"]
    wanted = [k for k, v in (("particles.density", p["density"]), ("domain.size", d["domain"]["size"]))
              if v is None]
    if not wanted:
        return []
    stored = _stored_scene(name, base) or {}
    problems = []
    for key in wanted:
        section, k = key.split(".")
        v = stored.get(section, {}).get(k)
        if v is None:
            problems.append(f"{key}: missing (the file particles.from = {name!r} stores no scene that gives it; "
                            "give it here)")
            continue
        v = [float(x) for x in v] if isinstance(v, list) else float(v)
        d[section][k] = src.inherited[key] = v
    return problems


def place(d: dict, way: str, src: BeadSource, place_them: bool) -> list[str]:
    """count / fill_height: check that the loose lattice fits the box and, with place_them,
    sample the diameters and jitter the beads onto it (seeded by particles.seed)."""
    if way not in ("count", "fill_height"):
        return []
    p, box = d["particles"], d["domain"]["size"]
    n = src.n
    if src.d_mean is None:  # no beads, no sizes
        if place_them:
            src.beads = Beads.empty()
        return []
    need = placement.lattice_height(n, box, src.d_max, d["domain"]["walls"], p["lattice"])
    if need > box[2]:
        return [f"particles.{way}: the box cannot hold the beads: {n} beads on a loose lattice "
                f"need {need:g} m of height, domain.size z is {box[2]:g} m "
                "(use a taller box or fewer beads)"]
    if place_them:
        rng = np.random.default_rng(p["seed"])
        diam = placement.sample_diameters(n, src.d_mean, p["diameter_std"], rng)
        pos = placement.lattice_fill(n, box, diam, rng, d["domain"]["walls"], p["lattice"]) if n \
            else np.zeros((0, 3))
        src.beads = Beads(pos, np.tile(p["velocity"], (n, 1)), np.zeros((n, 3)), 0.5 * diam)
    return []


def wall_problems(d: dict, way: str, beads: Beads | None) -> list[str]:
    """Beads that were given or read (positions, from, prepare): inside the box, and not cut by
    a wall beyond contact.max_overlap (a bed from a box with other walls, e.g. a periodic one)."""
    if beads is None or way not in ("positions", "from", "prepare"):
        return []
    problems = []
    box = d["domain"]["size"]
    out = np.nonzero(np.any(beads.position < 0, axis=1) | np.any(beads.position > np.asarray(box), axis=1))[0]
    if out.size:
        i = int(out[0])
        problems.append(f"particles.positions[{i}] = {beads.position[i].tolist()}: outside the box "
                        f"[0, {box}] ({out.size} bead(s) outside)")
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
    return problems
