"""Run control through the real command line: resume bit for bit, SIGKILL, SIGINT, failures.

Reference: the run N steps + `--resume` N steps must equal 2N steps in one
run, bit for bit on the CPU with one thread (docs/runfile.md: the checkpoint
holds the full state, contact history included). A run killed with SIGKILL
leaves a readable run.h5 (copy-and-rename flushes) that `--resume` completes.
"""
import os
import random
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest
from tests.support import child_env, dpib, scene_toml, small_bed

def resume_scene(count, end, ckpt):
    """300-ish beads settling in a 4 x 4 x 8 mm box, reordered every 50 steps, checkpoints every
    ``ckpt`` s."""
    return scene_toml(small_bed("resume", [0.004, 0.004, 0.008], count, end, seed=2, diameter_std=2e-5,
                                time=dict(dem_steps_per_collision=10, reorder_steps=50),
                                output=dict(series_interval=0.001, snapshot_interval=0.005,
                                            checkpoint_interval=ckpt)))



@pytest.fixture(scope="module")
def scene_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("scene") / "resume.toml"
    path.write_text(resume_scene(count=300, end=0.02, ckpt=0.005))
    return path


def read_all(path):
    with h5py.File(path, "r") as f:
        series = {k: np.asarray(v) for k, v in f["series"].items()}
        ck = {k: np.asarray(v) for k, v in f["checkpoint"].items()}
        snaps = sorted(f["snapshots"].keys())
        status = f.attrs["status"]
    return series, ck, snaps, status


def read_snapshots(path):
    """{snapshot name: (time, {dataset: array})} of the particle snapshots."""
    with h5py.File(path, "r") as f:
        return {name: (float(g.attrs["time"]), {k: np.asarray(v) for k, v in g["particles"].items()})
                for name, g in f["snapshots"].items()}


@pytest.fixture(scope="module")
def reference(scene_file, tmp_path_factory):
    out = tmp_path_factory.mktemp("ref")
    dpib("run", str(scene_file), "--out", str(out), "--threads", "1", "--quiet")
    return (*read_all(out / "run.h5"), out / "run.h5")


def reference_path(reference):
    return reference[4]


def test_resume_equals_uninterrupted(scene_file, reference, tmp_path):
    """N steps, stop, --resume for N more == 2N steps: every series row, every snapshot (time and
    particle datasets) and the checkpoint equal, bit for bit."""
    dpib("run", str(scene_file), "--out", str(tmp_path), "--threads", "1", "--quiet", "--set", "time.end=0.01")
    dpib("run", str(scene_file), "--out", str(tmp_path), "--threads", "1", "--quiet", "--resume")
    series, ck, snaps, status = read_all(tmp_path / "run.h5")
    ref_series, ref_ck, ref_snaps, _, _ = reference
    assert status == "finished"
    assert snaps == ref_snaps
    for k in ref_series:
        assert np.array_equal(series[k], ref_series[k]), k
    for k in ref_ck:
        assert np.array_equal(ck[k], ref_ck[k]), k
    got, ref = read_snapshots(tmp_path / "run.h5"), read_snapshots(reference_path(reference))
    for name, (t, arrays) in ref.items():
        assert got[name][0] == t, name
        assert set(got[name][1]) == set(arrays), name
        for k, a in arrays.items():
            assert np.array_equal(got[name][1][k], a), (name, k)


