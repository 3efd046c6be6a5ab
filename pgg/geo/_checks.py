"""Shared input checks for pgg.geo: shapes and finiteness, errors that name the field."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from pgg.errors import InvalidInput

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


def first_bad(mask: BoolArray) -> int:
    """Index of the first True entry of a (N, ...) mask (reduced over trailing axes)."""
    flat = mask.reshape(mask.shape[0], -1).any(axis=1) if mask.ndim > 1 else mask
    return int(np.flatnonzero(flat)[0])


def as_points(values: npt.ArrayLike, field: str, dim: int) -> FloatArray:
    """Return ``values`` as a finite float array of shape (N, dim); (dim,) becomes (1, dim)."""
    try:
        arr = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(field, f"must be numeric, shape (N, {dim})") from exc
    if arr.ndim == 1 and arr.shape[0] == dim:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != dim:
        raise InvalidInput(field, f"expected shape (N, {dim}), got {arr.shape}")
    check_finite(arr, field)
    return arr


def as_vector(values: npt.ArrayLike, field: str, n: int | None = None) -> FloatArray:
    """Return ``values`` as a finite float array of shape (n,); a scalar is broadcast."""
    try:
        arr = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidInput(field, "must be numeric") from exc
    if arr.ndim == 0 and n is not None:
        arr = np.full(n, float(arr))
    arr = np.atleast_1d(arr)
    if arr.ndim != 1 or (n is not None and arr.shape[0] != n):
        want = f"({n},)" if n is not None else "(N,)"
        raise InvalidInput(field, f"expected shape {want}, got {arr.shape}")
    check_finite(arr, field)
    return arr


def as_matrices(values: npt.ArrayLike, field: str, n: int) -> FloatArray:
    """Return ``values`` as finite (n, 3, 3); one (3, 3) matrix is broadcast to all n."""
    arr = np.asarray(values, dtype=np.float64)
    if arr.shape == (3, 3):
        arr = np.broadcast_to(arr, (n, 3, 3)).copy()
    if arr.shape != (n, 3, 3):
        raise InvalidInput(field, f"expected shape ({n}, 3, 3), got {arr.shape}")
    check_finite(arr, field)
    return arr


def check_finite(arr: FloatArray, field: str) -> None:
    """Raise InvalidInput naming ``field`` and the first index holding NaN or inf."""
    bad = ~np.isfinite(arr)
    if np.any(bad):
        where = f" at index {first_bad(bad)}" if arr.ndim >= 1 else ""
        raise InvalidInput(field, f"must be finite, got NaN or inf{where}")


def check_nonnegative(arr: FloatArray, field: str) -> None:
    """Raise InvalidInput naming ``field`` and the first negative entry's index."""
    bad = arr < 0.0
    if np.any(bad):
        raise InvalidInput(field, f"must be >= 0 at index {first_bad(bad)}")
