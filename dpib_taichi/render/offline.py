"""Frames after a run: re-render a run file's snapshots (``dpib render``).

Reads ``/snapshots/NNNNNN/particles/{position,velocity,radius}`` and the
snapshot's ``time`` attribute, and the box (``[domain] size``) and default
render settings (``[render]``, when the run had one) from the stored scene text
(root attribute ``scene``, parsed with :func:`dpib_taichi.scene.toml_text.loads`).
Colours, ranges, camera presets and the cutaway are those of the live
renderer (:mod:`.live`).

Every ``every``-th snapshot (the first and the last always) becomes frame k =
0, 1, ... in ``out/frames/frame_kkkkkk.png``; ``out/frames/frames.json`` records
which snapshot and which settings each frame was drawn from. A frame whose
file exists and whose record matches (same snapshot, same settings) is
skipped unless ``force``; the others are drawn. Frames numbered beyond the
last are removed, then ``out/<scene name>.mp4`` is assembled (GIF fallback).
"""
from __future__ import annotations

import json
import time as _time
from pathlib import Path

import numpy as np

from ..scene import toml_text
from .live import COLOUR_BY, INTRUDER_RGB, colour_range, colour_values, scene_cutaway, voidage_at

MANIFEST = "frames.json"


class OfflineError(Exception):
    """The run file cannot be rendered (missing, no snapshots, no box)."""


def run_settings(path) -> dict:
    """Box, scene name and the run's [render] settings (defaults filled) from a run file."""
    import h5py

    path = Path(path)
    if not path.is_file():
        raise OfflineError(f"{path}: no such run file")
    try:
        with h5py.File(path, "r") as f:
            text = f.attrs.get("scene")
            name = f.attrs.get("name")
            snaps = sorted(f["snapshots"].keys()) if "snapshots" in f else []
    except OSError as exc:
        raise OfflineError(f"{path}: not a readable HDF5 run file ({exc})") from None
    if text is None:
        raise OfflineError(f"{path}: no 'scene' attribute (not a dpib run file?)")
    data = toml_text.loads(str(text))
    try:
        box = tuple(float(a) for a in data["domain"]["size"])
    except (KeyError, TypeError, ValueError):
        raise OfflineError(f"{path}: the stored scene has no [domain] size") from None
    r = data.get("render", {})
    periodic = tuple(data["domain"].get("periodic", ()))
    return dict(box=box, periodic=periodic, name=str(name or data.get("name") or path.parent.name or "run"),
                snapshots=snaps, camera=r.get("camera", "oblique"),
                colour=r.get("colour_by", "velocity_z"), width=int(r.get("width", 640)),
                height=int(r.get("height", 480)), cutaway=bool(r.get("cutaway", True)))


def select(snapshots: list, every: int) -> list:
    """Every ``every``-th snapshot name, the last one always included."""
    if every < 1:
        raise OfflineError(f"--every {every}: must be >= 1")
    chosen = snapshots[::every]
    if snapshots and chosen[-1] != snapshots[-1]:
        chosen.append(snapshots[-1])
    return chosen


