"""Physics a scene omits is not allocated, compiled or stepped (docs/numerics.md).

Reference: the scene sections. No [fluid]: no grid, no f_ext, no exchange; no [intruder]: no
Intruder, no bead-intruder history or reaction buffers, no IB coupler, no IB force fields on
the grid. Each model also takes a step, so what is allocated is also what runs. The intruder's
checkpoint round trip is exact: the DEM + intruder step is deterministic (gathered bead forces,
the intruder's reaction summed in a fixed order), so restoring a state and stepping again gives
the same bits.
"""
import subprocess
import sys

import numpy as np
import pytest

from tests.support import GLASS, ROOT, TABLE1, child_env, started_model
from dpib_taichi.scene import toml_text
from dpib_taichi.scene.load import load_scene

BASE = dict(domain=dict(size=[0.012, 0.012, 0.016]),
            particles=dict(**GLASS, count=200, seed=4),
            contact=TABLE1, time=dict(end=0.01))
FLUID = dict(density=1.2, viscosity=1.8e-5, cells=[6, 6, 8])
INTRUDER = dict(diameter=0.009, density=2500.0, position=[0.006, 0.006, 0.011], velocity=0.5)

DEM_ONLY_FIELDS = ("x", "v", "hist_dt", "nbr")
INTRUDER_FIELDS = ("int_dt", "c_on", "c_f", "c_t", "blk_f", "int_wall_dt")


def _scene(fluid=False, intruder=False):
    data = dict(name="optional", **BASE)
    if fluid:
        data["fluid"] = FLUID
    if intruder:
        data["intruder"] = INTRUDER
    return load_scene(text=toml_text.dumps(data), name="optional")


@pytest.mark.parametrize("fluid,intruder", [(False, False), (True, False), (False, True), (True, True)])
def test_only_the_scene_sections_are_built(fluid, intruder):
    m = started_model(_scene(fluid, intruder))
    dem = m.dem
    for k in DEM_ONLY_FIELDS:
        assert hasattr(dem, k)
    assert hasattr(dem, "f_ext") == fluid
    assert (m.gas is not None) == fluid
    assert (m.body is not None) == intruder and (dem.body is not None) == intruder
    for k in INTRUDER_FIELDS:
        assert hasattr(dem, k) == intruder, k
    assert (m.ib is not None) == (fluid and intruder)
    if fluid:
        grid = m.gas.grid
        assert grid.has_ib == intruder
        assert hasattr(grid, "f_ib_x") == intruder
    m.step()
    st = m.state()
    assert any(k.startswith("intruder_") for k in st) == intruder
    assert any(k.startswith("gas_") for k in st) == fluid
    assert ("ib_v_prev" in st) == (fluid and intruder)


def test_intruder_checkpoint_round_trip_is_exact():
    """Step 150, save, step 150 -> A; restore the save, step 150 -> B: A == B bit for bit."""
    m = started_model(_scene(fluid=False, intruder=True))
    for _ in range(150):
        m.step()
    saved = m.state()
    for _ in range(150):
        m.step()
    a, a_body = m.state(), m.body.state()
    m.set_state(saved)
    for _ in range(150):
        m.step()
    b, b_body = m.state(), m.body.state()
    for k in a_body:
        assert np.array_equal(a_body[k], b_body[k]), k
    for k in a:
        assert np.array_equal(a[k], b[k]), k


def test_no_fluid_section_builds_no_gas(tmp_path):
    """A DEM-only run imports no gas or coupling module and allocates no grid (subprocess)."""
    code = """
import sys
from dpib_taichi import backend
backend.init("cpu", "f64")
from dpib_taichi.scene.load import load_scene
from dpib_taichi.model import build
sc = load_scene(%r)
m = build(sc)
m.start()
for _ in range(5):
    m.step()
assert m.gas is None
bad = [k for k in sys.modules if k.startswith(("dpib_taichi.physics.fluid", "dpib_taichi.coupling"))]
print("GAS_MODULES", bad)
""" % ("scenes/two_beads.toml",)
    script = tmp_path / "probe.py"
    script.write_text(code)
    p = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, cwd=ROOT,
                       env=child_env())
    assert p.returncode == 0, p.stderr
    assert "GAS_MODULES []" in p.stdout
