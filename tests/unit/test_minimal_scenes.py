"""Minimal scenes: what a scene may leave out, and what it then reads as.

- no [particles]: no beads; `dpib check` says nothing about beads;
- no [contact] where nothing can touch; where something can, a message naming the pairs;
- a prepared-bed or bed-file scene takes the bed's density and box when it leaves them out
  (given, a prepared bed's must be equal: the message names both);
- ``extends`` (+ ``without``): a scene as another scene with this file's keys merged over it;
- ``intruder.velocity`` as a number: the speed straight down;
- the shipped scenes write out no schema default, and their short forms load to what their
  long forms did (the references: the long forms, written out here).

Fast: one test steps a one-bead model; the others build no Taichi kernel.
"""
from __future__ import annotations

import copy
import glob
import math
import os
from types import SimpleNamespace

import h5py
import numpy as np
import pytest

from dpib_taichi import cli
from dpib_taichi import sweep as sw
from dpib_taichi.errors import SceneError
from dpib_taichi.physics.fluid.flow import flow_dt
from dpib_taichi.scene import schema, toml_text
from dpib_taichi.scene.load import load_scene
from dpib_taichi.scene.numerics import NO_CONTACT
from tests.support import ROOT, TABLE1, scene_toml, small_bed

SCENES = os.path.join(ROOT, "scenes")

BEAD_WORDS = ("beads ", "bead mass", "bead-bead", "bead-wall", "neighbour cells", "run-time est.", "bead-intruder")


def write(path, data) -> str:
    path.write_text(toml_text.dumps(data) if isinstance(data, dict) else data)
    return str(path)


def problems_of(*args, **kwargs) -> list[str]:
    with pytest.raises(SceneError) as info:
        load_scene(*args, **kwargs)
    return info.value.problems


def check_output(capsys, path, *extra):
    rc = cli.main(["check", str(path), *extra])
    out, err = capsys.readouterr()
    return rc, out, err


# ---- a scene without beads ------------------------------------------------------------------------

# ten Cate's settling sphere as it was written before [particles] could be left out: zero beads
# with a diameter and a density that set nothing, and the wall contact repeated in [contact.wall]
TEN_CATE_LONG = """
name = "ten_cate_E2"
[domain]
size = [0.1, 0.1, 0.16]
walls = ["x-", "x+", "y-", "y+", "z-", "z+"]
[particles]
count = 0
diameter = 5e-4
density = 1120.0
[contact]
k_n = 800.0
e_n = 0.1
e_t = 0.33
friction = 0.1
[contact.wall]
k_n = 800.0
e_n = 0.1
e_t = 0.33
friction = 0.1
[fluid]
density = 965.0
viscosity = 0.212
cells = [34, 34, 54]
tolerance = 1e-6
[intruder]
diameter = 0.015
density = 1120.0
position = [0.05, 0.05, 0.1275]
velocity = [0.0, 0.0, 0.0]
[time]
end = 1.8
flow_dt_max = 0.01
[output]
series_interval = 0.01
snapshot_interval = 0.1
"""

STEPPING = ("dt", "t_c_min", "steps_per_collision", "n_sub", "flow_dt", "flow_dt_cfl", "flow_dt_visc",
            "flow_u_max", "flow_h", "grid_bytes", "series_steps", "snapshot_steps", "checkpoint_steps",
            "end_steps", "intruder_mass", "intruder_inertia", "intruder_position", "t_c_iw",
            "intruder_d_over_h", "n_markers", "flow_u_intruder", "flow_cfl_intruder")


def test_a_scene_without_particles_has_no_beads_and_steps_as_its_long_form():
    """scenes/validation/ten_cate_E2.toml (no [particles], no [contact.wall]) gives the DEM step,
    the flow step, the output schedule and the intruder's numbers of its long form (count = 0
    with a diameter and a density, the wall contact repeated) exactly; its beads are none."""
    short = load_scene(os.path.join(SCENES, "validation", "ten_cate_E2.toml"))
    long = load_scene(text=TEN_CATE_LONG, name="ten_cate_E2")
    assert short.derived["n_beads"] == long.derived["n_beads"] == 0
    assert short.beads.n == 0 and short.beads.position.shape == (0, 3)
    for k in STEPPING:
        assert short.derived[k] == long.derived[k], k
    assert short.law_pw == long.law_pw  # [contact.wall] equal to [contact] is the default
    assert short.data["particles"]["count"] == 0
    assert short.data["particles"]["diameter"] is None
    # the DEM step is the intruder-wall collision time over 20 (the only contact there is)
    assert short.derived["dt"] == short.derived["t_c_iw"] / 20
    assert "t_c_pp" not in short.derived and "t_c_pi_min" not in short.derived


