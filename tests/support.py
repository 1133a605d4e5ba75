"""What the tests share: the repository root, the ``dpib`` command in a subprocess, scenes built
from dicts and models on one cached DEM per capacity (so the compiled kernels are shared).

Imported as ``from tests.support import ...`` (tests/ is a package; pytest puts the repository
root on the path through tests/conftest.py).
"""
from __future__ import annotations

import copy
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from dpib_taichi import model as model_mod
from dpib_taichi.scene import toml_text
from dpib_taichi.scene.load import load_scene

ROOT = Path(__file__).resolve().parents[1]


def child_env(**extra):
    """The environment a child process of a test runs in: the parent's, without Taichi's
    version check (no network on CI), off-screen plots, this checkout first on the path (the
    child imports the dpib_taichi under test), plus ``extra``."""
    path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)
    return dict(os.environ, TI_SKIP_VERSION_CHECK="ON", MPLBACKEND="Agg", PYTHONPATH=path, **extra)


def dpib(*args, check=True, env=None, cwd=ROOT, **kw):
    """Run ``python -m dpib_taichi ARGS`` in a subprocess (output captured as text); with
    ``check``, fail the test with the command's output when it exits non-zero."""
    p = subprocess.run([sys.executable, "-m", "dpib_taichi", *map(str, args)], capture_output=True,
                       text=True, env=env if env is not None else child_env(), cwd=cwd, **kw)
    if check and p.returncode != 0:
        raise AssertionError(f"dpib {' '.join(map(str, args))} -> {p.returncode}\n{p.stdout}\n{p.stderr}")
    return p


GLASS = dict(density=2500.0, diameter=5e-4)
TABLE1 = dict(k_n=100.0, e_n=0.97, e_t=0.33, friction=0.1)

# Table 1's contact made strongly dissipative (e_n = 0.5): small poured beds settle in a few ms.
DISSIPATIVE = dict(k_n=100.0, e_n=0.5, e_t=0.33, friction=0.1)


def small_bed(name, size, count, end, *, seed=None, diameter_std=None, **sections):
    """A scene (dict) of ``count`` 0.5 mm glass beads filled from the lattice into a closed box of
    ``size`` (m) under gravity, the DISSIPATIVE contact, run to ``end`` (s); each of
    ``sections`` (e.g. ``time={...}``, ``output={...}``, ``render={...}``) merged key by key."""
    particles = dict(diameter=5e-4, density=2500.0, count=count)
    if diameter_std is not None:
        particles["diameter_std"] = diameter_std
    if seed is not None:
        particles["seed"] = seed
    data = {"name": name, "domain": {"size": list(size)}, "particles": particles,
            "contact": dict(DISSIPATIVE), "time": {"end": end}}
    for section, keys in sections.items():
        data.setdefault(section, {}).update(keys)
    return data


def scene_toml(data):
    """A scene dict as TOML text."""
    return toml_text.dumps(copy.deepcopy(data))


# A valid two-bead scene (0.5 mm glass, Table 1 contact of Xu et al. 2013) for the schema tests.
PAIR = {
    "name": "pair",
    "domain": {"size": [0.004, 0.004, 0.004]},
    "particles": {"diameter": 5e-4, "density": 2500.0,
                  "positions": [[0.0017, 0.002, 0.002], [0.0023, 0.002, 0.002]],
                  "velocities": [[0.1, 0.0, 0.0], [-0.1, 0.0, 0.0]]},
    "contact": {"k_n": 100.0, "e_n": 0.97, "e_t": 0.33, "friction": 0.1},
    "time": {"end": 0.005},
}


def edited_text(base, edits):
    """base with edits [("section.key", value), ...] applied in order (None deletes), as TOML text."""
    data = copy.deepcopy(base)
    for dotted, value in edits:
        *head, last = dotted.split(".")
        d = data
        for part in head:
            d = d.setdefault(part, {})
        if value is None:
            d.pop(last, None)
        else:
            d[last] = value
    return toml_text.dumps(data)


def scene_from(domain, particles, contact, time, output=None, name="test", fluid=None):
    data = dict(name=name, domain=domain, particles=particles, contact=contact, time=time)
    if output:
        data["output"] = output
    if fluid:
        data["fluid"] = fluid
    return load_scene(text=toml_text.dumps(copy.deepcopy(data)), name=name)


def started_model(scene):
    """A Model on a cached DEM (shared compiled kernels), loaded and primed."""
    m = model_mod.build(scene, reuse=True)
    m.start()
    return m


def track(m, steps, every=1):
    """Run steps; return arrays (k, n, 3) of position, velocity, angular velocity and forces per
    sample, the beads' rows in pid order (the memory order changes at each reorder)."""
    xs, vs, ws, fs = [], [], [], []
    n = m.dem.n[None]
    for s in range(steps):
        m.step()
        if (s + 1) % every == 0:
            order = np.argsort(m.dem.pid.to_numpy()[:n])
            xs.append(m.dem.x.to_numpy()[:n][order])
            vs.append(m.dem.v.to_numpy()[:n][order])
            ws.append(m.dem.w.to_numpy()[:n][order])
            fs.append(m.dem.f.to_numpy()[:n][order])
    return np.array(xs), np.array(vs), np.array(ws), np.array(fs)
