"""The settling sphere of ten Cate et al. (2002), importable.

Used by tests/validation/test_ten_cate.py (its docstring has the set-up, the reference and the
measured numbers) and by benchmarks/accuracy.py (case ``ten_cate``: the peak settling velocity's
error against D/h). Scenes: scenes/validation/ten_cate_E2.toml and ten_cate_E4.toml (D/h = 5.09
as written; :data:`FINE` overrides the grid to D/h = 8.09).
"""
import time
from pathlib import Path

import numpy as np

from dpib_taichi import model as model_mod
from dpib_taichi.scene.load import load_scene

SCENES = Path(__file__).resolve().parents[1] / "scenes" / "validation"
U_MAX = {"E2": 0.953 * 0.05992, "E4": 0.955 * 0.12839}  # measured peaks, m/s (ten Cate et al. 2002)
FINE = ("fluid.cells=[54,54,86]",)  # D/h = 8.09 (h = 1.852 x 1.852 x 1.860 mm)


def scene_path(case: str) -> Path:
    return SCENES / f"ten_cate_{case}.toml"


def settle(case: str, overrides=()):
    """Run the scene to its end time; returns (downward speed after each flow step, m/s, times,
    wall seconds)."""
    t0 = time.perf_counter()
    sc = load_scene(str(scene_path(case)), overrides=list(overrides))
    m = model_mod.build(sc, reuse=True)
    m.start()
    n_sub = m.n_sub
    speed, times = [], []
    for s in range(sc.derived["end_steps"]):
        m.step()
        if (s + 1) % n_sub == 0:
            speed.append(-m.body.state()["velocity"][2])
            times.append(m.time)
    return np.asarray(speed), np.asarray(times), time.perf_counter() - t0