def test_check_says_nothing_about_beads_without_beads(tmp_path, capsys):
    """`dpib check` on a scene with no beads (no [particles], and the old count = 0 form) prints
    no bead, bead contact, neighbour-cell or run-time lines, but the step, the intruder-wall
    contact, the gas and the memory estimate."""
    for path in (os.path.join(SCENES, "validation", "ten_cate_E2.toml"), write(tmp_path / "long.toml", TEN_CATE_LONG)):
        rc, out, err = check_output(capsys, path)
        assert rc == 0, err
        for word in BEAD_WORDS:
            assert word not in out, (word, out)
        assert "t_c = 0.006127 s (intruder-wall)" in out
        assert "DEM step         dt = 0.0003063 s = t_c,min / 20" in out
        assert "memory estimate" in out and "flow step" in out
        assert out.rstrip().splitlines()[-2] == "physics          gas + intruder"  # (the host memory line follows)


# ---- a scene where nothing can touch ----------------------------------------------------------

ONE_BEAD = {
    "domain": {"size": [0.004, 0.004, 0.004], "walls": [], "gravity": [0.0, 0.0, 0.0]},
    "particles": {"diameter": 5e-4, "density": 2500.0, "positions": [[0.002, 0.002, 0.002]],
                  "velocities": [[0.01, 0.0, 0.0]]},
    "time": {"end": 0.01, "dem_dt": 1e-4},
}


def test_a_scene_where_nothing_can_touch_needs_no_contact(tmp_path, capsys):
    """One bead, no walls, no intruder: no [contact]; the step is time.dem_dt, the laws are
    the inert NO_CONTACT (no spring, no dashpot, no friction), and check prints no contact law."""
    sc = load_scene(text=toml_text.dumps(ONE_BEAD), name="one")
    assert sc.derived["dt"] == 1e-4 and sc.derived["end_steps"] == 100
    assert sc.law_pp == sc.law_pw == NO_CONTACT
    assert (NO_CONTACT.k_n, NO_CONTACT.k_t, NO_CONTACT.friction, NO_CONTACT.c_n, NO_CONTACT.c_t) == (0, 0, 0, 0, 0)
    assert math.isinf(sc.derived["t_c_min"]) and "t_c_pp" not in sc.derived
    assert sc.data["contact"]["max_overlap"] == 0.1 and sc.data["contact"]["slots"] == 16  # defaults
    rc, out, err = check_output(capsys, write(tmp_path / "one.toml", ONE_BEAD))
    assert rc == 0, err
    assert "beads            1" in out
    assert "contacts         none: nothing in this scene can touch (no [contact])" in out
    assert "DEM step         dt = 0.0001 s (time.dem_dt: nothing in this scene can touch)" in out
    assert "bead-bead" not in out and "bead-wall" not in out


def test_a_scene_where_nothing_can_touch_steps():
    """The one bead without [contact], in zero gravity, flies straight on: x = x0 + v t after
    20 steps of time.dem_dt (free flight, the reference), and nothing else moves it."""
    from tests.support import started_model
    m = started_model(load_scene(text=toml_text.dumps(ONE_BEAD), name="one"))
    for _ in range(20):
        m.step()
    n = m.dem.n[None]
    x, v = m.dem.x.to_numpy()[:n], m.dem.v.to_numpy()[:n]
    assert n == 1
    assert x[0] == pytest.approx([0.002 + 0.01 * 20 * 1e-4, 0.002, 0.002], rel=1e-12)
    assert v[0].tolist() == [0.01, 0.0, 0.0]