def test_resume_under_mixed_precision_equals_uninterrupted(scene_file, tmp_path):
    """time.precision = "mixed" (f32 velocities, forces and histories in the checkpoint): N steps,
    stop, --resume for N more == 2N steps, every series row and checkpoint array bit for bit; the
    checkpoint keeps each array in its field's type (v, f, hist_dt float32; x, mass float64)."""
    mixed = ("--threads", "1", "--quiet", "--set", "time.precision=mixed")
    dpib("run", str(scene_file), "--out", str(tmp_path / "ref"), *mixed)
    dpib("run", str(scene_file), "--out", str(tmp_path / "run"), *mixed, "--set", "time.end=0.01")
    dpib("run", str(scene_file), "--out", str(tmp_path / "run"), *mixed, "--resume")
    series, ck, snaps, status = read_all(tmp_path / "run" / "run.h5")
    ref_series, ref_ck, ref_snaps, _ = read_all(tmp_path / "ref" / "run.h5")
    assert status == "finished" and snaps == ref_snaps
    for k in ref_series:
        assert np.array_equal(series[k], ref_series[k]), k
    for k in ref_ck:
        assert np.array_equal(ck[k], ref_ck[k]) and ck[k].dtype == ref_ck[k].dtype, k
    assert {ck[k].dtype for k in ("v", "w", "vp", "wp", "f", "t", "hist_dt_held", "wall_dt_held")} == {np.dtype(np.float32)}
    assert {ck[k].dtype for k in ("x", "radius", "mass")} == {np.dtype(np.float64)}


