"""The run folder's flush protocol (dpib_taichi/output/runfile.py, docs/runfile.md), without Taichi.

(a) A flush writes only what is new: a snapshot file, once written, keeps its inode and mtime
through every later flush (it is never rewritten or copied), and run.h5 (rows and links) stays
smaller than one snapshot of 2,000 beads.

(b) SIGKILL at random moments (a seeded generator; most of a writer's time is spent flushing)
of a writer that flushes every step (a row, a snapshot, a checkpoint) and resumes as
``dpib run --resume`` does (read_checkpoint, truncate_after, RunWriter(create=False)): after
every kill, run.h5 is absent (killed in its first flush) or readable, every link resolves to the
snapshot of its step (the data encode the step), the rows are the steps 0..k, the checkpoint is
no newer than the rows; after the cut-back no file is left that run.h5 does not link. Finished
after the kills, the folder holds exactly the rows and snapshots of an uninterrupted run.
"""
import os
import signal
import subprocess
import sys
import time

import h5py
import numpy as np

from dpib_taichi.output import runfile
from tests.support import ROOT, child_env

N = 2000


def snap(step: int) -> dict:
    return {"particles": {"position": np.full((N, 3), float(step)), "radius": np.full(N, 1e-3)}}


def test_a_flush_writes_only_what_is_new(tmp_path):
    path = str(tmp_path / "run.h5")
    w = runfile.RunWriter(path, dict(scene="x"))
    seen = {}
    for step in range(6):
        w.add_row("series", dict(time=float(step), step=step))
        w.add_snapshot(step, float(step), snap(step))
        w.flush(dict(step=np.int64(step), time=np.float64(step), x=np.full((N, 3), float(step))),
                dict(sim_time=float(step), steps=step))
        f = tmp_path / "snapshots" / f"{step:06d}.h5"
        st = f.stat()
        seen[f] = (st.st_ino, st.st_mtime_ns, st.st_size)
        time.sleep(0.01)  # an mtime a later rewrite would change
    for f, before in seen.items():
        st = f.stat()
        assert (st.st_ino, st.st_mtime_ns, st.st_size) == before, f
    one = min(s for _, _, s in seen.values())
    assert one > N * 32  # position and radius, f64
    assert os.path.getsize(path) < one, (os.path.getsize(path), one)
    with h5py.File(path, "r") as f:
        assert list(f["series/step"][()]) == list(range(6))
        assert sorted(f["snapshots"]) == [f"{s:06d}" for s in range(6)]
        assert all(f[f"snapshots/{s:06d}/particles/position"][0, 0] == s for s in range(6))
        assert int(f["checkpoint/step"][()]) == 5
        assert float(f.attrs["output_seconds"]) > 0.0
    assert sorted(os.listdir(tmp_path)) == ["checkpoint.h5", "run.h5", "snapshots"]


def test_run_h5_holds_no_dead_space(tmp_path):
    """Each flush rewrites run.h5's attributes and links: rewritten object by object it keeps
    no dead space, so from flush 10 to flush 40 (one row of two groups each, within their first
    256-row chunk, and three more snapshot links) it grows by the links alone: less than 1 kB
    in all. (A byte copy edited in place grew by about 4.3 kB a flush here, and its size
    estimate, output/space.py, fell behind on long runs.)"""
    path = str(tmp_path / "run.h5")
    w = runfile.RunWriter(path, dict(scene="x" * 3000))
    sizes = []
    for i in range(40):
        w.add_row("series", dict(time=0.001 * i, momentum=np.ones(3), kinetic_energy=1.0))
        w.add_row("intruder", dict(time=0.001 * i, position=np.ones(3)))
        if i % 10 == 0:
            w.add_snapshot(i, 0.001 * i, {"particles": {"position": np.zeros((10, 3))}})
        w.flush(dict(step=np.int64(i), time=np.float64(0.001 * i), x=np.zeros((10, 3))),
                dict(status="running", steps=i, sim_time=0.001 * i, wall_seconds=float(i)))
        sizes.append(os.path.getsize(path))
    assert 0 <= sizes[39] - sizes[9] < 1024, sizes
    with h5py.File(path, "r") as f:
        assert len(f["series/time"]) == 40 and f.attrs["scene"] == "x" * 3000
        assert sorted(f["snapshots"]) == ["000000", "000010", "000020", "000030"]
        assert f["snapshots/000030/particles/position"].shape == (10, 3)
        assert int(f["checkpoint/step"][()]) == 39


