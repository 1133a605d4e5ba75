"""Model.advance with gas, and with gas and the intruder: the DEM steps between flow steps run
fused (DEM.advance), the same bits as one Model.step() after another.

Reference: step() is the definition of a step (model.py's step order); advance(k) must give the
same state bit for bit (DEM.advance takes each step's first half kick and drift in the previous
step's force kernel, and the intruder's in the previous step's contact sum, with the same
arithmetic; a flow step reads the beads and the intruder only at a step boundary). In a
process of its own, on one thread; and the intruder case again on two threads, which must give
the same bits: on the CPU the gas's scatters add in a fixed order
(coupling/exchange.py, Scatters; coupling/ib.py's spreading on one thread) and a grid this
small solves its pressure on one thread.
"""
import subprocess
import sys

import numpy as np
import pytest

from tests.support import child_env

SCRIPT = r'''
import sys
import numpy as np
from dpib_taichi import backend
threads = int(sys.argv[3]) if len(sys.argv) > 3 else 1
backend.init("cpu", "f64", threads)
from dpib_taichi.model import build
from dpib_taichi.scene.load import load_scene

scene = load_scene(sys.argv[1], [], place=True)
m = build(scene)
body = sys.argv[2] == "intruder"
assert m.gas is not None and (m.body is not None) == body and m.n_sub > 1, m.n_sub
m.reorder_steps = 7  # reorders inside and at the ends of the fused runs
steps = 5 * m.n_sub + 3
runs = []
for fused in (False, True):
    m.start()
    b0 = m.dem.builds
    if fused:
        for k in (1, m.n_sub - 1, 2 * m.n_sub + 5, steps - 3 * m.n_sub - 5):
            m.advance(k)
    else:
        for _ in range(steps):
            m.step()
    assert m.step_index == steps
    st = m.state()
    keys = ["x", "v", "w", "f", "t", "vp", "wp", "f_ext", "hist_dt_held", "gas_u", "gas_w", "gas_p", "gas_eps"]
    if body:
        keys += [k for k in st if k.startswith(("intruder_", "ib_"))] + ["int_dt_held"]
    runs.append((m.dem.builds - b0, {k: st[k] for k in keys}))
(b_step, a), (b_fused, b) = runs
assert b_step == b_fused >= 2, (b_step, b_fused)
for k in a:
    assert np.array_equal(a[k], b[k]), k
if body:  # the intruder was in contact with the beads during the steps compared
    assert np.abs(a["intruder_f_contact"]).max() > 0.0 and len(a["int_dt_held"]) > 0
    print("intruder contacts", len(a["int_dt_held"]), "f_contact", a["intruder_f_contact"])
if len(sys.argv) > 4:
    np.savez(sys.argv[4], **a)
print(f"ok {steps} steps, n_sub {m.n_sub}, {b_step} builds, max bead speed {np.abs(a['v']).max():.3g} m/s")
'''

SCENE = """
name = "fused_gas"
[domain]
size = [0.004, 0.004, 0.012]
walls = ["x-", "x+", "y-", "y+", "z-"]
[particles]
diameter = 5e-4
diameter_std = 2e-5
density = 2500.0
count = 200
seed = 4
[contact]
k_n = 100.0
e_n = 0.9
e_t = 0.33
friction = 0.1
[fluid]
density = 1.2
viscosity = 1.8e-5
cells = [2, 2, 6]
inflow_velocity = 0.3
[time]
end = 0.01
dem_steps_per_collision = 10
"""


# the intruder (with the gas: the immersed boundary) dropped into the falling beads at 1 m/s,
# its bottom 0.2 mm above the top layer: in contact from the first steps
INTRUDER_SCENE = SCENE.replace('name = "fused_gas"', 'name = "fused_intruder"').replace(
    "size = [0.004, 0.004, 0.012]", "size = [0.009, 0.009, 0.012]").replace(
    "count = 200", "count = 400").replace("cells = [2, 2, 6]", "cells = [6, 6, 8]") + """
[intruder]
diameter = 0.0045
density = 2500.0
above_bed = 2e-4
velocity = 1.0
"""


@pytest.mark.parametrize("case", ["gas", "intruder"])
def test_advance_gives_the_bits_of_single_steps(tmp_path, case):
    scene = tmp_path / "fused.toml"
    scene.write_text(SCENE if case == "gas" else INTRUDER_SCENE)
    env = child_env()
    p = subprocess.run([sys.executable, "-c", SCRIPT, str(scene), case], capture_output=True, text=True, env=env)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "ok" in p.stdout


def test_gas_and_intruder_repeat_their_bits_on_two_threads(tmp_path):
    scene = tmp_path / "fused.toml"
    # 4000 beads: enough work per loop for both threads to add into the same cells (with float
    # atomics the bits then differ between the thread counts)
    scene.write_text(INTRUDER_SCENE.replace("count = 400", "count = 4000").replace(
        "size = [0.009, 0.009, 0.012]", "size = [0.009, 0.009, 0.024]").replace("cells = [6, 6, 8]", "cells = [6, 6, 16]"))
    env = child_env()
    got = []
    for threads in (1, 2):
        out = tmp_path / f"state_{threads}.npz"
        p = subprocess.run([sys.executable, "-c", SCRIPT, str(scene), "intruder", str(threads), str(out)],
                           capture_output=True, text=True, env=env)
        assert p.returncode == 0, p.stdout + p.stderr
        got.append(dict(np.load(out)))
    assert got[0].keys() == got[1].keys()
    for k in got[0]:
        np.testing.assert_array_equal(got[0][k], got[1][k], err_msg=k)
