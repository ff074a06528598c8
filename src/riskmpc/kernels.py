"""Conventions of the numba kernels (``@numba.njit(cache=True, nogil=True, error_model="numpy")`` functions next
to the formulation they compile: private to their module, or public where another module calls them).

numba compiles one machine-code specialisation per combination of argument types, and an array's type includes
its dtype, dimensions, layout and whether it is read-only. The planner's data arrive read-only from the frozen
types (``Prediction``, ``OccupancyGrid``, ``RangeScan``, ``Track``) or writable from a user's own arrays; a
kernel seeing a new combination inside the planning loop stops that step to compile it (about a second) and a
solver's time-budget model then reads the stall as its speed. So a kernel's data inputs are passed through
``frozen`` (one read-only, C-contiguous float64 type whatever the caller holds), its scratch and outputs are
the caller's fresh writable arrays, and the constructors compile every kernel on the types the loop uses
(``riskmpc.planning.perceive.compile_kernels`` and the solvers'); ``tests/test_planner.py`` checks that a closed
loop compiles nothing after them.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from riskmpc.types import FloatArray


def frozen(a: Any, dtype: Any = np.float64) -> FloatArray:
    """``a`` as a read-only C-contiguous array of ``dtype``: a read-only view when ``a`` is one already (no
    copy), else a converted copy or a view marked read-only."""
    arr = np.ascontiguousarray(a, dtype=dtype)
    if arr.flags.writeable:
        arr = arr.view()
        arr.flags.writeable = False
    return arr


def dispatchers() -> dict[str, Any]:
    """Every numba kernel of the package, by ``module.name`` (the modules that hold them imported)."""
    import importlib

    from numba.core.registry import CPUDispatcher

    out: dict[str, Any] = {}
    for name in ("riskmpc.model.dynamics", "riskmpc.mapping.occupancy", "riskmpc.mapping.static_points",
                 "riskmpc.planning.perceive", "riskmpc.planning.risk", "riskmpc.planning.costs.map",
                 "riskmpc.planning.solvers.lattice",
                 "riskmpc.planning.solvers.nlp.parameters",
                 "riskmpc.planning.solvers.nlp.window", "riskmpc.planning.solvers.acados.ocp",
                 "riskmpc.prediction.cv", "riskmpc.prediction.neighbours", "riskmpc.prediction.online",
                 "riskmpc.prediction.neural.fused", "riskmpc.prediction.neural.predictor"):
        mod = importlib.import_module(name)
        for attr, value in vars(mod).items():
            if isinstance(value, CPUDispatcher):
                out[f"{name}.{attr}"] = value
    return out