WRITER = r"""
import os, sys
import numpy as np
from dpib_taichi.output import runfile
path, end, n = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
if os.path.exists(path):
    ck, attrs = runfile.read_checkpoint(path)
    runfile.truncate_after(path, float(ck["time"]))
    w, start = runfile.RunWriter(path, create=False), int(ck["step"]) + 1
else:
    w, start = runfile.RunWriter(path, dict(scene="kill")), 0
print("start", start, flush=True)
for s in range(start, end + 1):
    w.add_row("series", dict(time=float(s), step=s))
    w.add_snapshot(s, float(s), {"particles": {"position": np.full((n, 3), float(s))}})
    w.flush(dict(step=np.int64(s), time=np.float64(s), x=np.full((n, 3), float(s))),
            dict(sim_time=float(s), steps=s, status="finished" if s == end else "running"))
"""


def check_folder(path: str, after_cut: bool) -> int:
    """The folder's invariants (module docstring); returns the last row's step (-1: no run.h5)."""
    if not os.path.exists(path):
        return -1
    with h5py.File(path, "r") as f:
        steps = list(f["series/step"][()])
        assert steps == list(range(len(steps))), steps
        names = sorted(f["snapshots"])
        assert names == [f"{s:06d}" for s in range(len(names))] and len(names) == len(steps)
        for name in names:
            assert f[f"snapshots/{name}/particles/position"][0, 0] == int(name), name
            assert f[f"snapshots/{name}"].attrs["run_id"] == f.attrs["run_id"]
    ck, attrs = runfile.read_checkpoint(path)  # a run.h5 holds a checkpoint from its first flush
    assert int(ck["step"]) <= steps[-1] == int(attrs["steps"])
    assert ck["x"][0, 0] == int(ck["step"])
    if after_cut:
        folder = os.path.dirname(path)
        files = sorted(os.listdir(os.path.join(folder, "snapshots")))
        assert files == [f"{s}.h5" for s in names], files
        assert not [n for n in os.listdir(folder) if n.endswith(".tmp")]
    return steps[-1]


def test_sigkill_at_random_moments_leaves_a_consistent_resumable_folder(tmp_path):
    path = str(tmp_path / "run.h5")
    end, n = 400, 20000
    rng = np.random.default_rng(7)
    kills = 0
    for trial in range(8):
        proc = subprocess.Popen([sys.executable, "-c", WRITER, path, str(end), str(n)], cwd=ROOT,
                                env=child_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        line = proc.stdout.readline()
        assert line.startswith("start"), (trial, line, proc.communicate(timeout=60))
        time.sleep(float(rng.uniform(0.05, 0.6)))
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
            kills += 1
        _, err = proc.communicate(timeout=60)
        assert proc.returncode in (0, -signal.SIGKILL), err
        time.sleep(0.05)  # the writing child dies with its parent (PR_SET_PDEATHSIG)
        try:
            check_folder(path, after_cut=False)
        except AssertionError as exc:
            raise AssertionError(f"after kill {trial}: {exc}; folder: {sorted(os.listdir(tmp_path))}") from None
    assert kills >= 4
    p = subprocess.run([sys.executable, "-c", WRITER, path, str(end), str(n)], cwd=ROOT, env=child_env(),
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    assert check_folder(path, after_cut=True) == end
    with h5py.File(path, "r") as f:
        assert f.attrs["status"] == "finished"
