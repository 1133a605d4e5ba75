"""``intruder.end_after_stop``: a run that ends a set time after the intruder stops.

Reference: the stopping time is the paper's (Xu et al. 2013, section 3: "the first time the
intruder velocity crosses 0") as analysis.kinematics computes it from the /intruder rows: the
first row whose v_z >= 0 after one with v_z < 0. The run must end exactly ``end_after_stop``
after that row (rounded up to whole DEM steps), record it as ``intruder_stop_time``, and a run
stopped before its end and resumed must end at the same step with the same rows, bit for bit
(the stop watch is in the checkpoint).

The case: a 1 cm glass sphere at 0.5 m/s onto the floor of an empty box (a stiff wall: the
contact lasts 0.11 ms from 0.4 ms; e_n = 0.5, gravity on); end_after_stop = 1 ms.
"""
import os

import h5py
import numpy as np
import pytest

from dpib_taichi.scene import toml_text
from tests.support import GLASS

ARCH = os.environ.get("DPIB_TEST_ARCH", "cpu")  # the worker's Taichi as conftest set it up
AFTER = 1e-3


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory):
    D = 0.01
    data = dict(name="bounce",
                domain=dict(size=[0.02, 0.02, 0.02]),
                particles=dict(**GLASS, positions=[[0.002, 0.002, 0.018]]),
                contact=dict(k_n=100.0, e_n=0.9, e_t=0.33, friction=0.0,
                             wall=dict(k_n=1.0e6, e_n=0.5, e_t=0.33, friction=0.0)),
                intruder=dict(diameter=D, density=2500.0, position=[0.01, 0.01, 0.5 * D + 2e-4], velocity=0.5,
                              end_after_stop=AFTER),
                time=dict(end=0.01, dem_steps_per_collision=20),
                output=dict(series_interval=5e-5, snapshot_interval=0.005))
    path = tmp_path_factory.mktemp("bounce") / "bounce.toml"
    path.write_text(toml_text.dumps(data))
    return path


def _rows(path):
    with h5py.File(path, "r") as f:
        rows = {k: np.asarray(v) for k, v in f["intruder"].items()}
        return rows, dict(f.attrs)


@pytest.fixture(scope="module")
def full(scene_file, tmp_path_factory):
    from dpib_taichi.runner import run_scene
    return _rows(run_scene(scene_file, tmp_path_factory.mktemp("full"), arch=ARCH, threads=1, quiet=True))


def test_the_run_ends_end_after_stop_after_the_stopping_time(full):
    rows, attrs = full
    t, vz = rows["time"], rows["velocity"][:, 2]
    j = int(np.flatnonzero((vz[:-1] < 0.0) & (vz[1:] >= 0.0))[0]) + 1
    assert attrs["status"] == "finished"
    assert attrs["intruder_stop_time"] == t[j]
    dt = float(attrs["derived.dt"])
    assert 0.0 <= attrs["sim_time"] - (t[j] + AFTER) < dt * (1 + 1e-9)
    assert attrs["sim_time"] < 0.005  # well before time.end
    assert t[-1] == attrs["sim_time"]  # the last row is the end's


@pytest.mark.parametrize("stopped", [-0.2, -0.03, 0.5])
def test_a_resumed_run_ends_at_the_same_step_bit_for_bit(scene_file, full, tmp_path, stopped):
    """Stopped 0.2 ms before the stopping time (before the contact, off the series schedule),
    0.03 ms before it (in the wall contact, its spring loaded: the energy guard's reference at
    the resume must count the intruder's contact springs, or their release reads as a rise of
    the energy) or half way from it to the end it brings (in flight after the bounce); resumed,
    it ends as the uninterrupted run."""
    from dpib_taichi.runner import run_scene
    rows, attrs = full
    t_stop = attrs["intruder_stop_time"]
    run_scene(scene_file, tmp_path, overrides=[f"time.end={float(t_stop + stopped * AFTER)!r}"], arch=ARCH, threads=1,
              quiet=True)
    got, got_attrs = _rows(run_scene(scene_file, tmp_path, arch=ARCH, threads=1, quiet=True, resume=True))
    assert got_attrs["steps"] == attrs["steps"] and got_attrs["intruder_stop_time"] == t_stop
    for k, v in rows.items():
        assert np.array_equal(got[k], v), k
