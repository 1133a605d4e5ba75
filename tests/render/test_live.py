"""The live-render hook (dpib_taichi.render.live) in this process.

Reference: a frame drawn from the DEM's own fields (the hook's value kernel)
equals, pixel for pixel, the frame drawn from the same state copied to numpy
(the offline path: colour_values + Renderer.render_arrays), for every
colour_by; the schedule is round(interval / dt) steps and frame numbers are
ceil(step / every_steps).
"""
import numpy as np
import pytest

from dpib_taichi import model as model_mod
from dpib_taichi.render import live
from dpib_taichi.scene.load import load_scene
from tests.support import scene_toml, small_bed

SCENE = scene_toml(small_bed("live", [0.003, 0.003, 0.006], 60, 0.002, seed=4,
                              time=dict(dem_steps_per_collision=10),
                              render=dict(interval=0.0005, width=64, height=48)))


@pytest.fixture(scope="module")
def sim_model():
    scene = load_scene(text=SCENE, name="live")
    m = model_mod.build(scene, reuse=True)
    m.start()
    for _ in range(30):
        m.step()
    return scene, m


@pytest.fixture(scope="module")
def hook(sim_model, tmp_path_factory):
    scene, m = sim_model
    return live.LiveRender(m, scene, tmp_path_factory.mktemp("live"), log=lambda *a: None)


def test_schedule_and_frame_numbers(sim_model):
    scene, _ = sim_model
    every = live.render_steps(scene)
    assert every == max(1, round(0.0005 / scene.derived["dt"]))
    assert [live.frame_number(s, 10) for s in (0, 10, 20, 25, 30)] == [0, 1, 2, 3, 3]


@pytest.mark.parametrize("mode", [k for k in live.COLOUR_BY if k != "voidage"])  # no gas here: see test_voidage_colour.py
def test_live_frame_equals_offline_frame(sim_model, hook, mode):
    scene, m = sim_model
    hook.set_colour(mode)
    img = hook.frame(m.step_index, m.time)
    assert img.shape == (48, 64, 3)
    a = m.dem.arrays(by_pid=False)  # memory order, as the fields hold them
    val = live.colour_values(mode, a["position"], a["velocity"], a["radius"])
    vmin, vmax = live.colour_range(mode, val)
    cmap, label, _ = live.COLOUR_BY[mode]
    ref = hook.renderer.render_arrays(a["position"], a["radius"], val, camera=hook.camera, vmin=vmin,
                                      vmax=vmax, colormap=cmap, cutaway=hook.cutaway, box=hook.box,
                                      time=m.time, label=label)
    assert np.array_equal(img, ref)
    assert (img != 255).any(axis=-1).mean() > 0.05  # something was drawn


def test_hook_writes_numbered_frames_and_video(sim_model, hook):
    scene, m = sim_model
    hook(None)
    k = live.frame_number(m.step_index, hook.every_steps)
    assert (hook.frames_dir / f"frame_{k:06d}.png").exists()
    hook.finish(None)
    assert hook.video is not None and hook.video.exists()
    assert hook.video.stem == "live"
