"""Where prepared beds are cached: the key of what defines a bed, and its path.

A scene may take its beads from a bed-preparation scene, ``particles.prepare = "bed.toml"``
(a path relative to the scene file). The bed is the last snapshot of running that scene to
its end (as ``dpib prepare`` does), stored once as ``<cache>/<name>-<key>/bed.h5`` and read
again by every later run or sweep point. The key is the SHA-256 of the preparation scene as
validated (every key with its default filled in, canonical TOML) and the package version, so
changing any parameter of the preparation, or the code, makes a new bed; editing the impact
scene (intruder speed, end time...) does not.

Cache folder: ``$DPIB_BED_CACHE`` if set, else ``~/.cache/dpib_taichi/beds``. The bed is
prepared by :func:`dpib_taichi.runner.ensure_bed` in ``<name>-<key>.partial`` and renamed into
place when complete, so a stopped preparation never leaves a half bed behind (the next process
that needs the bed continues it from its checkpoint); it holds the lock ``<name>-<key>.lock``
meanwhile, so a second process that needs the same bed (another sweep point) waits for it
instead of preparing it twice. This module only names things: it runs nothing and imports
nothing of the package but its version.
"""
from __future__ import annotations

import hashlib
import json
import os

from . import __version__


def cache_root() -> str:
    return os.environ.get("DPIB_BED_CACHE") or os.path.join(os.path.expanduser("~"), ".cache", "dpib_taichi", "beds")


def resolve(prepare: str, base: str | None) -> str:
    """The preparation scene's path: absolute, or relative to the folder of the scene naming it."""
    if os.path.isabs(prepare) or base is None:
        return prepare
    return os.path.normpath(os.path.join(base, prepare))


def bed_key(prep_scene) -> str:
    """SHA-256 (first 16 hex digits) of the validated preparation scene and the code version."""
    canon = json.dumps({"data": _plain(prep_scene.data), "version": __version__}, sort_keys=True)
    return hashlib.sha256(canon.encode()).hexdigest()[:16]


def _plain(x):
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    return x


def bed_path(prep_scene) -> str:
    return os.path.join(cache_root(), f"{prep_scene.name}-{bed_key(prep_scene)}", "bed.h5")