def test_sigkill_leaves_readable_file_and_resume_completes(scene_file, reference, tmp_path):
    """Kill -9 at a random moment (3 times); run.h5 opens each time and --resume finishes the run.

    The resumed result equals the uninterrupted reference bit for bit (one thread).
    """
    rng = random.Random(11)
    env = child_env()
    mid_run = 0
    for attempt in range(3):
        out = tmp_path / f"kill{attempt}"
        proc = subprocess.Popen([sys.executable, "-m", "dpib_taichi", "run", str(scene_file), "--out", str(out),
                                 "--threads", "1", "--quiet", "--set", "output.checkpoint_interval=0.001"],
                                env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        # wait until the run file exists, then kill at a random moment of the stepping
        t0 = time.time()
        while not (out / "run.h5").exists() and time.time() - t0 < 60:
            time.sleep(0.05)
        time.sleep(rng.uniform(0.1, 1.5))
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        with h5py.File(out / "run.h5", "r") as f:  # must open
            status = f.attrs["status"]
            assert "series" in f and "checkpoint" in f
        if status == "finished":
            continue
        assert status == "running"
        mid_run += 1
        dpib("run", str(scene_file), "--out", str(out), "--threads", "1", "--quiet", "--resume",
             "--set", "output.checkpoint_interval=0.001")
        series, ck, _, status = read_all(out / "run.h5")
        assert status == "finished"
        for k in ("x", "v", "w", "hist_n", "hist_dt_held", "hist_pid_held"):
            assert np.array_equal(ck[k], reference[1][k]), k
        for k in reference[0]:
            assert np.array_equal(series[k], reference[0][k]), k
    # a kill that came after the end tested nothing: the run must be long enough for this machine
    assert mid_run >= 1, "no kill landed while the run was stepping (it finished first every time)"


def test_sigint_stops_with_checkpoint(scene_file, tmp_path):
    """Ctrl-C: exit code 130, status "interrupted", a checkpoint at the stop (resuming from a
    checkpoint is tested above)."""
    env = child_env()
    proc = subprocess.Popen([sys.executable, "-m", "dpib_taichi", "run", str(scene_file), "--out", str(tmp_path),
                             "--threads", "1", "--quiet", "--set", "time.end=1.0"],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    t0 = time.time()
    while not (tmp_path / "run.h5").exists() and time.time() - t0 < 60:
        time.sleep(0.05)
    time.sleep(1.0)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    with h5py.File(tmp_path / "run.h5", "r") as f:
        assert f.attrs["status"] == "interrupted"
        assert int(f["checkpoint/step"][()]) == int(f.attrs["steps"]) > 0


def test_guard_failure_keeps_checkpoint(tmp_path):
    """An overlap beyond the limit stops the run: exit 3, status "failed: ...", the message names
    the bead, step and time, and the last good checkpoint is kept.

    Two beads fired at each other at 5 m/s with k_n = 100 N/m overlap far
    beyond 10% of a diameter (v sqrt(m_eff/k_n) = 0.14 mm = 29% of d).
    """
    scene = tmp_path / "crash.toml"
    scene.write_text("""
[domain]
size = [0.004, 0.004, 0.004]
gravity = [0.0, 0.0, 0.0]
[particles]
diameter = 5e-4
density = 2500.0
positions = [[0.0012, 0.002, 0.002], [0.0028, 0.002, 0.002]]
velocities = [[5.0, 0.0, 0.0], [-5.0, 0.0, 0.0]]
[contact]
k_n = 100.0
e_n = 0.9
e_t = 0.33
friction = 0.1
[time]
end = 0.001
[output]
checkpoint_interval = 5e-5
""")
    p = dpib("run", str(scene), "--out", str(tmp_path / "out"), "--quiet", check=False)
    assert p.returncode == 3, p.stderr
    assert "overlap beyond contact.max_overlap" in p.stderr and "step" in p.stderr and "bead" in p.stderr
    assert "Traceback" not in p.stderr
    with h5py.File(tmp_path / "out" / "run.h5", "r") as f:
        assert f.attrs["status"].startswith("failed: overlap")
        ck_step = int(f["checkpoint/step"][()])
        assert 0 < ck_step < int(f.attrs["steps"])


def test_failure_in_the_initial_state_leaves_a_run_file(tmp_path):
    """Beads that overlap by 20% of a diameter in the given positions (limit 10%) fail the first
    guard, before any step: exit 3, and run.h5 still records it (status "failed: overlap ... in
    the initial state", the state as snapshot 0, no checkpoint: there is no good state), and
    --resume then refuses with exit 2 (no checkpoint to resume from)."""
    scene = tmp_path / "overlap.toml"
    scene.write_text("""
[domain]
size = [0.004, 0.004, 0.004]
gravity = [0.0, 0.0, 0.0]
[particles]
diameter = 5e-4
density = 2500.0
positions = [[0.0016, 0.002, 0.002], [0.0020, 0.002, 0.002]]
[contact]
k_n = 100.0
e_n = 0.9
e_t = 0.33
friction = 0.1
[time]
end = 0.001
""")
    out = tmp_path / "out"
    p = dpib("run", str(scene), "--out", str(out), "--quiet", check=False)
    assert p.returncode == 3, p.stderr
    assert "in the initial state" in p.stderr and "at step 0," in p.stderr and "Traceback" not in p.stderr
    with h5py.File(out / "run.h5", "r") as f:
        assert f.attrs["status"].startswith("failed: overlap beyond contact.max_overlap")
        assert "checkpoint" not in f
        x = np.asarray(f["snapshots/000000/particles/position"])
        assert np.allclose(x[:, 0], [0.0016, 0.0020])
    p = dpib("run", str(scene), "--out", str(out), "--quiet", "--resume", check=False)
    assert p.returncode == 2 and "no checkpoint" in p.stderr, p.stderr


def test_ctrl_c_before_stepping_exits_cleanly_and_keeps_the_old_file(scene_file, tmp_path, monkeypatch, capsys):
    """Ctrl-C while the model is built (compiling) gives exit 130 and a one-line message, no
    traceback; under --force an earlier run.h5 is left byte for byte as it was (it is replaced
    at the new run's first write), and a fresh folder gets no run file."""
    import dpib_taichi.model
    from dpib_taichi import cli

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(dpib_taichi.model, "build", interrupted)
    arch = ["--arch", os.environ.get("DPIB_TEST_ARCH", "cpu")]  # the worker's Taichi as conftest set it up
    fresh = tmp_path / "fresh"
    assert cli.main(["run", str(scene_file), "--out", str(fresh), "--quiet", *arch]) == 130
    assert "interrupted before the run began stepping" in capsys.readouterr().err
    assert not (fresh / "run.h5").exists()
    old = tmp_path / "old"
    old.mkdir()
    with h5py.File(old / "run.h5", "w") as f:
        f.attrs["status"] = "finished"
    before = (old / "run.h5").read_bytes()
    assert cli.main(["run", str(scene_file), "--out", str(old), "--quiet", "--force", *arch]) == 130
    assert (old / "run.h5").read_bytes() == before
    # Ctrl-C in a bed preparation stops the run that asked for the bed the same way, and
    # leaves no bed in the cache (only the lock file of the preparation)
    from dpib_taichi import runner
    from dpib_taichi.errors import Interrupted

    def prep_interrupted(*a, **k):
        raise Interrupted("interrupted at step 1")

    monkeypatch.setattr(runner, "prepare_bed", prep_interrupted)
    monkeypatch.setenv("DPIB_BED_CACHE", str(tmp_path / "beds"))
    with pytest.raises(KeyboardInterrupt):
        runner.ensure_bed(str(scene_file))
    assert [p.suffix for p in (tmp_path / "beds").iterdir()] == [".lock"]


def test_a_stopped_bed_preparation_is_continued(scene_file, reference, tmp_path, monkeypatch):
    """A bed preparation stopped half way (its folder ``<bed>.partial`` holds a run file with a
    checkpoint at 0.01 s of 0.02 s) is continued by the next ensure_bed, not started again: the
    bed's beads are the uninterrupted run's last snapshot bit for bit (the resume promise), the
    partial folder becomes the bed's folder, and a second call finds the bed."""
    from dpib_taichi import bedcache, runner
    from dpib_taichi.scene.load import load_scene

    monkeypatch.setenv("DPIB_BED_CACHE", str(tmp_path / "beds"))
    bed = bedcache.bed_path(load_scene(str(scene_file)))
    partial = os.path.dirname(bed) + ".partial"
    dpib("run", str(scene_file), "--out", partial, "--threads", "1", "--quiet", "--set", "time.end=0.01")
    said = []
    arch = os.environ.get("DPIB_TEST_ARCH", "cpu")  # the worker's Taichi as conftest set it up
    assert runner.ensure_bed(str(scene_file), arch=arch, log=said.append) == bed
    assert "continuing the stopped preparation" in said[0], said
    assert not os.path.exists(partial)
    last = max(read_snapshots(reference_path(reference)).values(), key=lambda s: s[0])[1]
    with h5py.File(bed, "r") as f:
        got = {k: np.asarray(v) for k, v in f["snapshots/000000/particles"].items()}
        assert f.attrs["beads"] == len(last["radius"])
    for k in ("position", "velocity", "angular_velocity", "radius"):
        assert np.array_equal(got[k], last[k]), k
    assert runner.ensure_bed(str(scene_file), arch=arch, log=said.append) == bed and len(said) == 1


def test_run_scene_from_python_gives_the_command_lines_run(scene_file, reference, tmp_path):
    """The library's driver, as a Python user calls it (README, "From Python"), writes the run
    file the command line writes: the bead snapshots equal the reference's bit for bit (the DEM's
    sums have a fixed order, so the thread count does not change them); it refuses to overwrite
    the finished run without force, naming the file, and replaces it with force."""
    from dpib_taichi.errors import UsageError
    from dpib_taichi.runner import run_scene

    arch = os.environ.get("DPIB_TEST_ARCH", "cpu")  # the worker's Taichi as conftest set it up
    path = run_scene(scene_file, tmp_path / "py", overrides=["time.end=0.01"], arch=arch, quiet=True)
    assert path == os.path.join(tmp_path / "py", "run.h5")
    with h5py.File(path, "r") as f:
        assert f.attrs["status"] == "finished"
        steps = int(f.attrs["steps"])
    got, ref = read_snapshots(path), read_snapshots(reference_path(reference))
    common = sorted(set(got) & set(ref))  # the start and the scheduled snapshots before t = 0.01 s
    assert len(common) >= 2, (sorted(got), sorted(ref))
    for name in common:
        assert got[name][0] == ref[name][0], name
        for k, a in got[name][1].items():
            assert np.array_equal(a, ref[name][1][k]), (name, k)
    with pytest.raises(UsageError, match="run.h5 exists; refusing to overwrite"):
        run_scene(scene_file, tmp_path / "py", overrides=["time.end=0.01"], arch=arch, quiet=True)
    run_scene(scene_file, tmp_path / "py", overrides=["time.end=0.005"], arch=arch, quiet=True, force=True)
    with h5py.File(path, "r") as f:
        assert f.attrs["status"] == "finished" and abs(int(f.attrs["steps"]) - steps / 2) <= 1


def test_resume_refuses_a_checkpoint_of_another_layout(reference, scene_file, tmp_path):
    """A checkpoint without a field this version restores (here the beads' predicted angular
    velocities, as a run file of another layout would be): --resume exits 2 naming the field,
    and the run folder is left byte for byte (refused before it is truncated)."""
    import shutil
    out = tmp_path / "out"
    shutil.copytree(os.path.dirname(reference[-1]), out)  # the run folder: run.h5, snapshots/, checkpoint.h5
    with h5py.File(out / "checkpoint.h5", "a") as f:
        del f["wp"]
    before = {q: q.read_bytes() for q in out.rglob("*.h5")}
    p = dpib("run", str(scene_file), "--out", str(out), "--threads", "1", "--quiet", "--resume",
             "--set", "time.end=0.03", check=False)
    assert p.returncode == 2, p.stderr
    assert "lacks wp" in p.stderr and "Traceback" not in p.stderr, p.stderr
    assert {q: q.read_bytes() for q in out.rglob("*.h5")} == before


def test_a_checkpoint_of_the_all_slots_layout_resumes_bit_for_bit(scene_file, reference, tmp_path):
    """A run checkpointed by the earlier version, whose checkpoint held every history slot of
    every bead (hist_pid (n, S), hist_dt (n, S, 3), wall_dt (n, 6, 3), by pid), resumes under
    this one (physics/dem/state.py from_full_layout) and ends as the uninterrupted run, bit for
    bit: its checkpoint here is this version's, rewritten in the earlier layout."""
    dpib("run", str(scene_file), "--out", str(tmp_path), "--threads", "1", "--quiet", "--set", "time.end=0.01")
    ck_path = tmp_path / "checkpoint.h5"
    with h5py.File(ck_path, "a") as f:
        hist_n = f["hist_n"][()]
        S = 16  # the scene's contact.slots (the default)
        used = np.arange(S)[None, :] < hist_n[:, None]
        hist_pid = np.full((len(hist_n), S), -1, np.int32)
        hist_pid[used] = f["hist_pid_held"][()]
        hist_dt = np.zeros((len(hist_n), S, 3), f["hist_dt_held"].dtype)
        hist_dt[used] = f["hist_dt_held"][()]
        wall_dt = np.zeros((len(hist_n), 6, 3), f["wall_dt_held"].dtype)
        held = f["wall_held"][()]
        wall_dt[held[:, 0], held[:, 1]] = f["wall_dt_held"][()]
        assert used.any() and held.shape[0] > 0  # the layouts differ in this checkpoint
        for k in ("hist_pid_held", "hist_dt_held", "wall_held", "wall_dt_held", "energy_ref"):
            del f[k]
        f["hist_pid"], f["hist_dt"], f["wall_dt"] = hist_pid, hist_dt, wall_dt
    dpib("run", str(scene_file), "--out", str(tmp_path), "--threads", "1", "--quiet", "--resume")
    series, ck, snaps, status = read_all(tmp_path / "run.h5")
    ref_series, ref_ck, ref_snaps, _, _ = reference
    assert status == "finished" and snaps == ref_snaps
    for k in ref_series:
        assert np.array_equal(series[k], ref_series[k]), k
    for k in ref_ck:  # (the energy guard's reference, which the earlier layout lacked, is taken anew)
        if k != "energy_ref":
            assert np.array_equal(ck[k], ref_ck[k]), k
