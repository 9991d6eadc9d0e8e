"""Argument validation shared by the controllers: errors name the bad value."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["check_finite", "check_positive", "as_axes"]


def check_finite(name: str, value: float) -> None:
    """Raise ``ValueError`` naming ``name`` when ``value`` is NaN or infinite."""
    try:
        ok = math.isfinite(value)
    except TypeError as exc:  # e.g. None or a string
        raise ValueError(f"{name} must be a finite number, got {value!r}") from exc
    if not ok:
        raise ValueError(f"{name} must be a finite number, got {value!r}")


def check_positive(name: str, value: float, *, allow_zero: bool = False) -> None:
    """Raise ``ValueError`` naming ``name`` unless ``value`` is finite and > 0 (>= 0 if allowed)."""
    check_finite(name, value)
    if value < 0.0 or (value == 0.0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be {bound}, got {value!r}")



def as_axes(name: str, value, n_axes: int) -> np.ndarray:
    """Broadcast a scalar or a length-``n_axes`` sequence to a float64 array of shape (n_axes,)."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        arr = np.full(n_axes, float(arr))
    if arr.shape != (n_axes,):
        raise ValueError(f"{name} must be a scalar or have shape ({n_axes},), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()!r}")
    return arr