def render_run(path, out=None, every: int = 1, camera: str | None = None,
               colour: str | None = None, width: int | None = None, height: int | None = None,
               force: bool = False, fps: float = 20.0, log=print) -> dict:
    """Render the snapshots of run file ``path`` into ``out`` (default: the run's
    folder / ``render_<camera>_<colour>``). Returns {"drawn", "skipped", "frames",
    "video", "folder", "ms_per_frame"}. Needs ``dpib_taichi.backend.init`` first."""
    import h5py

    from .camera import PRESETS, Camera
    from .renderer import Renderer
    from .video import assemble_video, frame_path, list_frames, write_frame

    st = run_settings(path)
    camera = camera or st["camera"]
    colour = colour or st["colour"]
    width = int(width or st["width"])
    height = int(height or st["height"])
    if camera not in PRESETS:
        raise OfflineError(f"--camera {camera}: not one of {', '.join(PRESETS)}")
    if colour not in COLOUR_BY:
        raise OfflineError(f"--colour {colour}: not one of {', '.join(COLOUR_BY)}")
    if width < 16 or height < 16:
        raise OfflineError(f"frame size {width} x {height}: each side must be >= 16 px")
    if not st["snapshots"]:
        raise OfflineError(f"{path}: the run file holds no snapshots")
    out = Path(out) if out is not None else Path(path).parent / f"render_{camera}_{colour}"
    frames_dir = out / "frames"
    frames_dir.mkdir(parents=True, exist_ok=True)
    chosen = select(st["snapshots"], int(every))
    settings = dict(camera=camera, colour=colour, width=width, height=height, cutaway=st["cutaway"],
                    run=str(Path(path).resolve()))
    man_path = frames_dir / MANIFEST
    try:
        manifest = json.loads(man_path.read_text())
        if manifest.get("settings") != settings:
            manifest = {}
    except (OSError, ValueError):
        manifest = {}
    done = manifest.get("frames", {})
    todo = [k for k, name in enumerate(chosen)
            if force or done.get(str(k)) != name or not frame_path(frames_dir, k).exists()]
    cam = Camera.preset(camera, st["box"], aspect=width / height)
    cut = scene_cutaway(st["box"], cam, st["cutaway"])
    cmap, label, _ = COLOUR_BY[colour]
    elapsed = []
    if todo:
        with h5py.File(path, "r") as f:
            snaps = f["snapshots"]
            cap = max(int(snaps[chosen[k]]["particles"]["radius"].shape[0]) for k in todo)
            ren = Renderer(width, height, capacity=max(cap, 1))
            for k in todo:
                g = snaps[chosen[k]]
                p = g["particles"]
                x, v, r = (np.asarray(p[a]) for a in ("position", "velocity", "radius"))
                eps = None
                if colour == "voidage":
                    if "fluid" not in g:
                        raise OfflineError(f"{path}: --colour voidage needs snapshots with a gas (fluid/voidage)")
                    eps = voidage_at(x, np.asarray(g["fluid"]["voidage"]), st["box"], st["periodic"])
                val = colour_values(colour, x, v, r, eps)
                vmin, vmax = colour_range(colour, val)
                spheres, cut_k = (), cut
                if "intruder" in g:  # drawn, and the cutaway through its centre, as the live frames
                    X = np.asarray(g["intruder"]["position"], dtype=np.float64)
                    spheres = [(X, float(np.asarray(g["intruder"]["radius"])), INTRUDER_RGB)]
                    cut_k = scene_cutaway(st["box"], cam, st["cutaway"], centre=X)
                t0 = _time.perf_counter()
                img = ren.render_arrays(x, r, val, camera=cam, vmin=vmin, vmax=vmax, colormap=cmap,
                                        spheres=spheres, cutaway=cut_k, box=st["box"],
                                        time=float(g.attrs.get("time", 0.0)), label=label)
                write_frame(img, frames_dir, k)
                elapsed.append(_time.perf_counter() - t0)
                done[str(k)] = chosen[k]
                man_path.write_text(json.dumps(dict(settings=settings, frames=done), indent=1))
    for p in list_frames(frames_dir):  # frames of an earlier, longer selection
        try:
            if int(p.stem.rsplit("_", 1)[1]) >= len(chosen):
                p.unlink()
        except ValueError:
            pass
    done = {k: v for k, v in done.items() if int(k) < len(chosen)}
    man_path.write_text(json.dumps(dict(settings=settings, frames=done), indent=1))
    video = assemble_video(frames_dir, out=out / f"{st['name']}.mp4", fps=fps)
    warm = elapsed[1:] or elapsed
    res = dict(drawn=len(todo), skipped=len(chosen) - len(todo), frames=len(chosen), video=video,
               folder=frames_dir, ms_per_frame=1e3 * float(np.median(warm)) if warm else float("nan"))
    log(f"rendered {res['drawn']} frames, skipped {res['skipped']} existing"
        + (f" ({res['ms_per_frame']:.1f} ms a frame)" if warm else "") + f"; video {video}")
    return res
