"""Bed preparation: fill through an upflow, fluidize, defluidize, settle; save the bed.

Reference: the prepared bed ends at rest (rms bead speed below 1% of sqrt(g d)),
flat to within one bead diameter (range of the per-column bed tops), with an interior solid
fraction in [0.58, 0.64] (Xu et al. 2013 report about 0.62 for their fluidized-then-settled
bed of 0.5 mm glass). The bed file is read back through `particles.from`.
Scene: scenes/bed_small.toml (1,500 beads, 6 x 6 mm, 0.3 m/s then a ramp to zero).

Minimum fluidization (a bed of its own): tests/validation/test_minimum_fluidization.py
(a file of its own so that the two long runs go to the two test workers).
"""
import contextlib
import io
import os

import h5py
import numpy as np
import pytest

from dpib_taichi import cli
from dpib_taichi.scene import toml_text
from dpib_taichi.scene.load import load_scene
from tests.support import ROOT



SCENE = os.path.join(ROOT, "scenes", "bed_small.toml")


@pytest.fixture(scope="module")
def prepared(tmp_path_factory):
    """The small bed, prepared once for this module: its folder (bed.h5, run.h5)."""
    out = tmp_path_factory.mktemp("prepared") / "bed"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = cli.main(["prepare", SCENE, "--out", str(out), "--quiet"])
    print(buf.getvalue())
    assert rc == 0
    return out


def test_prepare_small_bed(prepared):
    out = prepared
    with h5py.File(out / "bed.h5", "r") as f:
        phi = float(f.attrs["solid_fraction"])
        flat = float(f.attrs["flatness"])
        g = f["snapshots/000000/particles"]
        v = np.asarray(g["velocity"])
        r = np.asarray(g["radius"])
    with h5py.File(out / "run.h5", "r") as f:
        assert f.attrs["status"] == "finished"
    d = 2 * r.mean()
    v_rms = np.sqrt(np.mean(np.sum(v ** 2, axis=1)))
    assert v_rms < 0.01 * np.sqrt(9.81 * d)
    assert flat < d
    assert 0.58 <= phi <= 0.64
    # the bed file feeds a new scene
    text = open(SCENE).read()
    data = toml_text.loads(text)
    data["particles"] = dict(density=2500.0, **{"from": str(out / "bed.h5")})
    # the bed's sampled mean diameter is a little above 0.5 mm: 1.5 mm cells would be under 3 d
    data["fluid"]["cells"] = [3, 3, 10]
    sc = load_scene(text=toml_text.dumps(data), name="from_bed")
    assert sc.beads.n == len(r)
