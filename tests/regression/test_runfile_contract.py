"""The run file and the `dpib run` contract, through the real command line (docs/runfile.md).

A tiny DEM-only scene (20 beads of 0.5 mm glass, 264 steps) run in-process with
``dpib_taichi.cli.main``. References:
- docs/runfile.md, run file: root attributes scene (the TOML text as run, overrides applied),
  version, taichi_version, arch, steps, sim_time, wall_seconds, compile_seconds, status; /series
  one row per series interval (time, kinetic_energy, max_overlap, ...); /snapshots/NNNNNN with
  attribute time and particles/{position, velocity, angular_velocity, radius}; /checkpoint.
- the derived quantities `dpib check` prints are stored as ``derived.<name>`` attributes
  (scene/load.py derived_attrs): equal to load_scene's on the same text, bit for bit (the same
  computation), and to the hand formulas of the linear spring-dashpot (Deen et al. 2007 parameter
  choice, as in tests/unit/test_scene_schema.py) to 1e-12 relative.
- simulation/__init__.py: times are exact multiples of dt (t = step dt); a schedule of
  series_steps = round(series_interval/dt) steps, plus the end step.
- cli.py: an existing run.h5 is refused (exit 2, file untouched) unless --force, which replaces it.
- the progress bar (simulation/__init__.py) goes to stderr only when not --quiet and stderr is a
  terminal. The negative checks run under a clock sped up 1000 times (the run's own wall_seconds
  then shows that a line was due many times over: the line is written when more than 1 s has
  passed since the last one); the positive check is a real process on a pseudo-terminal.
"""
import io
import math
import os
import pty
import re
import select
import shutil
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest
import taichi as ti

import dpib_taichi
from dpib_taichi import backend, cli
from dpib_taichi import simulation as simulation_mod
from dpib_taichi.scene import toml_text
from dpib_taichi.scene.load import derived_attrs, load_scene
from tests.support import child_env

# the in-process runs ask for the arch the session's Taichi already runs on (conftest), so
# backend.init keeps it (another arch would ti.reset() it under the other tests of this worker)
ARCH = os.environ.get("DPIB_TEST_ARCH", "cpu")

D, STD, RHO = 5e-4, 2e-5, 2500.0
K_N, E_N, E_T, MU = 100.0, 0.5, 0.33, 0.1
END, STEPS_PER_COLLISION = 0.002, 10

SCENE = f"""
name = "contract"
[domain]
size = [0.003, 0.003, 0.004]
[particles]
diameter = {D}
diameter_std = {STD}
density = {RHO}
count = 20
seed = 3
[contact]
k_n = {K_N}
e_n = {E_N}
e_t = {E_T}
friction = {MU}
[time]
end = {END}
dem_steps_per_collision = {STEPS_PER_COLLISION}
[output]
series_interval = 0.0005
snapshot_interval = 0.001
"""

PROGRESS_PIECES = ("steps/s", "\u2501", "t = 0 s")  # the bar's rate, its line character, its first time


class TTYBuffer(io.StringIO):
    """A captured stream that says it is a terminal."""

    def isatty(self):
        return True


class FastClock:
    """time.perf_counter, 1000 times faster: every wall-time interval of the Simulation is long."""

    def __init__(self, factor=1000.0):
        self.factor = factor

    def perf_counter(self):
        return time.perf_counter() * self.factor


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("scene") / "contract.toml"
    path.write_text(SCENE)
    return path


@pytest.fixture(scope="module")
def first_run(scene_file, tmp_path_factory):
    """`dpib run contract.toml --out OUT --quiet`: (path, rc, seconds the call took)."""
    out = tmp_path_factory.mktemp("run") / "out"
    err = TTYBuffer()
    old = sys.stderr
    sys.stderr = err
    t0 = time.perf_counter()
    try:
        rc = cli.main(["run", str(scene_file), "--out", str(out), "--quiet", "--arch", ARCH])
    finally:
        elapsed = time.perf_counter() - t0
        sys.stderr = old
    assert rc == 0, err.getvalue()
    return out / "run.h5", elapsed


@pytest.fixture(scope="module")
def scene():
    return load_scene(text=SCENE, name="contract")


def attrs_of(path):
    with h5py.File(path, "r") as f:
        return dict(f.attrs)


# ---- hand formulas (independent of scene/derived.py) ------------------------------------------

def mass(d):
    return RHO * math.pi * d ** 3 / 6.0


def zeta(e):
    return -math.log(e) / math.sqrt(math.pi ** 2 + math.log(e) ** 2)


