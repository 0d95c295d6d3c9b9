"""Shared test helpers (imported as ``from support import ...``; pytest puts tests/ on sys.path)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def load_script(name: str):
    """Import ``scripts/<name>.py`` as a module (scripts are not a package)."""
    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod  # dataclasses and pickling look the module up by name
    spec.loader.exec_module(mod)
    return mod


def double_integrator(N: int, dt: float = 0.1):
    """A discrete double integrator as batched OCP callables: ``(A, B, f, jac)``."""
    A = np.array([[1.0, dt], [0.0, 1.0]])
    B = np.array([[0.5 * dt * dt], [dt]])

    def f(z, u, k):
        return z @ A.T + u @ B.T

    def jac(z, u, k):
        return np.broadcast_to(A, (len(k), 2, 2)), np.broadcast_to(B, (len(k), 2, 1))

    return A, B, f, jac


def central_difference_jacobian(fun, x, eps: float = 1e-6) -> np.ndarray:
    """``d fun / dx`` by central differences, the last axis of ``x`` differentiated.

    Truncation error O(eps^2) and round-off O(1e-16 / eps): about 1e-9 for O(1)
    smooth functions at eps = 1e-6.
    """
    cols = []
    for j in range(x.shape[-1]):
        e = np.zeros(x.shape[-1])
        e[j] = eps
        cols.append((fun(x + e) - fun(x - e)) / (2 * eps))
    return np.stack(cols, -1)


def nominal_mujoco_run(name: str):
    """``(scenario, trajectory, controller)``: the scenario's own controller flown on MuJoCo."""
    import quadsim

    sc = quadsim.scenario(name)
    ctrl = sc.controller()
    return sc, quadsim.simulate(sc, controller=ctrl, plant="mujoco"), ctrl
