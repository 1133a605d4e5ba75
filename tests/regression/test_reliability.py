"""What batch machines do to runs, through the real command line: SIGTERM, a full disk, two runs
in one folder, impossible sizes, bad output paths; and the memory estimate against what the
model allocates.

References: a run stopped by SIGTERM and resumed equals one uninterrupted run of the same
length bit for bit (CPU, one thread: the checkpoint holds the full state); every refusal exits
with the documented code (README: 2 bad input, nothing run; 3 the run failed; 143 SIGTERM)
and no traceback; the memory estimate of `dpib check` equals the bytes of every Taichi field
and ndarray the model allocates, exactly (both are read from the same field tables).
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest

from tests.support import child_env, dpib

SCENE = """
name = "reliability"
[domain]
size = [0.004, 0.004, 0.008]
[particles]
diameter = 5e-4
diameter_std = 2e-5
density = 2500.0
count = 300
seed = 2
[contact]
k_n = 100.0
e_n = 0.5
e_t = 0.33
friction = 0.1
[time]
end = 1.0
dem_steps_per_collision = 10
reorder_steps = 50
[output]
series_interval = 0.001
snapshot_interval = 0.005
checkpoint_interval = 0.001
"""


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("scene") / "reliability.toml"
    path.write_text(SCENE)
    return path


def start(scene_file, out, *extra):
    """`dpib run` in the background (one thread), once its run file exists (its first flush)."""
    proc = subprocess.Popen([sys.executable, "-m", "dpib_taichi", "run", str(scene_file), "--out", str(out),
                             "--threads", "1", "--quiet", *extra], env=child_env(),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    t0 = time.time()
    while not (out / "run.h5").exists() and time.time() - t0 < 120:
        assert proc.poll() is None, proc.communicate()[1]
        time.sleep(0.05)
    return proc


def read_all(path):
    with h5py.File(path, "r") as f:
        series = {k: np.asarray(v) for k, v in f["series"].items()}
        ck = {k: np.asarray(v) for k, v in f["checkpoint"].items()}
        return series, ck, dict(f.attrs)


def test_sigterm_stops_at_a_checkpoint_lock_refuses_a_second_run_and_resume_is_bit_for_bit(scene_file, tmp_path):
    """SIGTERM (what Slurm, PBS, Kubernetes send): exit 143, status "interrupted", checkpoint at the
    stop; a second run into the folder meanwhile (with --force, without, with --resume) is refused
    at once, exit 2, naming the first run's pid, and the first goes on; after the first has ended its lock file stays
    (its pid gone) and does not block the resume; resumed to t_end the run equals an uninterrupted
    run to t_end bit for bit (every /series column and the checkpoint)."""
    out = tmp_path / "run"
    proc = start(scene_file, out)
    for extra in (["--force"], [], ["--resume"]):
        second = dpib("run", str(scene_file), "--out", str(out), "--threads", "1", "--quiet", *extra, check=False)
        assert second.returncode == 2, (extra, second.stderr)
        assert f"pid {proc.pid}" in second.stderr and "another run is using this folder" in second.stderr, extra
        assert "Traceback" not in second.stderr
    assert proc.poll() is None  # the first run is not disturbed
    time.sleep(0.5)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err
    assert "Traceback" not in err
    series, ck, attrs = read_all(out / "run.h5")
    assert attrs["status"] == "interrupted"
    stop = int(attrs["steps"])
    assert int(ck["step"]) == stop > 0
    assert str(proc.pid) in (out / ".dpib.lock").read_text()  # left behind: must not block
    # at least 0.01 s: the estimate below is checked on a folder whose size does not hang on when
    # the signal came (at 0.0038 s the estimated HDF5 headers alone put it 26% above the size)
    t_end = max(round(float(attrs["sim_time"]) + 0.003, 4), 0.01)
    dpib("run", str(scene_file), "--out", str(out), "--threads", "1", "--quiet", "--resume",
         "--set", f"time.end={t_end}")
    ref = tmp_path / "ref"
    dpib("run", str(scene_file), "--out", str(ref), "--threads", "1", "--quiet", "--set", f"time.end={t_end}")
    got, ref_got = read_all(out / "run.h5"), read_all(ref / "run.h5")
    assert got[2]["status"] == ref_got[2]["status"] == "finished"
    assert int(got[2]["steps"]) == int(ref_got[2]["steps"]) > stop
    for k in ref_got[0]:
        assert np.array_equal(got[0][k], ref_got[0][k]), k
    for k in ref_got[1]:
        assert np.array_equal(got[1][k], ref_got[1][k]), k
    # the estimate that `dpib run` checks against the free space (output/space.py) is of the run
    # folder's size (run.h5, snapshots/, checkpoint.h5), on the safe side: at least the size, at most
    # 25% more (HDF5 headers are estimated)
    from dpib_taichi.output.runfile import run_folder_bytes
    from dpib_taichi.output.space import output_bytes
    from dpib_taichi.scene.load import load_scene
    est = output_bytes(load_scene(str(scene_file), [f"time.end={t_end}"], place=False))["run_file"]
    size = run_folder_bytes(str(ref / "run.h5"))
    assert size <= est <= 1.25 * size, (est, size)


def test_sigterm_to_a_sweep_stops_its_points_and_the_rerun_resumes_them(scene_file, tmp_path):
    """`dpib sweep` on SIGTERM: its running point gets SIGTERM, checkpoints (status "interrupted"),
    the sweep exits 143; the same sweep run again resumes the point from its checkpoint."""
    out = tmp_path / "sweep"
    args = ["sweep", str(scene_file), "--param", "contact.e_n=[0.5]", "--out", str(out), "--threads", "1"]
    proc = subprocess.Popen([sys.executable, "-m", "dpib_taichi", *args, "--quiet"], env=child_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    run = out / "e_n=0.5" / "run.h5"
    t0 = time.time()
    while not run.exists() and time.time() - t0 < 120:
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    time.sleep(0.5)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err
    assert "Traceback" not in err
    with h5py.File(run, "r") as f:
        assert f.attrs["status"] == "interrupted"
        t_stop = float(f.attrs["sim_time"])
    p = dpib(*args, "--set", f"time.end={round(t_stop + 0.002, 4)}")
    assert "interrupted: resume from its checkpoint" in p.stdout, p.stdout
    with h5py.File(run, "r") as f:
        assert f.attrs["status"] == "finished"


def test_a_write_failure_is_a_run_failure_with_the_reason_and_the_run_file_resumes(scene_file, tmp_path):
    """Writes that fail (a file size limit, ulimit -f, set in the child with SIGXFSZ ignored, so
    writes fail with EFBIG as on a full disk they fail with ENOSPC; no root needed): exit 3, the
    reason and the time in the message, no traceback and no crash; the run file stays readable
    with its last checkpoint, and --resume (without the limit) finishes the run. No file of the run
    folder grows past its first flush but run.h5 (rows), so the limit is set for a resume, between
    run.h5's size and the checkpoint file's: the resume's first flush (run.h5 alone) passes, its
    first checkpoint does not. (1,200 beads in a box twice as wide: a checkpoint of 300 beads,
    the contact histories stored only where held, is about as small as run.h5.)"""
    out = tmp_path / "full"
    args = ["run", str(scene_file), "--out", str(out), "--threads", "1", "--quiet",
            "--set", "output.snapshot_interval=0.001", "--set", "particles.count=1200",
            "--set", "domain.size=[0.008, 0.008, 0.008]"]
    dpib(*args, "--set", "time.end=0.005")
    small, ck_size = (out / "run.h5").stat().st_size, (out / "checkpoint.h5").stat().st_size
    limit = (small + ck_size) // 2
    assert small + (1 << 16) < limit < ck_size, (small, ck_size)  # run.h5 fits with FLUSH_SLACK
    code = ("import resource, signal, sys; signal.signal(signal.SIGXFSZ, signal.SIG_IGN); "
            f"resource.setrlimit(resource.RLIMIT_FSIZE, ({limit}, {limit})); "
            "from dpib_taichi.cli import main; sys.exit(main(sys.argv[1:]))")
    p = subprocess.run([sys.executable, "-c", code, *args, "--resume", "--set", "time.end=0.02"], env=child_env(),
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 3, p.stderr
    assert "file too large writing" in p.stderr and "at t = " in p.stderr
    assert "Traceback" not in p.stderr
    with h5py.File(out / "run.h5", "r") as f:
        assert "checkpoint" in f and int(f["checkpoint/step"][()]) >= 0
        assert f.attrs["status"] in ("running",) or str(f.attrs["status"]).startswith("failed: file too large")
    assert not [q.name for q in out.rglob("*.tmp")]
    dpib(*args, "--resume", "--set", "time.end=0.02")
    with h5py.File(out / "run.h5", "r") as f:
        assert f.attrs["status"] == "finished"
        assert sorted(f["snapshots"]) == sorted(q.stem for q in (out / "snapshots").iterdir())


def test_a_failed_write_in_the_writing_process_keeps_the_run_file(tmp_path, monkeypatch):
    """The flush's HDF5 writes run in a child process: an error there (ENOSPC), or the child dying
    (killed, as HDF5 may crash after write errors), is an OutputError naming the reason; run.h5 is left
    as the previous flush wrote it and the copy is removed. No Taichi in this test."""
    from dpib_taichi.errors import OutputError
    from dpib_taichi.output import runfile
    path = str(tmp_path / "run.h5")
    w = runfile.RunWriter(path, dict(scene="x"))
    w.add_row("series", dict(time=0.0, step=0))
    w.flush(dict(x=np.zeros((4, 3))), dict(sim_time=0.0))
    before = open(path, "rb").read()

    def enospc(*a):
        raise OSError(28, "No space left on device")

    def crash(*a):  # (SIGKILL, not SIGSEGV: the test runner's fault handler would report the latter)
        os.kill(os.getpid(), signal.SIGKILL)

    for bad, reason in ((enospc, "no space left on device"), (crash, r"died \(SIGKILL\)")):
        monkeypatch.setattr(runfile.RunWriter, "_write", bad)
        w.add_row("series", dict(time=1.0, step=1))
        with pytest.raises(OutputError, match=reason) as exc:
            w.flush(dict(x=np.ones((4, 3))), dict(sim_time=1.0))
        assert "at t = 1 s" in str(exc.value)
        assert open(path, "rb").read() == before
        assert not os.path.exists(path + ".tmp")
    monkeypatch.undo()
    w.flush(dict(x=np.ones((4, 3))), dict(sim_time=1.0))  # the buffered rows are still there
    with h5py.File(path, "r") as f:
        assert list(f["series/step"][()]) == [0, 1, 1]


def test_no_room_for_the_flush_or_the_run_is_refused_naming_both_figures(scene_file, tmp_path, monkeypatch):
    """Free space (statvfs) below what a flush needs: OutputError before anything is written; below
    the run's estimated output (output.space): refused at start, exit 2, naming both figures."""
    from dpib_taichi.errors import OutputError
    from dpib_taichi.output import runfile, space
    path = str(tmp_path / "run.h5")
    w = runfile.RunWriter(path, dict(scene="x"))
    monkeypatch.setattr(runfile, "free_bytes", lambda folder: 1000)
    w.add_row("series", dict(time=0.0, step=0))
    with pytest.raises(OutputError, match="no space left on device writing .* MiB free"):
        w.flush(None, dict(sim_time=0.0))
    assert not os.path.exists(path) and not os.path.exists(path + ".tmp")
    from dpib_taichi.scene.load import load_scene
    sc = load_scene(str(scene_file), place=False)
    est = space.output_bytes(sc)
    # 300 beads, 201 snapshots of 10 f64 each; at a flush a second checkpoint and a copy of run.h5
    assert est["run_file"] == est["snapshots"] + est["run_h5"] + est["checkpoint"]
    assert est["peak"] == est["run_file"] + est["checkpoint"] + est["run_h5"] and est["snapshots"] > 201 * 300 * 80
    monkeypatch.setattr(space, "free_bytes", lambda folder: est["total"] // 2)
    from dpib_taichi.errors import UsageError
    with pytest.raises(UsageError, match=r"needs about .* MiB .* but the disk has .* MiB free"):
        space.check_room(sc, str(tmp_path), path)


def test_impossible_sizes_are_refused_at_load_in_about_a_second(tmp_path):
    """2e9 beads in a 2 m box: exit 2 in well under the 120 s a placement would take, naming the
    memory estimate, this machine's memory and the keys to change; 1e5 beads in a 1 mm box: more
    than the densest packing holds. Nothing is written."""
    huge = tmp_path / "huge.toml"
    huge.write_text(SCENE.replace("count = 300", "count = 2000000000")
                    .replace("size = [0.004, 0.004, 0.008]", "size = [2.0, 2.0, 2.0]"))
    t0 = time.time()
    p = dpib("run", str(huge), "--out", str(tmp_path / "out"), check=False)
    assert time.time() - t0 < 30
    assert p.returncode == 2, p.stderr
    assert "GiB of memory" in p.stderr and "machine" in p.stderr and "particles.count" in p.stderr
    assert "at most 134217727 beads" in p.stderr
    assert "Traceback" not in p.stderr
    assert not (tmp_path / "out").exists()
    dense = tmp_path / "dense.toml"
    dense.write_text(SCENE.replace("count = 300", "count = 100000")
                     .replace("size = [0.004, 0.004, 0.008]", "size = [0.001, 0.001, 0.001]"))
    p = dpib("check", str(dense), check=False)
    assert p.returncode == 2 and "densest packing" in p.stderr and "domain.size" in p.stderr


def test_the_memory_limit_names_the_estimate_the_limit_and_the_keys(monkeypatch):
    """With a machine of 0.5 MiB (machine.memory_limit patched) a 300-bead scene (0.75 MiB) is refused
    by the loader: the estimate, the limit and the keys to change are in the message."""
    from dpib_taichi import machine
    from dpib_taichi.errors import SceneError
    from dpib_taichi.scene.load import load_scene
    monkeypatch.setattr(machine, "memory_limit", lambda: (2 ** 19, "this machine's memory"))
    with pytest.raises(SceneError) as exc:
        load_scene(text=SCENE, place=False)
    msg = str(exc.value)
    assert "GiB of memory (DEM" in msg and "this machine's memory (0.0004883 GiB)" in msg
    assert "particles.count" in msg and 'time.precision = "f32"' in msg
    load_scene(text=SCENE, place=False, limits=False)  # a scene for another machine (a Dask sweep)


def test_bad_output_paths_are_refused_before_any_compile(scene_file, tmp_path):
    """--out under a regular file, or in a folder without write permission: exit 2 with the path
    and the reason, no traceback."""
    blocker = tmp_path / "file"
    blocker.write_text("x")
    p = dpib("run", str(scene_file), "--out", str(blocker / "sub" / "out"), check=False)
    assert p.returncode == 2, p.stderr
    assert f"{blocker} is a file, not a folder" in p.stderr and "Traceback" not in p.stderr
    p = dpib("sweep", str(scene_file), "--param", "contact.e_n=[0.5]", "--out", str(blocker / "sw"), check=False)
    assert p.returncode == 2 and "is a file, not a folder" in p.stderr
    if os.geteuid() != 0:  # root writes anywhere
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o555)
        p = dpib("run", str(scene_file), "--out", str(ro / "out"), check=False)
        assert p.returncode == 2 and "permission denied" in p.stderr.lower(), p.stderr