K_T = 2.0 / 7.0 * K_N * (math.pi ** 2 + math.log(E_T) ** 2) / (math.pi ** 2 + math.log(E_N) ** 2)


def eta_n(m_eff):
    return 2.0 * zeta(E_N) * math.sqrt(m_eff * K_N)


def eta_t(m_eff):
    return 2.0 * zeta(E_T) * math.sqrt(2.0 / 7.0 * m_eff * K_T)


def t_c(m_eff):
    return math.pi / math.sqrt(K_N / m_eff - (eta_n(m_eff) / (2.0 * m_eff)) ** 2)


# ---- (a) root attributes ----------------------------------------------------------------------

def test_root_attributes(first_run, scene):
    """scene, version, taichi_version, arch, precision, status, steps, sim_time, wall and compile
    seconds (docs/runfile.md): the scene text parses to the scene run; steps = ceil(end/dt);
    sim_time = steps dt (1e-15 relative); 0 < compile_seconds, 0 < wall_seconds and their sum
    below the seconds the whole command took."""
    path, elapsed = first_run
    a = attrs_of(path)
    assert toml_text.loads(str(a["scene"])) == toml_text.loads(SCENE)
    assert a["version"] == dpib_taichi.__version__
    assert a["taichi_version"] == "%d.%d.%d" % tuple(ti.__version__)
    assert a["arch"] == backend.arch_name()  # the arch actually in use, as Taichi names it
    if ARCH == "cpu":
        assert a["arch"] in ("x64", "arm64")
    assert a["precision"] == "f64"
    assert a["status"] == "finished"
    dt = scene.derived["dt"]
    assert int(a["steps"]) == math.ceil(END / dt - 1e-9) == 264
    assert float(a["sim_time"]) == pytest.approx(264 * dt, rel=1e-15)
    assert END <= float(a["sim_time"]) < END + dt
    assert 0.0 < float(a["compile_seconds"]) and 0.0 < float(a["wall_seconds"])
    assert float(a["compile_seconds"]) + float(a["wall_seconds"]) < elapsed


def test_derived_attributes_equal_the_loader_and_the_hand_formulas(first_run, scene):
    """derived.* = derived_attrs(load_scene(same text)) exactly, for every key; the ones `dpib check`
    prints (dt, t_c pair and wall, eta_n, eta_t, k_t, the memory estimate, the bead count)
    are there, and agree with the hand formulas to 1e-12: m_eff = m/2 (mean pair) or m (mean
    bead on a wall), t_c,min of the smallest bead d - 3 std, dt = t_c,min / 10."""
    path, _ = first_run
    a = attrs_of(path)
    want = {f"derived.{k}": v for k, v in derived_attrs(scene).items()}
    stored = {k: v for k, v in a.items() if k.startswith("derived.")}
    assert set(stored) == set(want)
    for k, v in want.items():
        assert np.array_equal(np.asarray(stored[k]), np.asarray(v)), k
    printed = ["derived.dt", "derived.t_c_pp", "derived.t_c_pw", "derived.t_c_pp_min", "derived.t_c_pw_min",
               "derived.eta_n_pp", "derived.eta_t_pp", "derived.eta_n_pw", "derived.eta_t_pw",
               "derived.law_pp.k_t", "derived.law_pw.k_t", "derived.memory_bytes", "derived.n_beads",
               "derived.end_steps", "derived.steps_per_collision"]
    assert all(k in stored for k in printed), [k for k in printed if k not in stored]
    m_mean, m_min = mass(D), mass(D - 3 * STD)
    hand = {"derived.t_c_pp": t_c(m_mean / 2), "derived.t_c_pw": t_c(m_mean),
            "derived.t_c_pp_min": t_c(m_min / 2), "derived.t_c_pw_min": t_c(m_min),
            "derived.dt": t_c(m_min / 2) / STEPS_PER_COLLISION,
            "derived.eta_n_pp": eta_n(m_mean / 2), "derived.eta_t_pp": eta_t(m_mean / 2),
            "derived.eta_n_pw": eta_n(m_mean), "derived.eta_t_pw": eta_t(m_mean),
            "derived.law_pp.k_t": K_T, "derived.law_pw.k_t": K_T}
    for k, v in hand.items():
        assert float(stored[k]) == pytest.approx(v, rel=1e-12), k
    assert int(stored["derived.n_beads"]) == 20
    assert int(stored["derived.memory_bytes"]) > 0


