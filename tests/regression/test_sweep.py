"""`dpib sweep` through the real command line: folders, summary, resume, Dask, bad input.

Scene: scenes/two_beads.toml (two 0.5 mm beads colliding head-on, no gravity) cut to
time.end = 2 ms (the collision is over by 0.6 ms), swept over contact.e_n = [0.5, 0.9].
References: each point's run.h5 is what `dpib run` writes (status "finished"); the swept
value is visible in the result (the final kinetic energy grows with e_n, since
KE_after/KE_before = e_n^2 for a head-on collision); the summary of the same sweep on a
local dask.distributed cluster equals the local one exactly (same columns in the same
order, same values) apart from the wall-time columns (sweep.TIMING_COLUMNS), because it is
computed from the run files alone and the DEM does not depend on the thread count.
The intruder branch of the summary and the sweep plots is checked on synthetic run files
(this version runs no intruder scene end to end in CI time).
"""
from __future__ import annotations

import csv
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from dpib_taichi import sweep as sw
from dpib_taichi.cli import main
from tests.support import ROOT, dpib

SCENE = str(ROOT / "scenes" / "two_beads.toml")
PARAM = "contact.e_n=[0.5,0.9]"
END = "time.end=0.002"
FOLDERS = ["e_n=0.5", "e_n=0.9"]



def read_summary(path):
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
        fh.seek(0)
        header = next(csv.reader(fh))
    return header, rows


def without_timing(header, rows):
    keep = [c for c in header if c not in sw.TIMING_COLUMNS]
    return keep, [{c: r[c] for c in keep} for r in rows]


@pytest.fixture(scope="module")
def local_sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("local") / "sweep"
    p = dpib("sweep", SCENE, "--param", PARAM, "--set", END, "--out", str(out), "--jobs", "2")
    return out, p


def test_local_sweep_writes_points_and_summary(local_sweep):
    """Two point folders with finished run files and a two-row summary with the swept values."""
    out, p = local_sweep
    assert sorted(q.name for q in out.iterdir() if q.is_dir()) == FOLDERS
    for name, e_n in zip(FOLDERS, (0.5, 0.9)):
        with h5py.File(out / name / "run.h5", "r") as f:
            assert f.attrs["status"] == "finished"
            assert "e_n = %s" % e_n in str(f.attrs["scene"])
            assert abs(float(f.attrs["sim_time"]) - 0.002) < 1e-5
    header, rows = read_summary(out / "summary.csv")
    assert header[:4] == ["point", "contact.e_n", "folder", "status"]
    assert [r["contact.e_n"] for r in rows] == ["0.5", "0.9"]
    assert [r["folder"] for r in rows] == FOLDERS
    assert all(r["status"] == "finished" for r in rows)
    assert all(float(r["wall_seconds"]) > 0 for r in rows)
    ke = [float(r["final_kinetic_energy"]) for r in rows]
    assert 0 < ke[0] < ke[1]  # e_n = 0.5 keeps less of the energy than e_n = 0.9
    assert "no sweep plots" in p.stdout  # DEM-only: a note, no figures
    assert not (out / "plots").exists()


def test_rerun_skips_finished_points_without_dask(local_sweep):
    """The same command again runs nothing (both points reported skipped, run files
    untouched) and does not import dask on the local path."""
    out, _ = local_sweep
    mtimes = [os.stat(out / n / "run.h5").st_mtime_ns for n in FOLDERS]
    code = ("import sys; from dpib_taichi.cli import main; rc = main(sys.argv[1:]); "
            "print('dask imported:', 'dask' in sys.modules or 'distributed' in sys.modules); sys.exit(rc)")
    p = subprocess.run([sys.executable, "-c", code, "sweep", SCENE, "--param", PARAM, "--set", END,
                        "--out", str(out)], capture_output=True, text=True, cwd=str(ROOT))
    assert p.returncode == 0, p.stdout + p.stderr
    assert p.stdout.count("skipped") >= 2 and "nothing to run" in p.stdout
    assert "dask imported: False" in p.stdout
    assert [os.stat(out / n / "run.h5").st_mtime_ns for n in FOLDERS] == mtimes
    assert len(read_summary(out / "summary.csv")[1]) == 2


