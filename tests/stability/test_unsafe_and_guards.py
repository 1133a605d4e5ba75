"""A scene beyond the DEM step limit: refused at load, or, forced with --unsafe, stopped by the
run-time guards with the reason, the step and the time.

Reference: velocity Verlet on a linear spring is stable only for omega dt < 2, i.e.
dt < (2/pi) t_c = 0.64 t_c (t_c = pi/omega, undamped): at dt = 0.9 t_c the resting contacts of a
bed grow exponentially. Without a source (no inflow, no prescribed intruder) the total
mechanical energy can only fall, so the energy guard (time.max_energy_rise) must stop the run
before any NaN; with the overlap guard opened wide (contact.max_overlap = 0.9) the energy guard
is the one that fires.
"""
import subprocess
import sys

import numpy as np
import pytest

from tests.support import GLASS, started_model
from dpib_taichi.errors import RunFailure, SceneError
from dpib_taichi.scene import toml_text
from dpib_taichi.scene.load import load_scene
from dpib_taichi.simulation import Simulation

BED = dict(name="unsafe", domain=dict(size=[0.004, 0.004, 0.006]),
           particles=dict(**GLASS, count=120, seed=5),
           contact=dict(k_n=100.0, e_n=0.97, e_t=0.33, friction=0.1, max_overlap=0.9),
           time=dict(end=0.05, dem_dt=8.0e-5))  # 0.9 t_c, t_c = 8.99e-5 s (Table 1 pair)


def _text():
    return toml_text.dumps(BED)


def test_step_beyond_t_c_over_8_is_refused_with_the_limit_named():
    with pytest.raises(SceneError) as exc:
        load_scene(text=_text(), name="unsafe")
    msg = str(exc.value)
    assert "time.dem_dt" in msg and "exceeds t_c/8" in msg and "use a smaller step" in msg


def test_cli_refuses_without_unsafe_and_warns_with_it(tmp_path):
    scene = tmp_path / "unsafe.toml"
    scene.write_text(_text())
    p = subprocess.run([sys.executable, "-m", "dpib_taichi", "check", str(scene)], capture_output=True, text=True)
    assert p.returncode == 2 and "exceeds t_c/8" in p.stderr and "Traceback" not in p.stderr
    p = subprocess.run([sys.executable, "-m", "dpib_taichi", "check", str(scene), "--unsafe"],
                       capture_output=True, text=True)
    assert p.returncode == 0 and "warning: time.dem_dt" in p.stderr and "--unsafe" in p.stderr


def test_unsafe_run_is_stopped_by_the_energy_guard():
    sc = load_scene(text=_text(), name="unsafe", unsafe=True)
    assert sc.warnings
    m = started_model(sc)
    sim = Simulation(m, writer=None, quiet=True)
    with pytest.raises(RunFailure) as exc:
        sim.run()
    msg = str(exc.value)
    assert "total mechanical energy rose" in msg and "no source" in msg
    assert "at step" in msg and "t = " in msg
    assert m.step_index < sc.derived["end_steps"]
    st = m.dem.arrays()
    assert np.all(np.isfinite(st["position"]))  # caught before any NaN


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_nan_or_inf_in_a_bead_stops_the_run_naming_it(bad):
    """The NaN/inf guard (DEM.check_state) tests each component's bits (ti.math.isnan, isinf), so no
    fast-math compilation can fold it away: one bad velocity component of one bead stops the run with
    that bead's id; the clean state before passes."""
    safe = dict(BED, time=dict(end=0.05))  # the default step, t_c/20
    m = started_model(load_scene(text=toml_text.dumps(safe), name="guard"))
    sim = Simulation(m, writer=None, quiet=True)
    sim.guard()
    d = m.dem
    pid = d.pid.to_numpy()[:d.n[None]]
    i = int(np.nonzero(pid == 7)[0][0])
    v = d.v.to_numpy()
    v[i, 1] = bad
    d.v.from_numpy(v)
    with pytest.raises(RunFailure, match=r"NaN or inf in the bead state: bead 7 at x = ") as caught:
        sim.guard()
    # where and when: the step and time of the check, and the last check that passed
    assert "; at step 0, t = 0 s (the check before, at step 0, passed)" in str(caught.value)