def test_check_prints_the_stored_values(first_run, scene_file, capsys):
    """`dpib check` on the same file prints dt, k_t, eta_n, eta_t, t_c and the memory estimate that
    the run file stores (its 4 significant digits)."""
    path, _ = first_run
    a = attrs_of(path)
    assert cli.main(["check", str(scene_file)]) == 0
    text = capsys.readouterr().out
    for pattern, key in ((r"dt = (\S+) s", "derived.dt"), (r"k_t = (\S+) N/m", "derived.law_pp.k_t"),
                         (r"eta_n = (\S+) kg/s", "derived.eta_n_pp"), (r"eta_t = (\S+) kg/s", "derived.eta_t_pp"),
                         (r"t_c = (\S+) s \(mean pair\)", "derived.t_c_pp"),
                         (r"t_c = (\S+) s \(mean bead\)", "derived.t_c_pw"),
                         (r"memory estimate .*\((\d+) bytes\)", "derived.memory_bytes")):
        m = re.search(pattern, text)
        assert m, (pattern, text)
        assert float(m.group(1)) == pytest.approx(float(a[key]), rel=5e-4), key


# ---- (b) series, snapshots, checkpoint --------------------------------------------------------

def test_series_rows_on_the_schedule(first_run, scene):
    """/series: rows at steps 0, 66, 132, 198, 264 (series_steps = round(0.5 ms / dt) = 66 and the
    end step); time strictly increasing and = step dt (1e-15 relative); every column has one entry
    per row; kinetic energy and max overlap finite and >= 0."""
    path, _ = first_run
    dt, every = scene.derived["dt"], scene.derived["series_steps"]
    assert every == round(0.0005 / dt) == 66
    with h5py.File(path, "r") as f:
        s = {k: np.asarray(v) for k, v in f["series"].items()}
    for k in ("time", "step", "kinetic_energy", "max_overlap"):
        assert k in s, k
    assert s["step"].tolist() == [0, 66, 132, 198, 264]
    assert np.all(np.diff(s["time"]) > 0)
    assert np.allclose(s["time"], s["step"] * dt, rtol=1e-15, atol=0.0)
    assert all(v.shape[0] == 5 for v in s.values()), {k: v.shape for k, v in s.items()}
    for k in ("kinetic_energy", "max_overlap"):
        assert np.all(np.isfinite(s[k])) and np.all(s[k] >= 0.0), k


def test_snapshots_and_checkpoint(first_run, scene):
    """Snapshots at steps 0, 132, 264 (snapshot_interval 1 ms = 132 steps, and the end), attribute
    time = step dt, particles/{position, velocity, angular_velocity, radius} of shapes (20, 3) and
    (20,); the first holds the loader's beads bit for bit; /checkpoint at the last step and time."""
    path, _ = first_run
    dt = scene.derived["dt"]
    with h5py.File(path, "r") as f:
        snaps = f["snapshots"]
        assert sorted(snaps.keys()) == ["000000", "000132", "000264"]
        for name in snaps:
            g = snaps[name]
            assert float(g.attrs["time"]) == pytest.approx(int(name) * dt, rel=1e-15, abs=0.0)
            p = g["particles"]
            for k in ("position", "velocity", "angular_velocity"):
                assert p[k].shape == (20, 3) and np.all(np.isfinite(p[k][()])), (name, k)
            assert p["radius"].shape == (20,)
        p0 = snaps["000000/particles"]
        assert np.array_equal(p0["position"][()], scene.beads.position)
        assert np.array_equal(p0["radius"][()], scene.beads.radius)
        assert "checkpoint" in f
        ck = f["checkpoint"]
        for k in ("x", "v", "w", "step", "time"):
            assert k in ck, k
        assert int(ck["step"][()]) == int(f.attrs["steps"]) == 264
        assert float(ck["time"][()]) == float(f.attrs["sim_time"])


# ---- (c) refusing and forcing -----------------------------------------------------------------

