"""Small checks and array types every layer uses (one definition each)."""

from __future__ import annotations

import math
import numbers

import numpy as np
import numpy.typing as npt

from mmteleop.errors import ConfigError

__all__ = ["FloatArray", "IntArray", "finite", "freeze", "readonly"]

FloatArray = npt.NDArray[np.float64]
"""A float64 array (angles in rad, times in s unless a name says otherwise)."""
IntArray = npt.NDArray[np.int64]


def finite(value: object, name: str, error: type[Exception] = ConfigError) -> float:
    """``value`` as a finite float, or ``error`` naming ``name`` and the bad value (a
    bool or a string is not a number)."""
    if type(value) is not float:  # the common case is checked by isfinite alone
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise error(f"{name} must be a real number, got {value!r}")
        value = float(value)
    if not math.isfinite(value):
        raise error(f"{name} must be finite, got {value!r}")
    return value


def readonly(a: npt.ArrayLike) -> FloatArray:
    """A read-only float64 copy of ``a`` (for values that are shared)."""
    out = np.array(a, dtype=np.float64)
    out.setflags(write=False)
    return out


def freeze(a: np.ndarray) -> np.ndarray:
    """Make ``a`` read-only in place (no copy) and return it."""
    a.setflags(write=False)
    return a
