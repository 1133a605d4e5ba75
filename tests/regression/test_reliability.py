"""The memory estimate of `dpib check` against what the model allocates.

Reference: the estimate (scene.derived["memory_bytes"]) equals the bytes of every Taichi field
and ndarray the model allocates, exactly (both are read from the same field tables).
"""
from __future__ import annotations


import pytest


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




def test_memory_estimate_equals_what_the_model_allocates():
    """The estimate of `dpib check` (scene.derived["memory_bytes"]) equals the bytes of every
    Taichi field and ndarray reachable from the built Model, exactly: a DEM scene, and one with
    gas and an intruder (grid, pressure solver with its multigrid levels, exchange, immersed
    boundary). Both use the same field tables (physics/layout.py)."""
    import taichi as ti

    from dpib_taichi import backend, model
    from dpib_taichi.scene.load import load_scene
    backend.init("cpu", "f64")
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
    for text in (SCENE, gas):
        sc = load_scene(text=text, place=False)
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
        assert total == sc.derived["memory_bytes"], (text[-60:], total, sc.derived["memory_bytes"])
