"""Argument checks shared by every layer: each returns the value as a float (or array) or raises a
``ValueError`` that names the argument and the value it got."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["check_rng", "finite", "finite_array", "nonneg", "points", "positive"]


def finite(name: str, value: Any) -> float:
    """``value`` as a finite float."""
    return _number(name, value, "real", lambda f: True, "finite")


def positive(name: str, value: Any) -> float:
    """``value`` as a finite float > 0."""
    return _number(name, value, "positive", lambda f: f > 0, "a positive finite number")


def nonneg(name: str, value: Any) -> float:
    """``value`` as a finite float >= 0."""
    return _number(name, value, "non-negative", lambda f: f >= 0, "a non-negative finite number")


def _number(name: str, value: Any, kind: str, ok: Callable[[float], bool], wanted: str) -> float:
    """``float(value)``; else "<name> must be a <kind> number", and unless finite and ``ok``, "<name> must be
    <wanted>"."""
    try:
        f = float(value)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"{name} must be a {kind} number, got {value!r}") from None
    if not (math.isfinite(f) and ok(f)):
        raise ValueError(f"{name} must be {wanted}, got {value!r}")
    return f


def points(name: str, value: Any) -> NDArray[np.float64]:
    """``value`` as a finite float array of shape (..., 2)."""
    try:
        p = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a numeric array of shape (..., 2), got {value!r}") from None
    if p.ndim < 1 or p.shape[-1] != 2:
        raise ValueError(f"{name} must have shape (..., 2), got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"{name} must be finite, got non-finite values")
    return p


def finite_array(name: str, value: Any) -> NDArray[np.float64]:
    """``value`` as a finite float array of any shape."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a numeric array, got {value!r}") from None
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got non-finite values in {name}")
    return arr


def check_rng(rng: Any) -> None:
    """``rng`` must be a ``numpy.random.Generator``, the only source of randomness a caller passes in."""
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
