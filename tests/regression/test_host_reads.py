"""Reads of device memory from the host, counted per step and per guard or output row, so that
they cannot creep back into the step loop (on a GPU each one is a synchronisation and a
transfer: at the paper's scale the loop must not wait on the host).

A read is what the host fetches from Taichi: an element of a field or ndarray from Python
scope (a vector field's element is one read per component), a ``to_numpy()``, or a kernel's
return value. They are counted by wrapping those entry points of Taichi for the length of a
block. The bounds are the design's:
- a DEM step: 1 (the list-rebuild flag the drift sets; physics/dem/lists.py);
- a flow step on a small grid: 1 more (the one-launch pressure solve's result);
- a guard: 4 (the flags, the diagnostic sums, the intruder's packed state, the clamped cells);
- a series row with the intruder's row: 6 (the sums with max overlap and escapes, the intruder,
  and the gas's clamped cells, pressure drop, mean voidage, and its momentum with the walls' force
  in one read).
"""
import importlib

import pytest

from dpib_taichi import model as model_mod
from dpib_taichi.scene import toml_text
from dpib_taichi.scene.load import load_scene
from dpib_taichi.simulation import Simulation

SCENE = {"name": "reads", "domain": {"size": [0.024, 0.024, 0.036], "on_escape": "remove"},
         "particles": {"diameter": 1e-3, "density": 2500.0, "count": 300, "seed": 1},
         "contact": {"k_n": 100.0, "e_n": 0.97, "e_t": 0.33, "friction": 0.1, "max_overlap": 0.3},
         "fluid": {"density": 1.2, "viscosity": 1.8e-5, "cells": [6, 6, 9]},
         "intruder": {"diameter": 0.012, "density": 2500.0, "above_bed": 5e-4, "velocity": 1.0},
         "time": {"end": 0.01}}


class Reads:
    """Counts the host's reads of device memory while patched in (see the module docstring)."""

    def __init__(self, monkeypatch):
        self.n = 0
        field = importlib.import_module("taichi.lang.field")
        matrix = importlib.import_module("taichi.lang.matrix")
        kernel = importlib.import_module("taichi.lang.kernel_impl")
        ndarray = importlib.import_module("taichi.lang._ndarray")

        def counted(cls, name, per_call):
            orig = getattr(cls, name)

            def wrapper(obj, *a, **k):
                self.n += per_call(obj)
                return orig(obj, *a, **k)
            monkeypatch.setattr(cls, name, wrapper)

        one = lambda obj: 1  # noqa: E731
        counted(field.ScalarField, "__getitem__", one)
        counted(matrix.MatrixField, "__getitem__", lambda obj: obj.n * obj.m)
        for cls in (field.ScalarField, matrix.MatrixField, ndarray.ScalarNdarray, matrix.VectorNdarray,
                    matrix.MatrixNdarray):
            counted(cls, "to_numpy", one)
        for cls in (ndarray.ScalarNdarray, matrix.VectorNdarray, matrix.MatrixNdarray):
            counted(cls, "__getitem__", one)
        counted(kernel.Kernel, "launch_kernel", lambda obj: 1 if obj.return_type else 0)

    def __call__(self, fn):
        before = self.n
        fn()
        return self.n - before


@pytest.fixture(scope="module")
def sim():
    m = model_mod.build(load_scene(text=toml_text.dumps(SCENE), name="reads"))
    m.start()
    for _ in range(2 * m.n_sub):  # past the first flow steps and the lists' first rebuilds
        m.step()
    return Simulation(m, None, quiet=True)


def test_the_counter_sees_reads(monkeypatch, sim):
    """The counter itself: a 0-d vector element is 3 reads, a to_numpy 1."""
    reads = Reads(monkeypatch)
    body = sim.model.body
    assert reads(lambda: body.x[None]) == 3
    assert reads(lambda: body.x.to_numpy()) == 1


def test_reads_per_step(monkeypatch, sim):
    m = sim.model
    reads = Reads(monkeypatch)
    while m.step_index % m.n_sub != 1:
        m.step()
    per_dem_step = [reads(m.step) for _ in range(m.n_sub - 1)]
    with_flow_step = reads(m.step)
    assert m.step_index % m.n_sub == 1  # the last step began with a flow step
    assert max(per_dem_step) <= 1, per_dem_step
    assert with_flow_step <= 2, with_flow_step


def test_reads_per_guard_and_row(monkeypatch, sim):
    reads = Reads(monkeypatch)
    assert reads(sim.guard) <= 4
    assert reads(lambda: (sim.series_row(), sim.intruder_row())) <= 6


def test_reads_per_pressure_solve_on_the_per_kernel_path(monkeypatch):
    """The per-kernel pressure solve (a GPU's, or a CPU grid too large for the one-launch solve;
    here a 16^3 grid with a parallel fine level, whole_solve off) reads the device at most 4
    times a solve once the iteration count is steady (the diagonal's check with the rhs and
    warm-start norms, the check after the predicted count, at most one more, the true residual),
    where checking every two iterations reads 1 + k/2 + 1 times (5 here, 6 before the diagonal
    check joined the norms' read). Reference for the answer: each solve still meets its
    tolerance on the true residual, in no more iterations than one checked every iteration
    needs plus one."""
    import numpy as np

    from dpib_taichi.physics.fluid.pressure import PressureSolver
    from tests.validation.test_poisson import TOP_DIRICHLET, manufactured

    h, a, b, _ = manufactured(16)
    s = PressureSolver((16, 16, 16), h, bc=TOP_DIRICHLET, method="mgpcg", whole_solve=False, serial_below=64)
    assert not s._whole and not s._levels[0].serial
    for f, v in zip((s.a_x, s.a_y, s.a_z), a):
        f.from_numpy(v)
    reads = Reads(monkeypatch)
    s.b.from_numpy(b)
    s.solve(tol=1e-8, max_iter=200)
    counts = []
    for k in range(1, 9):  # a slowly changing rhs, warm started: a flow step's sequence of solves
        bk = b * (1.0 + 0.02 * k) + 0.01 * k * np.sin(np.arange(b.size)).reshape(b.shape)
        p0 = s.p.to_numpy()
        s.b.from_numpy(bk)
        n = reads(lambda: counts.append(s.solve(tol=1e-8, max_iter=200)))
        s.p.from_numpy(p0)
        each = s.solve(tol=1e-8, max_iter=200, check_every=1)  # the same solve, checked every iteration
        assert counts[-1][1] <= 1e-8 and counts[-1][0] <= each[0] + 1, (k, counts[-1], each)
        if k >= 3:
            assert n <= 4, (k, n, counts)