def test_nothing_to_touch_and_no_dem_dt(tmp_path, capsys):
    """Without contacts the DEM step is time.dem_dt, or with a gas the flow step's limit (one
    DEM step per flow step, the limit of physics.fluid.flow.flow_dt); with neither, exit 2
    naming time.dem_dt."""
    data = copy.deepcopy(ONE_BEAD)
    del data["time"]["dem_dt"]
    rc, out, err = check_output(capsys, write(tmp_path / "one.toml", data))
    assert rc == 2 and "time.dem_dt: missing (required here: nothing in this scene can touch" in err
    # a gas alone: no beads, no intruder
    gas = {"domain": {"size": [0.01, 0.01, 0.02]}, "time": {"end": 0.01},
           "fluid": {"density": 1.2, "viscosity": 1.8e-5, "cells": [4, 4, 8], "inflow_velocity": 0.2}}
    sc = load_scene(text=toml_text.dumps(gas), name="gas")
    grid = SimpleNamespace(h=[0.01 / 4, 0.01 / 4, 0.02 / 8])
    limit = min(flow_dt(grid, 0.2 / 0.3, 1.2, 1.8e-5)["dt"], 1e-4)  # u_max = U / eps_min; flow_dt_max default 1e-4
    assert sc.derived["dt"] == limit and sc.derived["n_sub"] == 1 and sc.derived["flow_dt"] == limit
    assert sc.derived["n_beads"] == 0 and sc.beads.n == 0
    rc, out, err = check_output(capsys, write(tmp_path / "gas.toml", gas))
    assert rc == 0, err
    assert "(the flow step's limit: nothing in this scene can touch)" in out
    assert out.rstrip().splitlines()[-2] == "physics          gas"  # (the host memory line follows)
    for word in BEAD_WORDS:
        assert word not in out


@pytest.mark.parametrize("edit, pairs", [
    ({}, "bead-bead, bead-wall"),  # two beads in a walled box
    ({"domain.walls": []}, "bead-bead"),
    ({"particles": None, "intruder": {"diameter": 1e-3, "density": 2500.0, "position": [0.002, 0.002, 0.002]}},
     "intruder-wall"),
])
def test_contacts_that_can_happen_need_contact(tmp_path, capsys, edit, pairs):
    """Leaving out [contact] where something can touch: exit 2, naming the pairs."""
    from tests.support import PAIR
    data = copy.deepcopy(PAIR)
    del data["contact"]
    for dotted, value in edit.items():
        *head, last = dotted.split(".")
        d = data
        for part in head:
            d = d[part]
        if value is None:
            del d[last]
        else:
            d[last] = value
    rc, out, err = check_output(capsys, write(tmp_path / "s.toml", data))
    assert rc == 2
    assert "[contact]: missing section (required: this scene has" in err
    assert f", so {pairs} contacts can happen; give k_n, e_n, e_t and friction)" in err


# ---- prepared beds and bed files: density and box inherited ----------------------------------------

BED = scene_toml(small_bed("tiny_prep", [0.004, 0.004, 0.008], 30, 0.01))


def prepared(tmp_path, **particles):
    (tmp_path / "bed.toml").write_text(BED)
    data = {"particles": {"prepare": "bed.toml", **particles}, "contact": dict(TABLE1),
            "domain": {"on_escape": "remove"}, "time": {"end": 0.01}}
    return data


def test_a_prepared_bed_scene_inherits_density_and_box(tmp_path, monkeypatch):
    """particles.prepare without density and domain.size: the preparation scene's (2500 kg/m^3,
    its box), in the scene's data and in its text as run; the same numbers as writing them."""
    monkeypatch.setenv("DPIB_BED_CACHE", str(tmp_path / "cache"))
    short = load_scene(write(tmp_path / "impact.toml", prepared(tmp_path)), place=False)
    long_data = prepared(tmp_path, density=2500.0)
    long_data["domain"]["size"] = [0.004, 0.004, 0.008]
    long = load_scene(write(tmp_path / "impact_long.toml", long_data), place=False)
    assert short.data["particles"]["density"] == 2500.0
    assert short.data["domain"]["size"] == [0.004, 0.004, 0.008]
    assert short.data == long.data
    for k in ("dt", "n_beads", "d_mean", "m_mean", "t_c_min", "memory_bytes", "cells"):
        assert short.derived[k] == long.derived[k], k
    stored = toml_text.loads(short.text)
    assert stored["particles"]["density"] == 2500.0 and stored["domain"]["size"] == [0.004, 0.004, 0.008]
    # nothing else to say about the box: no [domain] at all (the defaults, the bed's box)
    data = prepared(tmp_path)
    del data["domain"]
    bare = load_scene(write(tmp_path / "bare.toml", data), place=False)
    assert bare.data["domain"]["size"] == [0.004, 0.004, 0.008]
    assert bare.data["domain"]["walls"] == ["x-", "x+", "y-", "y+", "z-"] and bare.data["domain"]["on_escape"] == "stop"
    assert bare.derived["dt"] == long.derived["dt"]
    del data["particles"]["prepare"]
    data["particles"].update(count=3, diameter=5e-4, density=2500.0)
    assert "[domain]: missing section (required)" in problems_of(write(tmp_path / "bare.toml", data))