def test_existing_run_is_refused_without_force_and_replaced_with_it(first_run, scene_file, tmp_path,
                                                                    monkeypatch):
    """A copy of the first run: a second `dpib run` into its folder exits 2 and leaves it byte for
    byte (and mtime) unchanged; with --force and --set time.end=0.0015 the file is replaced by
    one of the new end (scene text, steps = ceil(1.5 ms / dt) = 198, sim_time, last series row,
    last snapshot). The forced run is not --quiet and its stderr is no terminal: no progress line
    (under the fast clock a line was due: the run's wall_seconds on that clock is >> 1 s)."""
    path, _ = first_run
    out = tmp_path / "out"
    out.mkdir()
    shutil.copy2(path, out / "run.h5")
    before, stat0 = (out / "run.h5").read_bytes(), os.stat(out / "run.h5")
    err = io.StringIO()
    monkeypatch.setattr(sys, "stderr", err)
    rc = cli.main(["run", str(scene_file), "--out", str(out), "--quiet", "--arch", ARCH,
                   "--set", "time.end=0.0015"])
    assert rc == 2
    assert "exists; refusing to overwrite it" in err.getvalue() and "--force" in err.getvalue()
    assert (out / "run.h5").read_bytes() == before
    assert os.stat(out / "run.h5").st_mtime_ns == stat0.st_mtime_ns
    assert sorted(p.name for p in out.iterdir()) == ["run.h5"]

    err = io.StringIO()
    monkeypatch.setattr(sys, "stderr", err)
    monkeypatch.setattr(simulation_mod, "_time", FastClock())
    rc = cli.main(["run", str(scene_file), "--out", str(out), "--force", "--arch", ARCH, "--set", "time.end=0.0015",
                   "--set", "output.checkpoint_wall_seconds=1e12"])
    assert rc == 0, err.getvalue()
    dt = load_scene(text=SCENE, name="contract").derived["dt"]
    with h5py.File(out / "run.h5", "r") as f:
        a = dict(f.attrs)
        rows = f["series/step"][()].tolist()
        snaps = sorted(f["snapshots"].keys())
    assert toml_text.loads(str(a["scene"]))["time"]["end"] == 0.0015
    assert a["status"] == "finished"
    assert int(a["steps"]) == int(a["derived.end_steps"]) == math.ceil(0.0015 / dt - 1e-9) == 198
    assert float(a["sim_time"]) == pytest.approx(198 * dt, rel=1e-15)
    assert rows == [0, 66, 132, 198] and snaps == ["000000", "000132", "000198"]  # nothing of the old run
    assert float(a["wall_seconds"]) > 10.0  # on the fast clock: the progress line was due
    for piece in PROGRESS_PIECES:
        assert piece not in err.getvalue(), (piece, err.getvalue())


# ---- (d) the progress line --------------------------------------------------------------------

def test_quiet_prints_no_progress_line_on_a_terminal(scene_file, tmp_path, monkeypatch):
    """--quiet with stderr a terminal (a stream whose isatty() is True) and the fast clock: nothing
    of the progress line on stderr, though one was due (wall_seconds on that clock >> 1 s)."""
    err = TTYBuffer()
    monkeypatch.setattr(sys, "stderr", err)
    monkeypatch.setattr(simulation_mod, "_time", FastClock())
    out = tmp_path / "quiet"
    rc = cli.main(["run", str(scene_file), "--out", str(out), "--quiet", "--arch", ARCH, "--set", "time.end=0.001",
                   "--set", "output.checkpoint_wall_seconds=1e12"])
    assert rc == 0, err.getvalue()
    assert float(attrs_of(out / "run.h5")["wall_seconds"]) > 10.0
    for piece in PROGRESS_PIECES:
        assert piece not in err.getvalue(), (piece, err.getvalue())


PROGRESS = re.compile(r"t = (\S+) s \S*\s+(\d+)/(\d+) steps\s+(\d+) steps/s")
ANSI = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]")


def test_progress_line_on_a_real_terminal(scene_file, tmp_path):
    """`python -m dpib_taichi run` with stderr on a pseudo-terminal (no --quiet), a long end time:
    within 60 s the progress bar "t = ... s <bar> k/N steps R steps/s <time left>" appears, its
    t = k dt (its 5 significant digits), N = the run's end_steps, R > 0; Ctrl-C then stops the run (exit 130)."""
    dt = load_scene(text=SCENE, name="contract").derived["dt"]
    end_steps = math.ceil(1.0 / dt - 1e-9)
    master, slave = pty.openpty()
    env = child_env()
    proc = subprocess.Popen([sys.executable, "-m", "dpib_taichi", "run", str(scene_file), "--out",
                             str(tmp_path / "tty"), "--set", "time.end=1.0"],
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=slave, env=env)
    os.close(slave)
    text, m = "", None
    try:
        t0 = time.time()
        while m is None and time.time() - t0 < 60 and proc.poll() is None:
            ready, _, _ = select.select([master], [], [], 0.2)
            if ready:
                try:
                    text += os.read(master, 4096).decode(errors="replace")
                except OSError:
                    break
                m = PROGRESS.search(ANSI.sub("", text))
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            rc = proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            rc = proc.wait()
        os.close(master)
    assert m, f"no progress line on the terminal within 60 s:\n{text!r}"
    t, k, n, rate = float(m.group(1)), int(m.group(2)), int(m.group(3)), int(m.group(4))
    assert n == end_steps
    assert 0 < k < n
    assert t == pytest.approx(k * dt, rel=1e-4)
    assert rate > 0
    assert rc == 130
