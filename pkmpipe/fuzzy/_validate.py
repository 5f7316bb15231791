"""Input checks shared by the estimators (no torch import)."""

from __future__ import annotations

from typing import Any

import numpy as np

from pkmpipe.exceptions import DataError


def as_matrix(name: str, A: Any, ncols: int | None = None, nrows: int | None = None) -> np.ndarray:
    """``A`` as a finite float64 array of shape ``(n, d)``, ``n >= 1`` (``d = ncols``,
    ``n = nrows`` where given: targets have one row per input row); else :class:`DataError`."""
    try:
        M = np.asarray(A, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise DataError(f"{name} must be a numeric array: {e}") from e
    if M.ndim != 2 or M.shape[0] < 1 or M.shape[1] < 1:
        raise DataError(f"{name} has shape {M.shape}; expected a 2-D array (n, d) with n >= 1")
    if ncols is not None and M.shape[1] != ncols:
        raise DataError(f"{name} has {M.shape[1]} columns; expected {ncols}")
    if nrows is not None and M.shape[0] != nrows:
        raise DataError(f"{name} has {M.shape[0]} rows; the inputs have {nrows}")
    if not np.isfinite(M).all():
        raise DataError(f"{name} holds NaN or infinite values")
    return M