@pytest.mark.parametrize("key, value, message", [
    ("particles.density", 2000.0, "particles.density = 2000: differs from the prepared bed's 2500 kg/m^3"),
    ("domain.size", [0.004, 0.004, 0.01], "domain.size = [0.004, 0.004, 0.01]: differs from the prepared bed's "
                                          "box [0.004, 0.004, 0.008]"),
])
def test_a_prepared_bed_scene_may_not_give_other_values(tmp_path, capsys, monkeypatch, key, value, message):
    """Given and different from the bed's: exit 2 naming both values and how to take the bed's."""
    monkeypatch.setenv("DPIB_BED_CACHE", str(tmp_path / "cache"))
    data = prepared(tmp_path)
    section, k = key.split(".")
    data[section][k] = value
    rc, out, err = check_output(capsys, write(tmp_path / "impact.toml", data))
    assert rc == 2
    assert message in err and "leave it out to take the bed's" in err


def bed_file(tmp_path, scene_text=None):
    path = tmp_path / "bed.h5"
    with h5py.File(path, "w") as f:
        g = f.create_group("snapshots/000000/particles")
        g["position"] = np.array([[0.001, 0.001, 0.00025], [0.002, 0.002, 0.00025]])
        g["velocity"] = np.zeros((2, 3))
        g["angular_velocity"] = np.zeros((2, 3))
        g["radius"] = np.full(2, 2.5e-4)
        if scene_text is not None:
            f.attrs["scene"] = scene_text
    return path


def test_a_bed_file_scene_inherits_density_and_box(tmp_path, capsys):
    """particles.from without density and domain.size: the ones of the scene stored in the
    file; a file without a stored scene: exit 2 naming the key."""
    bed_file(tmp_path, BED)
    data = {"particles": {"from": "bed.h5"}, "contact": dict(TABLE1), "time": {"end": 0.01}, "domain": {}}
    sc = load_scene(write(tmp_path / "s.toml", data))
    assert sc.data["particles"]["density"] == 2500.0 and sc.data["domain"]["size"] == [0.004, 0.004, 0.008]
    assert sc.beads.n == 2
    assert sc.derived["m_mean"] == pytest.approx(2500.0 * math.pi / 6 * 5e-4 ** 3, rel=1e-12)
    data["particles"]["density"] = 1000.0  # given: used (a bed file's beads in another material)
    assert load_scene(write(tmp_path / "s.toml", data)).data["particles"]["density"] == 1000.0
    bed_file(tmp_path)  # no stored scene
    del data["particles"]["density"]
    rc, out, err = check_output(capsys, write(tmp_path / "s.toml", data))
    assert rc == 2
    assert "particles.density: missing (the file particles.from = 'bed.h5' stores no scene" in err
    assert "domain.size: missing" in err


# ---- extends ---------------------------------------------------------------------------------------

def test_extends_merges_tables_key_by_key(tmp_path):
    """The extending file's keys over the other scene's: tables merged key by key, values and
    lists replaced, `without` leaves keys out; name is the file's own (or its stem)."""
    from tests.support import PAIR
    base = copy.deepcopy(PAIR)
    base["contact"]["wall"] = {"friction": 0.3}
    base["output"] = {"series_interval": 1e-4}
    write(tmp_path / "base.toml", base)
    write(tmp_path / "variant.toml", 'extends = "base.toml"\nwithout = ["output", "contact.wall.friction"]\n'
                                     '[contact]\ne_n = 0.5\n[domain]\nsize = [0.004, 0.004, 0.006]\n')
    sc = load_scene(str(tmp_path / "variant.toml"))
    want = copy.deepcopy(base)
    want["contact"]["e_n"] = 0.5
    want["contact"]["wall"] = {}
    want["domain"]["size"] = [0.004, 0.004, 0.006]
    del want["output"], want["name"]
    ref = load_scene(text=toml_text.dumps(want), name="variant")
    assert sc.name == "variant"  # the stem: base's name "pair" is not inherited
    assert sc.data == ref.data
    assert sc.data["contact"]["k_n"] == 100.0 and sc.data["contact"]["e_n"] == 0.5
    assert sc.data["output"]["series_interval"] is None
    assert toml_text.loads(sc.text) == toml_text.loads(toml_text.dumps(want))  # the scene as run, merged


