"""Pressure solver on a manufactured solution: second-order finite volumes.

Problem (the same as tests/validation/test_poisson.py): on the box [0, 1] x [0, 0.8] x [0, 1.2]
with n^3 cells solve div(a grad p) = b with

    p = cos(pi x / Lx) cos(pi y / Ly) cos(pi z / (2 Lz)),
    a = 1 + 0.5 sin(2 pi x / Lx) cos(pi y / Ly) + 0.3 z / Lz,

Neumann on x-, x+, y-, y+, z- and p = 0 (Dirichlet) on z+; b is div(a grad p) of the exact p at
the cell centres, a is sampled on the faces. Reference: the exact p at the cell centres. The
7-point finite-volume operator is second order: the max and RMS errors fall as h^2 once the
solve's residual is far below the discretisation error.
"""
from __future__ import annotations

import time

import numpy as np

L = (1.0, 0.8, 1.2)


def _coef(x, y, z):
    return 1.0 + 0.5 * np.sin(2 * np.pi * x / L[0]) * np.cos(np.pi * y / L[1]) + 0.3 * z / L[2]


def manufactured(n: int):
    """Spacings, face coefficients (a_x, a_y, a_z), rhs b and exact p on an n^3 grid."""
    h = [L[d] / n for d in range(3)]
    c = [(np.arange(n) + 0.5) * h[d] for d in range(3)]
    f = [np.arange(n + 1) * h[d] for d in range(3)]
    X, Y, Z = np.meshgrid(*c, indexing="ij")
    kx, ky, kz = np.pi / L[0], np.pi / L[1], 0.5 * np.pi / L[2]
    cx, cy, cz = np.cos(kx * X), np.cos(ky * Y), np.cos(kz * Z)
    p = cx * cy * cz
    px = -kx * np.sin(kx * X) * cy * cz
    py = -ky * cx * np.sin(ky * Y) * cz
    pz = -kz * cx * cy * np.sin(kz * Z)
    ax = np.pi / L[0] * np.cos(2 * np.pi * X / L[0]) * np.cos(np.pi * Y / L[1])
    ay = -0.5 * np.sin(2 * np.pi * X / L[0]) * np.pi / L[1] * np.sin(np.pi * Y / L[1])
    az = 0.3 / L[2]
    b = ax * px + ay * py + az * pz - _coef(X, Y, Z) * (kx ** 2 + ky ** 2 + kz ** 2) * p
    a = (_coef(*np.meshgrid(f[0], c[1], c[2], indexing="ij")),
         _coef(*np.meshgrid(c[0], f[1], c[2], indexing="ij")),
         _coef(*np.meshgrid(c[0], c[1], f[2], indexing="ij")))
    return h, a, b, p


def solve(n: int, method: str, tol: float, dtype, max_iter: int = 10 ** 7) -> dict:
    """Solve the n^3 manufactured problem once with method ("mgpcg", "cg", "jacobi") to the
    relative residual tol; returns a row: iterations, rel_residual, max_error, rms_error,
    wall_s (the timed solve from p = 0) and first_call_s (a first, compiling call of two
    iterations on the new solver object, untimed in wall_s). dtype: the numpy float of the
    Taichi precision (backend.np_real()). Raises SolverNotConverged past max_iter."""
    from dpib_taichi.physics.fluid.pressure import PressureSolver, SolverNotConverged
    h, a, b, exact = manufactured(n)
    solver = PressureSolver((n, n, n), h, {"z+": ("dirichlet", 0.0)}, method=method)
    for field, arr in zip((solver.a_x, solver.a_y, solver.a_z, solver.b), (*a, b)):
        field.from_numpy(arr.astype(dtype))
    solver.p.from_numpy(np.zeros((n, n, n), dtype))
    t0 = time.perf_counter()
    try:  # first call: compiles the kernels this object needs
        solver.solve(tol=tol, max_iter=2, check_every=1)
    except SolverNotConverged:
        pass
    first = time.perf_counter() - t0
    solver.p.from_numpy(np.zeros((n, n, n), dtype))
    t0 = time.perf_counter()
    iters, rel = solver.solve(tol=tol, max_iter=max_iter)
    wall = time.perf_counter() - t0
    err = solver.p.to_numpy() - exact
    return dict(method=method, n=n, cells=n ** 3, iterations=iters, rel_residual=rel,
                max_error=float(np.abs(err).max()), rms_error=float(np.sqrt((err ** 2).mean())),
                wall_s=wall, first_call_s=first)


def column_discrete(nz: int, lz: float) -> np.ndarray:
    """The exact discrete solution (f64, a direct solve) of d2p/dz2 = 1 on nz cells of a column
    of height lz: Neumann at z- (no flux), p = 0 on the z+ face (the ghost -p), cell-centred
    7-point finite volumes (the x and y terms vanish: p does not vary across)."""
    h2 = (lz / nz) ** 2
    A = np.zeros((nz, nz))
    for k in range(nz):
        A[k, k] = -2.0 / h2
        if k > 0:
            A[k, k - 1] = 1.0 / h2
        if k < nz - 1:
            A[k, k + 1] = 1.0 / h2
    A[0, 0] += 1.0 / h2          # no flux through z-
    A[-1, -1] -= 1.0 / h2        # p = 0 on the z+ face: the ghost value is -p
    return np.linalg.solve(A, np.ones(nz))


def roundoff_column(shape, method: str, tol: float, dtype, serial_below=None) -> dict:
    """The round-off stop's case (pressure/solver.py): div grad p = 1 in a column periodic in x
    and y, closed at z-, p = 0 on z+, from p = 0 to the relative residual tol. The uniform rhs
    is the lowest mode, where ||L|| ||p|| / ||b|| is largest (~ the condition number), so in f32
    the residual stalls above tolerances that other right-hand sides reach. Returns
    iterations, rel_residual, at_roundoff, the forward error ||p - p_exact|| / ||p_exact||
    against the discrete solution (column_discrete) and kappa, the 1-D operator's condition
    number (2-norm), which bounds it: error <= kappa * backward error (first order)."""
    from dpib_taichi.physics.fluid.pressure import PressureSolver
    nx, ny, nz = (int(c) for c in shape)
    lz = 1.0
    solver = PressureSolver((nx, ny, nz), (1.0 / nx, 1.0 / ny, lz / nz), {"z+": ("dirichlet", 0.0)},
                            method=method, periodic=("x", "y"), serial_below=serial_below)
    for field in (solver.a_x, solver.a_y, solver.a_z, solver.b):
        field.fill(1.0)
    solver.p.fill(0.0)
    iters, rel = solver.solve(tol=tol, max_iter=1000)
    exact = column_discrete(nz, lz)
    p = solver.p.to_numpy().astype(np.float64)
    err = float(np.linalg.norm(p - exact) / np.linalg.norm(np.broadcast_to(exact, p.shape)))
    h2 = (lz / nz) ** 2
    A = np.diag(np.full(nz, -2.0)) + np.diag(np.ones(nz - 1), 1) + np.diag(np.ones(nz - 1), -1)
    A[0, 0] += 1.0
    A[-1, -1] -= 1.0
    kappa = float(np.linalg.cond(A / h2))
    return dict(iterations=iters, rel_residual=rel, at_roundoff=solver.at_roundoff, forward_error=err,
                kappa=kappa, eps=float(np.finfo(dtype).eps))
