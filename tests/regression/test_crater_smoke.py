"""The README's main job (scenes/crater.toml) end to end at a tiny scale, through the command line.

What it checks: the scene prepares its bed on the first run and reuses the cached one
after that; the run writes /intruder with the contact and gas forces apart (docs/runfile.md),
the plots and the video; the intruder starts above the bed and is decelerated by it; and a run
stopped halfway and resumed equals the uninterrupted one bit for bit (one thread; the
checkpoint holds the intruder, its contact history and the IB's last velocity).

The tiny override: the same preparation scene (scenes/crater_bed.toml) in a 24 x 24 x 30 mm box,
6 mm deep, prepared for 30 ms; the same impact scene with a 9 mm intruder (D/h = 3) for 10 ms.
"""

import h5py
import numpy as np
import pytest

from dpib_taichi.scene import toml_text
from tests.support import ROOT, child_env, dpib

TINY = ["--set", "domain.size=[0.024,0.024,0.03]", "--set", "fluid.cells=[8,8,10]",
        "--set", "intruder.diameter=0.009", "--set", "time.end=0.01", "--threads", "1"]



@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("crater")
    bed = toml_text.loads((ROOT / "scenes" / "crater_bed.toml").read_text())
    bed["name"] = "tiny_bed"
    bed["domain"]["size"] = [0.024, 0.024, 0.03]
    bed["particles"]["fill_height"] = 0.006
    bed["fluid"]["cells"] = [8, 8, 10]
    bed["time"]["end"] = 0.03
    (tmp / "tiny_bed.toml").write_text(toml_text.dumps(bed))
    env = child_env(DPIB_BED_CACHE=str(tmp / "beds"))
    args = ["--set", f"particles.prepare={tmp / 'tiny_bed.toml'}", *TINY]
    out = tmp / "full"
    first = dpib("run", "scenes/crater.toml", "--out", str(out), *args, env=env)
    return tmp, env, args, out, first


def test_crater_run_writes_forces_apart_plots_and_video(setup):
    tmp, env, args, out, first = setup
    assert "preparing the bed" in first.stdout
    beds = list((tmp / "beds").glob("tiny_bed-*/bed.h5"))
    assert len(beds) == 1
    with h5py.File(out / "run.h5", "r") as f:
        assert f.attrs["status"] == "finished"
        g = f["intruder"]
        for k in ("time", "position", "velocity", "force_contact", "force_fluid"):
            assert k in g, k
        n = g["time"].shape[0]
        assert g["force_contact"].shape == (n, 3) and g["force_fluid"].shape == (n, 3)
        z = np.asarray(g["position"])[:, 2]
        vz = np.asarray(g["velocity"])[:, 2]
        fc = np.asarray(g["force_contact"])[:, 2]
        surface = float(f.attrs["bed_surface"])
        r = 0.5 * 0.009
    assert z[0] - r > surface  # starts above the bed
    assert np.any(fc > 0.0)  # hits it
    assert vz[-1] > vz[0]  # and is slowed down (it started at -1 m/s)
    for name in ("z_t.png", "v_t.png", "a_plus_g_t.png", "forces_t.png"):
        assert (out / "plots" / name).stat().st_size > 0
    assert (out / "crater.mp4").exists() or (out / "crater.gif").exists()


def test_second_run_reuses_the_bed_and_resume_is_bit_exact(setup):
    tmp, env, args, out, _ = setup
    half = tmp / "half"
    p = dpib("run", "scenes/crater.toml", "--out", str(half), *args, "--set", "time.end=0.005", env=env)
    assert "preparing the bed" not in p.stdout
    dpib("run", "scenes/crater.toml", "--out", str(half), *args, "--resume", env=env)
    with h5py.File(out / "run.h5", "r") as a, h5py.File(half / "run.h5", "r") as b:
        assert b.attrs["status"] == "finished"
        for k in a["intruder"]:
            assert np.array_equal(a["intruder"][k][...], b["intruder"][k][...]), k
        for k in a["checkpoint"]:
            assert np.array_equal(a["checkpoint"][k][...], b["checkpoint"][k][...]), k


def test_run_that_ends_before_contact_plots_its_series(setup):
    """A run that stops before the intruder reaches the bed (0.2 ms; the gap of 0.5 mm closes at
    1 m/s in 0.5 ms) has no first contact, so no intruder plots (their clock starts there): `dpib
    run` and `dpib plot` say so and plot the /series diagnostics, exit 0, no traceback."""
    tmp, env, args, _, _ = setup
    early = tmp / "early"
    p = dpib("run", "scenes/crater.toml", "--out", str(early), *args, "--set", "time.end=0.0002", env=env)
    assert "Traceback" not in p.stderr
    assert "no intruder plots" in p.stdout and "never reaches the bed surface" in p.stdout
    assert (early / "plots" / "series_kinetic_energy.png").stat().st_size > 0
    assert not (early / "plots" / "z_t.png").exists()
    q = dpib("plot", str(early / "run.h5"), "--out", str(tmp / "early_plots"), env=env)
    assert "Traceback" not in q.stderr and "no intruder plots" in q.stdout
    assert (tmp / "early_plots" / "series_kinetic_energy.png").stat().st_size > 0
