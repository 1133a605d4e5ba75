"""Bad input: every malformed scene or option gives its own message and exit code 2 (docs/runfile.md, exit codes in README.md).

Each case is written to tmp_path and run through ``dpib run`` in-process
(``dpib_taichi.cli.main``): exit code 2, a message on stderr that names the key
(and what is allowed), no traceback, nothing written under --out, and Taichi
never initialised (validation comes first; an autouse fixture makes
``backend.init`` fail the test if it is reached). One case goes through a real
``python -m dpib_taichi`` process. The refuse-to-overwrite rule is checked
byte for byte. Reference: the issue's bad-input table, STYLE practice 7.
"""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

from dpib_taichi import backend, cli
from dpib_taichi.physics.fluid.pressure import PressureSolver
from tests.support import PAIR, child_env, edited_text


BASE = PAIR  # each case breaks it once


def edited(*edits):
    """BASE with edits ("section.key", value) applied in order (value None deletes), as TOML text."""
    return edited_text(BASE, edits)


def _empty_snapshots_file(tmp_path):
    import h5py
    with h5py.File(tmp_path / "empty.h5", "w") as f:
        f.create_group("snapshots")
    return edited(("particles.positions", None), ("particles.velocities", None), ("particles.from", "empty.h5"))


# Each case: id, scene (TOML text, bytes, "DIR" for a folder, None for a missing file, or a
# callable(tmp_path) -> text), extra CLI arguments, fragments stderr must hold.
CASES = [
    ("unknown_key", edited(("contact.k_m", 100.0)), [],
     ["contact.k_m: unknown key", "did you mean 'k_n'"]),
    ("unknown_section", edited(("partikles", {"seed": 1})), [],
     ["partikles: unknown key", "did you mean 'particles'"]),
    ("wrong_type_number", edited(("contact.k_n", "100")), [],
     ["contact.k_n = '100': must be a number", "N/m"]),
    ("wrong_type_vector", edited(("domain.size", [0.004, 0.004])), [],
     ["domain.size = [0.004, 0.004]: must be a list of 3 numbers"]),
    ("wrong_type_int", edited(("time.dem_steps_per_collision", 20.5)), [],
     ["time.dem_steps_per_collision = 20.5: must be an integer"]),
    ("wrong_type_table", edited(("contact", 5)), [],
     ["contact: must be a table [contact]"]),
    ("negative_stiffness", edited(("contact.k_n", -100.0)), [],
     ["contact.k_n = -100.0: must be > 0"]),
    ("negative_wall_stiffness", edited(("contact.wall", {"k_n": -1.0})), [],
     ["contact.wall.k_n = -1.0: must be > 0", "walls"]),
    ("e_n_above_1", edited(("contact.e_n", 1.2)), [],
     ["contact.e_n = 1.2: must be in (0, 1]"]),
    ("e_n_zero", edited(("contact.e_n", 0.0)), [],
     ["contact.e_n = 0.0: must be in (0, 1]"]),
    ("negative_friction", edited(("contact.friction", -0.1)), [],
     ["contact.friction = -0.1: must be >= 0"]),
    ("slots_out_of_range", edited(("contact.slots", 2)), [],
     ["contact.slots = 2: must be in [4, 31]"]),
    ("bad_choice", edited(("time.precision", "f16")), [],
     ["time.precision = 'f16': must be one of 'f64', 'f32', 'mixed'"]),
    ("box_smaller_than_bead", edited(("domain.size", [3e-4, 0.004, 0.004])), [],
     ["domain.size = [0.0003, 0.004, 0.004]: smaller than a bead", "x = 0.0003 m", "0.0005 m"]),
    ("box_cannot_hold_count", edited(("particles.positions", None), ("particles.velocities", None),
                                     ("particles.count", 100000)), [],
     ["particles.count: the box cannot hold the beads", "100000 beads"]),
    ("diameter_std_too_large", edited(("particles.positions", None), ("particles.velocities", None),
                                      ("particles.count", 10), ("particles.diameter_std", 2e-4)), [],
     ["particles.diameter_std = 0.0002: must be below diameter/3"]),
    ("steps_per_collision_5", edited(("time.dem_steps_per_collision", 5)), [],
     ["time.dem_steps_per_collision = 5: must be >= 8", "unstable"]),
    ("dem_dt_above_t_c_over_8", edited(("time.dem_dt", 1e-4)), [],
     ["time.dem_dt = 0.0001 s: exceeds t_c/8", "t_c = 8.98627e-05 s"]),
    ("missing_file", None, [], ["no such file"]),
    ("file_is_a_directory", "DIR", [], ["cannot read the file", "Is a directory"]),
    ("invalid_utf8", b'name = "caf\xe9"\n', [], ["cannot read the file", "utf-8"]),
    ("invalid_toml", "[domain\nsize = [1, 2, 3]\n", [], ["not valid TOML"]),
    ("missing_section", edited(("time", None)), [], ["[time]: missing section (required)"]),
    ("missing_key", edited(("contact.e_t", None)), [],
     ["contact.e_t: missing (required: tangential restitution coefficient)"]),
    ("two_placement_methods", edited(("particles.count", 10)), [],
     ["particles: give exactly one of count, fill_height, positions, from, prepare (found count, positions)"]),
    ("no_placement_method", edited(("particles.positions", None), ("particles.velocities", None)), [],
     ["particles: give exactly one of", "(found none)"]),
    ("velocities_without_positions", edited(("particles.positions", None), ("particles.count", 2)), [],
     ["particles.velocities: only allowed with particles.positions"]),
    ("position_outside_box", edited(("particles.positions", [[0.0017, 0.002, 0.002], [0.0023, 0.005, 0.002]])), [],
     ["particles.positions[1] = [0.0023, 0.005, 0.002]: outside the box"]),
    ("velocities_length_differs", edited(("particles.velocities", [[0.1, 0.0, 0.0]])), [],
     ["particles.velocities: has 1 entries, positions has 2"]),
    ("diameters_length_differs", edited(("particles.diameters", [5e-4, 5e-4, 5e-4])), [],
     ["particles.diameters: has 3 entries, positions has 2"]),
    ("non_finite_diameter", edited(("particles.diameters", [float("inf"), 5e-4])), [],
     ["particles.diameters = [inf, 0.0005]: must be a non-empty list of finite numbers"]),
    ("unknown_face", edited(("domain.walls", ["x-", "w+"])), [],
     ["domain.walls = ['x-', 'w+']: unknown face(s) ['w+']", "allowed: x-, x+, y-, y+, z-, z+"]),
    ("face_twice", edited(("domain.walls", ["z-", "z-"])), [],
     ["domain.walls = ['z-', 'z-']: lists a face twice"]),
    ("fluid_cells_below_3d", edited(("fluid", {"density": 1.2, "viscosity": 1.8e-5, "cells": [4, 4, 4]})), [],
     ["fluid.cells = [4, 4, 4]: cells of 0.001 m are smaller than 3 bead diameters"]),
    ("f32_pressure_tolerance", edited(("fluid", {"density": 1.2, "viscosity": 1.8e-5, "cells": [1, 1, 1], "tolerance": 1e-8}),
                                      ("time.precision", "f32")),
     [], ["fluid.tolerance = 1e-08: below what the pressure solve reaches in f32"]),
    # 64 cells along z: the f32 floor grows as 2e-8 n^2 (scene.load.f32_min_tolerance)
    ("f32_pressure_tolerance_grid", edited(("domain.size", [0.004, 0.004, 0.1]),
                                           ("fluid", {"density": 1.2, "viscosity": 1.8e-5, "cells": [1, 1, 64],
                                                      "tolerance": 1e-5}), ("time.precision", "f32")),
     [], ["fluid.tolerance = 1e-05: below what the pressure solve reaches in f32", "use at least 8.2e-05"]),
    ("intruder_no_position", edited(("intruder", {"diameter": 1e-3, "density": 2500.0})),
     [], ["intruder: give exactly one of position, above_bed (found none)"]),
    ("intruder_outside_box", edited(("intruder", {"diameter": 1e-3, "density": 2500.0, "position": [0.002, 0.002, 0.0039]})),
     [], ["intruder.position = [0.002, 0.002, 0.0039]: the intruder", "is not inside the box", "along z"]),
    ("intruder_overlaps_beads", edited(("intruder", {"diameter": 1e-3, "density": 2500.0, "position": [0.002, 0.002, 0.0025]})),
     [], ["the intruder overlaps 2 bead(s) at the start"]),
    ("intruder_negative_speed", edited(("intruder", {"diameter": 1e-3, "density": 2500.0, "position": [0.002, 0.002, 0.003],
                                                     "velocity": -1.0})),
     [], ["intruder.velocity = -1.0: a speed must be a finite number >= 0"]),
    ("intruder_under_resolved", edited(("intruder", {"diameter": 1e-3, "density": 2500.0, "position": [0.002, 0.002, 0.003]}),
                                       ("fluid", {"density": 1.2, "viscosity": 1.8e-5, "cells": [2, 2, 2]})),
     [], ["intruder.diameter = 0.001: spans 0.5 gas cells", "needs D/h >= 3"]),
    ("from_missing_file", edited(("particles.positions", None), ("particles.velocities", None),
                                 ("particles.from", "no_such_bed.h5")), [],
     ["particles.from = 'no_such_bed.h5': cannot read beads"]),
    ("from_file_without_snapshots", _empty_snapshots_file, [],
     ["particles.from = 'empty.h5': cannot read beads", "has no snapshots"]),
    ("set_without_equals", edited(), ["--set", "contact.k_n"],
     ["--set 'contact.k_n': expected KEY=VALUE"]),
    ("set_unknown_key", edited(), ["--set", "contact.frictoin=0.2"],
     ["contact.frictoin: unknown key (did you mean 'friction'?)"]),
    ("set_wrong_type", edited(), ["--set", "contact.e_n=high"],
     ["contact.e_n = 'high': must be a number"]),
    ("set_out_of_range", edited(), ["--set", "contact.e_n=1.5"],
     ["contact.e_n = 1.5: must be in (0, 1]"]),
    ("set_into_a_value", edited(), ["--set", "domain.size.x=1"],
     ["--set 'domain.size.x=1': size is a value, not a table"]),
    ("set_empty_key", edited(), ["--set", "=1"],
     ["--set '=1': the key '' is not a dotted key path"]),
    ("resume_without_run", edited(), ["--resume"],
     ["--resume: no run file at"]),
]