def test_memory_estimate_equals_what_the_model_allocates():
    """The estimate of `dpib check` (scene.derived["memory_bytes"]) equals the bytes of every
    Taichi field and ndarray reachable from the built Model, exactly: a DEM scene, and one with
    gas and an intruder (grid, pressure solver with its multigrid levels, exchange, immersed
    boundary), each under time.precision f64 and mixed (its "low" fields f32). Both use the same
    field tables (physics/layout.py)."""
    import taichi as ti

    from dpib_taichi import backend, model
    from dpib_taichi.scene.load import load_scene
    gas = SCENE.replace("size = [0.004, 0.004, 0.008]", "size = [0.012, 0.012, 0.016]") + """
[fluid]
density = 1.2
viscosity = 1.8e-5
cells = [8, 8, 10]
[intruder]
diameter = 0.005
density = 7800.0
position = [0.006, 0.006, 0.012]
"""
    sizes = {}
    before = model.build(load_scene(text=SCENE, place=False), reuse=True).dem
    for precision, text in ((p, t) for p in ("f64", "mixed") for t in (SCENE, gas)):
        backend.init("cpu", precision)
        sc = load_scene(text=text, place=False, overrides=[f"time.precision={precision}"])
        m = model.build(sc)
        seen, total, stack = set(), 0, [m]
        while stack:
            o = stack.pop()
            if id(o) in seen:
                continue
            seen.add(id(o))
            if isinstance(o, (ti.Field, ti.Ndarray)):
                total += o.to_numpy().nbytes
            elif isinstance(o, (list, tuple)):
                stack.extend(o)
            elif isinstance(o, dict):
                stack.extend(o.values())
            elif type(o).__module__.startswith("dpib_taichi"):
                stack.extend(vars(o).values())
        assert total == sc.derived["memory_bytes"], (precision, text[-60:], total, sc.derived["memory_bytes"])
        sizes[precision, text] = total
    assert all(sizes["mixed", t] < sizes["f64", t] for t in (SCENE, gas))
    backend.init("cpu", "f64")
    # the re-initialisations above destroyed every field: build(reuse=True) must not hand out
    # the DEM cached before them (writing one of its fields crashed the process, SIGFPE)
    after = model.build(load_scene(text=SCENE, place=False), reuse=True).dem
    assert after is not before
    after.skin[None] = 1e-4
    assert after.skin[None] == 1e-4