def test_dask_sweep_matches_local(local_sweep, tmp_path):
    """The same sweep on a local dask.distributed cluster (--scheduler) gives the same summary."""
    from distributed import LocalCluster

    out_local, _ = local_sweep
    out = tmp_path / "dask"
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False, protocol="tcp",
                      host="127.0.0.1", dashboard_address=None) as cluster:
        p = dpib("sweep", SCENE, "--param", PARAM, "--set", END, "--out", str(out),
                 "--scheduler", cluster.scheduler_address, "--threads", "1")
    assert "Dask scheduler" in p.stdout
    ref = without_timing(*read_summary(out_local / "summary.csv"))
    got = without_timing(*read_summary(out / "summary.csv"))
    assert got[0] == ref[0]
    assert got[1] == ref[1]


def test_failed_point_reported_sweep_continues_and_resumes(tmp_path):
    """A point that trips the overlap guard fails (exit 3, named), the other still finishes;
    next time the interrupted point is resumed and the failed one rerun from the start."""
    out = tmp_path / "fail"
    args = ("sweep", SCENE, "--param", "contact.max_overlap=[0.1,0.005]", "--set", END,
            "--out", str(out), "--jobs", "2")
    p = dpib(*args, check=False)
    assert p.returncode == 3, p.stdout + p.stderr
    assert "max_overlap=0.005" in p.stderr and "FAILED" in p.stdout
    _, rows = read_summary(out / "summary.csv")
    assert [r["status"] for r in rows][0] == "finished"
    assert rows[1]["status"].startswith("failed:") and "overlap" in rows[1]["status"]
    with h5py.File(out / rows[0]["folder"] / "run.h5", "r+") as f:
        f.attrs["status"] = "interrupted"  # as if Ctrl-C had stopped it at its last checkpoint
    p = dpib(*args, check=False)
    assert p.returncode == 3
    assert "interrupted: resume from its checkpoint" in p.stdout
    assert "rerun from the start" in p.stdout
    _, rows = read_summary(out / "summary.csv")
    assert rows[0]["status"] == "finished" and rows[1]["status"].startswith("failed:")


def test_bad_input_exits_2_naming_the_key(tmp_path, capsys):
    """Unknown key, malformed list, a bad value at one point, a missing scene: exit 2, the
    key or value named, no traceback, nothing run or created."""
    out = tmp_path / "bad"
    cases = [(["--param", "contact.bogus=[1,2]"], "contact.bogus"),
             (["--param", "contact.e_n=[0.5,0.9"], "contact.e_n=[0.5,0.9"),
             (["--param", "contact.e_n=0.5"], "contact.e_n"),
             (["--param", "contact.e_n=[0.5,1.5]"], "contact.e_n = 1.5"),
             (["--param", "contact.e_n=[0.5]", "--set", "contact.e_n=0.3"], "contact.e_n")]
    for extra, named in cases:
        rc = main(["sweep", SCENE, *extra, "--out", str(out)])
        err = capsys.readouterr().err
        assert rc == 2 and named in err and "Traceback" not in err, (extra, err)
    rc = main(["sweep", str(tmp_path / "missing.toml"), "--param", "contact.e_n=[0.5]"])
    assert rc == 2 and "missing.toml" in capsys.readouterr().err
    assert not out.exists()


def test_sweep_files(tmp_path, capsys):
    """scenes/paper/sweep.toml lists the paper's 13 impact speeds (m/s, straight down) with
    unique folders; a sweep file whose scene is missing exits 2 naming it; a sweep file's
    [set] and [param] (sub-tables too) reach every point, --param replaces a file key."""
    paper = tmp_path / "paper"
    paper.mkdir()
    shutil.copy(ROOT / "scenes" / "paper" / "sweep.toml", paper / "sweep.toml")
    rc = main(["sweep", str(paper / "sweep.toml")])
    assert rc == 2 and "impact.toml" in capsys.readouterr().err
    (paper / "impact.toml").write_text("")  # read_spec checks that the scene exists
    spec = sw.build_spec(str(paper / "sweep.toml"))
    (key, values), = spec.params
    assert key == "intruder.velocity"
    speeds = [0, 0.18, 0.24, 0.32, 0.46, 0.56, 0.66, 0.86, 1.16, 1.70, 2.42, 3.12, 4.04]
    assert all(isinstance(v, float) for v in values)  # a number: the speed straight down
    assert np.allclose(values, speeds, rtol=0, atol=1e-12)
    points = sw.make_points(spec)
    assert len({p.folder for p in points}) == 13 and points[1].folder == "velocity=0.18"

    shutil.copy(SCENE, tmp_path / "beads.toml")
    (tmp_path / "grid.toml").write_text(
        'scene = "beads.toml"\n[set]\n"time.end" = 0.002\n'
        '[param.contact]\ne_n = [0.5, 0.9]\nk_n = [100.0, 200.0]\n')
    spec = sw.build_spec(str(tmp_path / "grid.toml"), params=["contact.k_n=[50.0]"])
    points = sw.make_points(spec)
    assert [p.folder for p in points] == ["e_n=0.5__k_n=50.0", "e_n=0.9__k_n=50.0"]
    assert points[1].overrides == ["time.end=0.002", "contact.e_n=0.9", "contact.k_n=50.0"]
    scenes = sw.validate_points(spec, points)
    assert scenes[1].data["contact"]["e_n"] == 0.9 and scenes[1].data["time"]["end"] == 0.002