def test_extends_chains_and_keeps_paths_relative_to_their_file(tmp_path, monkeypatch):
    """a extends b extends c: c's keys under b's under a's; a particles.prepare path of a scene
    in another folder still names the same file."""
    monkeypatch.setenv("DPIB_BED_CACHE", str(tmp_path / "cache"))
    (tmp_path / "beds").mkdir()
    (tmp_path / "beds" / "bed.toml").write_text(BED)
    write(tmp_path / "beds" / "c.toml", {"particles": {"prepare": "bed.toml"}, "contact": dict(TABLE1),
                                         "domain": {}, "time": {"end": 0.01}})
    write(tmp_path / "beds" / "b.toml", 'extends = "c.toml"\n[time]\nend = 0.02\n')
    write(tmp_path / "a.toml", 'extends = "beds/b.toml"\n[contact]\nfriction = 0.2\n')
    sc = load_scene(str(tmp_path / "a.toml"), place=False)
    assert sc.data["time"]["end"] == 0.02 and sc.data["contact"]["friction"] == 0.2
    assert sc.data["contact"]["k_n"] == 100.0
    assert toml_text.loads(sc.text)["particles"]["prepare"] == os.path.join("beds", "bed.toml")
    assert sc.derived["n_beads"] == 30 and sc.data["domain"]["size"] == [0.004, 0.004, 0.008]


@pytest.mark.parametrize("files, fragments", [
    ({"a.toml": 'extends = "b.toml"\n', "b.toml": 'extends = "a.toml"\n'},
     ["invalid scene", "a.toml:", "b.toml: extends = 'a.toml': a cycle of extends (a.toml -> b.toml -> a.toml)"]),
    ({"a.toml": 'extends = "a.toml"\n'}, ["a cycle of extends (a.toml -> a.toml)"]),
    ({"a.toml": 'extends = "nothing.toml"\n'}, ["extends = 'nothing.toml': no such scene file"]),
    ({"a.toml": 'extends = 3\n'}, ["extends = 3: must be the path of a scene file"]),
    ({"a.toml": 'without = ["fluid"]\n'}, ["without = ['fluid']: only with extends"]),
    ({"a.toml": 'extends = "b.toml"\nwithout = ["fluid"]\n', "b.toml": '[time]\nend = 1.0\n'},
     ["without = ['fluid']: 'fluid' not in the extended scene"]),
    ({"a.toml": 'extends = "b.toml"\nwithout = "fluid"\n', "b.toml": '[time]\nend = 1.0\n'},
     ["without = 'fluid': must be a list of sections or dotted keys"]),
    ({"a.toml": 'extends = "b.toml"\n', "b.toml": '[time\n'}, ["b.toml: not valid TOML"]),
])
def test_bad_extends(tmp_path, capsys, files, fragments):
    """A cycle names the files; a missing or malformed extended scene, a bad `without`: exit 2."""
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    rc, out, err = check_output(capsys, tmp_path / "a.toml")
    assert rc == 2
    for frag in fragments:
        assert frag in err, err
    assert "Traceback" not in err


def test_extends_is_not_a_set_key(tmp_path, capsys):
    """--set extends=...: exit 2 (a scene file's key, resolved when the file is read)."""
    from tests.support import PAIR
    rc, out, err = check_output(capsys, write(tmp_path / "s.toml", PAIR), "--set", "extends=other.toml")
    assert rc == 2 and "extends = 'other.toml': a scene file's key" in err