@pytest.fixture(autouse=True)
def no_taichi(monkeypatch):
    """Bad input must be refused before Taichi starts: reaching backend.init fails the test."""
    def refuse(*args, **kwargs):
        raise AssertionError("backend.init reached: validation should have refused the input first")
    monkeypatch.setattr(backend, "init", refuse)


def write_case(tmp_path, scene) -> str:
    path = tmp_path / "scene.toml"
    if scene is None:
        return str(path)  # never written: a missing file
    if scene == "DIR":
        path.mkdir()
        return str(path)
    if callable(scene):
        scene = scene(tmp_path)
    if isinstance(scene, bytes):
        path.write_bytes(scene)
    else:
        path.write_text(scene)
    return str(path)


def run_case(tmp_path, capsys, scene, extra, verb="run"):
    path = write_case(tmp_path, scene)
    out = tmp_path / "out"
    argv = [verb, path] + (["--out", str(out)] if verb == "run" else []) + extra
    rc = cli.main(argv)
    stdout, stderr = capsys.readouterr()
    return rc, stdout, stderr, out


@pytest.mark.parametrize("scene, extra, fragments", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_run_refuses_bad_input(tmp_path, capsys, scene, extra, fragments):
    """`dpib run BAD` returns 2, names the key and what is allowed on stderr, no traceback, writes nothing."""
    rc, stdout, stderr, out = run_case(tmp_path, capsys, scene, extra)
    assert rc == 2, stderr
    assert stderr.startswith("error: ")
    for frag in fragments:
        assert frag in stderr, f"{frag!r} not in:\n{stderr}"
    assert "Traceback" not in stderr
    assert stdout == ""
    assert not out.exists() or not any(out.iterdir())


CHECK_CASES = [c for c in CASES if "--resume" not in c[2]]


@pytest.mark.parametrize("scene, extra, fragments", [c[1:] for c in CHECK_CASES], ids=[c[0] for c in CHECK_CASES])
def test_check_refuses_bad_input(tmp_path, capsys, scene, extra, fragments):
    """`dpib check BAD` refuses the same inputs the same way (exit 2, same message, no traceback)."""
    rc, stdout, stderr, _ = run_case(tmp_path, capsys, scene, extra, verb="check")
    assert rc == 2, stderr
    for frag in fragments:
        assert frag in stderr, f"{frag!r} not in:\n{stderr}"
    assert "Traceback" not in stderr
    assert stdout == ""


def test_each_case_has_its_own_message(tmp_path_factory, capsys):
    """No two bad-input cases print the same message: each rule says what is wrong in its own words."""
    seen = {}
    for case_id, scene, extra, _ in CASES:
        tmp = tmp_path_factory.mktemp(case_id)
        _, _, stderr, _ = run_case(tmp, capsys, scene, extra)
        text = stderr.replace(str(tmp), "TMP")
        assert text not in seen, f"{case_id} prints the same as {seen.get(text)}"
        seen[text] = case_id


def test_several_problems_in_one_message(tmp_path, capsys):
    """Independent errors in one scene are reported together, one line each, in one run."""
    scene = edited(("contact.k_n", -1.0), ("contact.e_t", 2.0), ("domain.walls", ["q"]))
    rc, _, stderr, out = run_case(tmp_path, capsys, scene, ["--set", "time.frobnicate=1"])
    assert rc == 2
    lines = [ln for ln in stderr.splitlines() if ln.startswith("  - ")]
    assert len(lines) == 4, stderr
    for frag in ("contact.k_n = -1.0", "contact.e_t = 2.0", "domain.walls = ['q']", "time.frobnicate"):
        assert frag in stderr
    assert not out.exists()


def test_subprocess_exit_code_and_no_traceback(tmp_path):
    """Through a real process (`python -m dpib_taichi run`): exit status 2, the message, no traceback, no output."""
    path = tmp_path / "scene.toml"
    path.write_text(edited(("contact.e_n", 1.2)))
    out = tmp_path / "out"
    env = child_env()
    proc = subprocess.run([sys.executable, "-m", "dpib_taichi", "run", str(path), "--out", str(out)],
                          capture_output=True, text=True, cwd=tmp_path, env=env, timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert "contact.e_n = 1.2: must be in (0, 1]" in proc.stderr
    assert "Traceback" not in proc.stderr + proc.stdout
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene.toml"]  # no runs/ folder either


def test_usage_errors_exit_2():
    """argparse usage errors (missing scene, unknown option, bad --arch) exit with status 2."""
    for argv in (["run"], ["run", "x.toml", "--bogus"], ["run", "x.toml", "--arch", "tpu"], ["frobnicate"]):
        with pytest.raises(SystemExit) as info:
            cli.main(argv)
        assert info.value.code == 2, argv


OLD = b"\x89HDF\r\n old run, not to be touched \x00\x01\x02" * 10


def make_old_run(tmp_path):
    scene = tmp_path / "scene.toml"
    scene.write_text(edited())
    out = tmp_path / "out"
    out.mkdir()
    (out / "run.h5").write_bytes(OLD)
    return scene, out


def test_run_refuses_to_overwrite_an_existing_run(tmp_path, capsys):
    """An existing DIR/run.h5 without --force: exit 2, a message pointing at --force, the file byte for byte unchanged."""
    scene, out = make_old_run(tmp_path)
    before = os.stat(out / "run.h5")
    rc = cli.main(["run", str(scene), "--out", str(out)])
    _, stderr = capsys.readouterr()
    assert rc == 2
    assert f"{out / 'run.h5'} exists; refusing to overwrite it" in stderr and "--force" in stderr
    assert "Traceback" not in stderr
    assert (out / "run.h5").read_bytes() == OLD
    assert os.stat(out / "run.h5").st_mtime_ns == before.st_mtime_ns
    assert sorted(p.name for p in out.iterdir()) == ["run.h5"]


def test_force_passes_the_overwrite_check(tmp_path, capsys, monkeypatch):
    """With --force the refusal is skipped and the run goes on to start Taichi.

    No simulation here: backend.init is replaced by one that stops the run with
    a BackendError, so the old file is still intact (it is only replaced once
    the model is built).
    """
    def stop(*args, **kwargs):
        raise backend.BackendError("stopped by the test at backend.init")
    monkeypatch.setattr(backend, "init", stop)
    scene, out = make_old_run(tmp_path)
    rc = cli.main(["run", str(scene), "--out", str(out), "--force"])
    _, stderr = capsys.readouterr()
    assert rc == 2
    assert "stopped by the test at backend.init" in stderr
    assert "refusing to overwrite" not in stderr
    assert (out / "run.h5").read_bytes() == OLD


def test_resume_and_force_exclude_each_other(tmp_path, capsys):
    """--resume with --force: exit 2 with the reason, the old run untouched."""
    scene, out = make_old_run(tmp_path)
    rc = cli.main(["run", str(scene), "--out", str(out), "--force", "--resume"])
    _, stderr = capsys.readouterr()
    assert rc == 2 and "--resume and --force exclude each other" in stderr
    assert (out / "run.h5").read_bytes() == OLD


def test_out_that_is_a_file_is_refused(tmp_path, capsys):
    """--out naming an existing file: exit 2 with the reason (not a traceback from makedirs), the file untouched."""
    scene = tmp_path / "scene.toml"
    scene.write_text(edited())
    out = tmp_path / "out"
    out.write_bytes(OLD)
    rc = cli.main(["run", str(scene), "--out", str(out)])
    _, stderr = capsys.readouterr()
    assert rc == 2 and f"--out {out}: exists and is not a folder" in stderr
    assert "Traceback" not in stderr
    assert out.read_bytes() == OLD


def test_run_file_that_is_a_folder_is_refused(tmp_path, capsys):
    """DIR/run.h5 being a folder: refused even with --force (it cannot be replaced by a file), nothing removed."""
    scene = tmp_path / "scene.toml"
    scene.write_text(edited())
    (tmp_path / "out" / "run.h5").mkdir(parents=True)
    (tmp_path / "out" / "run.h5" / "keep").write_bytes(OLD)
    for extra in ([], ["--force"]):
        rc = cli.main(["run", str(scene), "--out", str(tmp_path / "out")] + extra)
        _, stderr = capsys.readouterr()
        assert rc == 2 and "is a folder, not a run file" in stderr
    assert (tmp_path / "out" / "run.h5" / "keep").read_bytes() == OLD


def test_pressure_solver_bad_input_messages():
    """Unknown faces, malformed bc specs and methods are refused with the offending value."""
    with pytest.raises(ValueError, match="unknown face"):
        PressureSolver((4, 4, 4), (1, 1, 1), {"top": "neumann"})
    with pytest.raises(ValueError, match="dirichlet"):
        PressureSolver((4, 4, 4), (1, 1, 1), {"z+": ("dirichlet",)})
    with pytest.raises(ValueError, match="method"):
        PressureSolver((4, 4, 4), (1, 1, 1), method="sor")