# ----------------------------------------------------------------------------- intruder branch


def write_impact_run(path, speed, status="finished"):
    """A run.h5 with an /intruder record: free flight at -speed, contact at 10 ms on the
    surface z_s = 0.02 m, constant deceleration to rest in 10 ms, then at rest."""
    R, rho, z_s, g = 0.005, 2500.0, 0.02, 9.81
    m = rho * math.pi * (2 * R) ** 3 / 6
    t = np.linspace(0.0, 0.04, 401)
    tc, ts = 0.01, 0.02
    dec = speed / (ts - tc)
    v = np.where(t < tc, -speed, np.minimum(-speed + dec * (t - tc), 0.0))
    z = np.where(t < tc, -speed * (t - tc),
                 -speed * (np.minimum(t, ts) - tc) + 0.5 * dec * (np.minimum(t, ts) - tc) ** 2)
    pos = np.zeros((t.size, 3))
    pos[:, 2] = z_s + R + z
    vel = np.zeros((t.size, 3))
    vel[:, 2] = v
    fc = np.zeros((t.size, 3))
    fc[:, 2] = np.where(t < tc, 0.0, np.where(t <= ts, m * (dec + g), m * g))
    scene = (f'name = "impact"\n[domain]\nsize = [0.04, 0.04, 0.06]\n[particles]\ndiameter = 5e-4\n'
             f'density = 2500.0\n[intruder]\ndiameter = {2 * R}\ndensity = {rho}\n'
             f'position = [0.02, 0.02, 0.03]\nvelocity = [0.0, 0.0, {-speed}]\n')
    path.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(path, "w") as f:
        f.attrs.update(scene=scene, status=status, steps=400, sim_time=0.04, wall_seconds=1.0,
                       compile_seconds=0.1, bed_surface=z_s)
        f["series/time"] = t
        f["series/kinetic_energy"] = 0.5 * m * v ** 2
        f["series/max_overlap"] = np.zeros_like(t)
        for k, a in (("time", t), ("position", pos), ("velocity", vel), ("force_contact", fc),
                     ("force_fluid", np.zeros_like(fc))):
            f[f"intruder/{k}"] = a
    return tc, ts


def test_summary_and_plots_of_intruder_runs(tmp_path):
    """Reference: the synthetic record's own numbers: v0 = -speed, t_stop = 10 ms after
    contact (to 1e-9 s), final depth = speed * 10 ms / 2 (to 1e-12 m), all in the row
    order of the points; the seven sweep figures are written."""
    spec = sw.SweepSpec(scene=SCENE, params=[("intruder.velocity", [[0.0, 0.0, -0.5], [0.0, 0.0, -1.5]])])
    points = sw.make_points(spec)
    for p, s in zip(points, (0.5, 1.5)):
        write_impact_run(tmp_path / p.folder / "run.h5", s)
    rows, csv_path, plots = sw.write_outputs(points, str(tmp_path), log=lambda *a: None)
    header, got = read_summary(csv_path)
    assert header[:4] == ["point", "intruder.velocity", "folder", "status"]
    assert [r["intruder.velocity"] for r in got] == ["[0.0, 0.0, -0.5]", "[0.0, 0.0, -1.5]"]
    for r, s in zip(rows, (0.5, 1.5)):
        assert r["status"] == "finished" and r["analysis_error"] == ""
        assert abs(r["v0"] + s) < 1e-9
        assert abs(r["t_stop"] - 0.01) < 1e-9
        assert abs(r["final_depth"] - s * 0.01 / 2) < 1e-12
        assert r["final_kinetic_energy"] == 0.0
    assert {Path(q).name for q in plots} == {f"sweep_{n}.png" for n in (
        "z_t", "v_t", "a_plus_g_t", "end_oscillation", "force_ratio", "stopping_time", "final_depth")}
    assert all(Path(q).stat().st_size > 1000 for q in plots)