@pytest.mark.parametrize("variant, parent", [("impact_nogas", "impact"), ("half_size_nogas", "half_size")])
def test_nogas_scenes_are_their_parent_without_fluid(variant, parent):
    """scenes/paper/*_nogas.toml: the parent scene with no [fluid] (and its own name)."""
    sc = load_scene(os.path.join(SCENES, "paper", f"{variant}.toml"), place=False)
    with open(os.path.join(SCENES, "paper", f"{parent}.toml")) as fh:
        data = toml_text.loads(fh.read())
    del data["fluid"]
    data["name"] = f"paper_{variant}"
    ref = load_scene(os.path.join(SCENES, "paper", f"{parent}.toml"), text=toml_text.dumps(data), place=False)
    assert sc.name == f"paper_{variant}" and not sc.has("fluid")
    assert sc.data == ref.data
    assert sc.derived["dt"] == ref.derived["dt"] and sc.derived["n_beads"] == ref.derived["n_beads"] == 2160000


# ---- intruder.velocity as a number -----------------------------------------------------------------

@pytest.mark.parametrize("speed", [0.0, 0.18, 1.0, 4.04])
def test_a_number_for_intruder_velocity_is_straight_down(speed):
    """velocity = v: [0, 0, -v], bit for bit the vector written out (z up; 0 gives +0.0)."""
    from tests.support import PAIR
    data = copy.deepcopy(PAIR)
    data["intruder"] = {"diameter": 1e-3, "density": 2500.0, "position": [0.002, 0.002, 0.003], "velocity": speed}
    num = load_scene(text=toml_text.dumps(data), name="n")
    data["intruder"]["velocity"] = [0.0, 0.0, -speed if speed else 0.0]
    vec = load_scene(text=toml_text.dumps(data), name="n")
    assert num.data["intruder"]["velocity"] == vec.data["intruder"]["velocity"]
    assert [math.copysign(1.0, x) for x in num.data["intruder"]["velocity"]] == \
        [math.copysign(1.0, x) for x in vec.data["intruder"]["velocity"]]


def test_sweeps_of_speeds_get_number_folders():
    """A swept number for intruder.velocity: folders velocity=0.5, velocity=1.0 and the
    overrides intruder.velocity=0.5 ...; the paper's sweep file sweeps numbers."""
    spec = sw.SweepSpec(scene="x.toml", params=[("intruder.velocity", [0.5, 1.0])])
    points = sw.make_points(spec)
    assert [p.folder for p in points] == ["velocity=0.5", "velocity=1.0"]
    assert points[0].overrides == ["intruder.velocity=0.5"]
    spec = sw.build_spec(os.path.join(SCENES, "paper", "sweep.toml"))
    assert [p.folder for p in sw.make_points(spec)][:3] == ["velocity=0.0", "velocity=0.18", "velocity=0.24"]


# ---- the shipped scenes ----------------------------------------------------------------------------

SHIPPED = sorted(p for p in glob.glob(os.path.join(SCENES, "**", "*.toml"), recursive=True)
                 if not any(line.startswith("scene =") for line in open(p)))


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: os.path.relpath(p, SCENES))
def test_shipped_scenes_write_out_no_default(path):
    """No key of a shipped scene file has the schema's default value."""
    with open(path) as fh:
        data = toml_text.loads(fh.read())
    same = []

    def walk(spec, d, where):
        for k, v in d.items():
            sub = spec.get(k) if isinstance(spec, dict) else None
            if isinstance(sub, dict) and isinstance(v, dict):
                walk(sub, v, f"{where}{k}.")
            elif isinstance(sub, schema.Key) and sub.default not in (None, schema.REQUIRED):
                value, err = schema._check_kind(sub, v)
                if err is None and value == sub.default:
                    same.append(f"{where}{k} = {v!r}")
    walk(schema.SCHEMA, data, "")
    assert not same, same


def test_toml_value_is_inline():
    """toml_text.value: one line of TOML that reads back to the value (what --set takes)."""
    for v in (0.5, -0.18, 3, True, "mgpcg", [0.0, 0.0, -0.18], [[0.0, 0.3], [0.1, 0.0]], {"k_n": 50.0}):
        text = toml_text.value(v)
        assert "\n" not in text
        assert toml_text.loads(f"v = {text}")["v"] == v
    assert toml_text.value([0.0, 0.0, -0.5]) == "[0.0, 0.0, -0.5]"
