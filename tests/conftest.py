"""Shared test set-up: one Taichi initialisation per test process (CPU, f64).

DPIB_TEST_ARCH picks another arch, DPIB_TEST_PRECISION ("f64" | "mixed") another precision for
the models the tests build in this process (physics/layout.py: the fields follow the backend's
precision, whatever the scene's time.precision says; runs in a subprocess go by their scene):
`DPIB_TEST_PRECISION=mixed pytest -n 0 tests/validation/test_fixed_bed.py` runs a validation
under time.precision = "mixed".

The suite runs in two pytest-xdist workers (pyproject.toml: -n 2 --dist loadfile), each
a process of its own with its own Taichi; a test file runs whole in one worker. Tests
that need another precision or arch run in a subprocess. Compile time counts on CI, so
modules build their Taichi objects once (module-scoped fixtures) and reuse them across
tests.
"""
import os

os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")
os.environ.setdefault("MPLBACKEND", "Agg")

import pytest  # noqa: E402

from dpib_taichi import backend  # noqa: E402


@pytest.fixture(scope="session", autouse=True)
def taichi_cpu_f64():
    backend.init(os.environ.get("DPIB_TEST_ARCH", "cpu"), os.environ.get("DPIB_TEST_PRECISION", "f64"))
    yield
