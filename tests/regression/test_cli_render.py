"""Rendering, plotting and export through the real command line.

Two tiny runs (300 beads, ~1300 DEM steps, 160 x 120 frames) shared by the module:

- ``rendered``: a scene with ``[render]``, run to t = 0.006 s and then
  ``--resume``d to 0.01 s. Frames expected (the Simulation calls the hook at
  step 0, at every multiple of every_steps and at the end step S):
  floor(S / every) + 1 + (1 if S % every else 0), with every =
  round(render.interval / dt); numbered 0, 1, ... without gaps across the
  resume (the first part's off-schedule end frame is replaced), and the video
  decodes (imageio, ffmpeg) to that many frames of 160 x 120.
- ``plain``: the same scene without ``[render]``, run in a child process that
  then lists the modules it imported: nothing of ``dpib_taichi.render``.
  Its run file feeds ``dpib render`` (skip existing frames, --force redraws),
  ``dpib plot`` (DEM-only: /series PNGs) and ``dpib export``.
"""
import json
import os
import subprocess
import sys

import h5py
import numpy as np
import pytest

from dpib_taichi.cli import main as dpib_main
from tests.support import child_env, dpib, scene_toml, small_bed

SCENE = scene_toml(small_bed("tiny", [0.004, 0.004, 0.008], 300, 0.01, seed=2, diameter_std=2e-5,
                              time=dict(dem_steps_per_collision=10),
                              output=dict(series_interval=0.001, snapshot_interval=0.002)))

RENDER = """
[render]
interval = 0.0015
width = 160
height = 120
colour_by = "speed"
"""

LIST_MODULES = """
import json, sys
from dpib_taichi.cli import main
rc = main(sys.argv[1:])
print(json.dumps({"rc": rc, "render": sorted(m for m in sys.modules if m.startswith("dpib_taichi.render"))}))
"""




@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    d = tmp_path_factory.mktemp("rendered")
    scene = d / "tiny.toml"
    scene.write_text(SCENE + RENDER)
    out = d / "run"
    dpib("run", str(scene), "--out", str(out), "--quiet", "--set", "time.end=0.006")
    first = sorted(p.name for p in (out / "frames").glob("frame_*.png"))
    dpib("run", str(scene), "--out", str(out), "--quiet", "--resume")
    return out, first


@pytest.fixture(scope="module")
def plain(tmp_path_factory):
    d = tmp_path_factory.mktemp("plain")
    scene = d / "tiny.toml"
    scene.write_text(SCENE)
    script = d / "list_modules.py"
    script.write_text(LIST_MODULES)
    out = d / "run"
    p = subprocess.run([sys.executable, str(script), "run", str(scene), "--out", str(out), "--quiet"],
                       capture_output=True, text=True, env=child_env(), cwd=os.getcwd())
    assert p.returncode == 0, p.stderr
    info = json.loads(p.stdout.strip().splitlines()[-1])
    return out / "run.h5", info


def _expected_frames(run_h5):
    with h5py.File(run_h5, "r") as f:
        steps = int(f.attrs["steps"])
        dt = float(f.attrs["derived.dt"])
    every = max(1, int(round(0.0015 / dt)))
    return steps // every + 1 + (1 if steps % every else 0), steps, every


def test_live_frames_count_and_video(rendered):
    import imageio.v2 as iio2
    import imageio.v3 as iio

    out, first = rendered
    n, steps, every = _expected_frames(out / "run.h5")
    frames = sorted((out / "frames").glob("frame_*.png"))
    assert [p.name for p in frames] == [f"frame_{k:06d}.png" for k in range(n)], (steps, every)
    # the first part (to 0.006 s) ended off schedule and wrote one more frame than its on-schedule ones
    assert len(first) < n and first == [p.name for p in frames[: len(first)]]
    assert np.asarray(iio.imread(frames[-1])).shape[:2] == (120, 160)
    video = out / "tiny.mp4"
    if not video.exists():
        video = out / "tiny.gif"
    assert video.exists()
    if video.suffix == ".mp4":
        reader = iio2.get_reader(video, format="FFMPEG")
        got = [np.asarray(f) for f in reader]
        reader.close()
    else:
        got = list(np.asarray(iio.imread(video)))
    assert len(got) == n
    assert got[0].shape[:2] == (120, 160)


def test_no_render_section_imports_no_renderer(plain):
    run_h5, info = plain
    assert info["rc"] == 0
    assert info["render"] == [], info["render"]
    assert not (run_h5.parent / "frames").exists()


def test_offline_render_skips_existing_and_force_redraws(plain, tmp_path):
    run_h5, _ = plain
    out = tmp_path / "r"
    args = ["render", str(run_h5), "--out", str(out), "--width", "160", "--height", "120",
            "--camera", "side", "--colour", "height", "--quiet"]
    assert dpib_main(args) == 0
    with h5py.File(run_h5, "r") as f:
        n_snap = len(f["snapshots"])
    frames = sorted((out / "frames").glob("frame_*.png"))
    assert len(frames) == n_snap
    old = 1_000_000_000
    for p in frames:
        os.utime(p, ns=(old, old))
    assert dpib_main(args) == 0
    assert all(p.stat().st_mtime_ns == old for p in frames)
    assert dpib_main(args + ["--force"]) == 0
    assert all(p.stat().st_mtime_ns != old for p in frames)
    assert list(out.glob("tiny.*")), "no video"
    # --every 2 picks every other snapshot and the last: fewer frames, the extra ones removed
    assert dpib_main(args + ["--every", "2"]) == 0
    assert len(list((out / "frames").glob("frame_*.png"))) == (n_snap + 1) // 2 + (0 if n_snap % 2 else 1)


def test_plot_dem_only_run(plain, tmp_path, capsys):
    run_h5, _ = plain
    assert dpib_main(["plot", str(run_h5), "--out", str(tmp_path)]) == 0
    assert "no /intruder group" in capsys.readouterr().out
    pngs = sorted(p.name for p in tmp_path.glob("*.png"))
    assert pngs == ["series_elastic_energy.png", "series_kinetic_energy.png", "series_max_overlap.png"]


def test_missing_files_exit_2(tmp_path, capsys):
    missing = str(tmp_path / "nope.h5")
    assert dpib_main(["plot", missing]) == 2
    assert dpib_main(["render", missing]) == 2
    assert dpib_main(["export", missing, "--format", "xdmf"]) == 2
    assert capsys.readouterr().err.count("no such") == 3


def test_export_cli(plain, tmp_path):
    import xml.etree.ElementTree as ET

    run_h5, _ = plain
    assert dpib_main(["export", str(run_h5), "--format", "xdmf", "--out", str(tmp_path / "a.xdmf")]) == 0
    ET.parse(tmp_path / "a.xdmf")
    assert dpib_main(["export", str(run_h5), "--format", "lammps-dump", "--out", str(tmp_path / "a.dump")]) == 0
    assert (tmp_path / "a.dump").read_text().startswith("ITEM: TIMESTEP\n0\n")
