"""The array namespace of an argument: the model runs on numpy arrays and torch tensors alike."""

from __future__ import annotations

from typing import Any

import numpy as np


def namespace(*arrays: Any) -> Any:
    """``torch`` if any argument is a torch tensor, else ``numpy``."""
    for a in arrays:
        if type(a) is np.ndarray:
            continue
        if type(a).__module__.startswith("torch"):
            import torch

            return torch
    return np


def stack_last(xp: Any, items: list[Any]) -> Any:
    """Stack along a new last axis (``np.stack(..., axis=-1)`` / ``torch.stack(..., dim=-1)``)."""
    return xp.stack(items, -1)


def first_to_last(xp: Any, a: Any) -> Any:
    """``a`` ``(k, ...)`` viewed as ``(..., k)`` (``np.moveaxis`` / ``torch.movedim``)."""
    return a.transpose((*range(1, a.ndim), 0)) if xp is np else a.movedim(0, -1)


def flip_first(xp: Any, a: Any) -> Any:
    """``a`` reversed along its first axis (a view in numpy, ``torch.flip`` copies)."""
    return a[::-1] if xp is np else a.flip(0)


def permute(xp: Any, a: Any, axes: tuple[int, ...]) -> Any:
    """``a`` with its axes in the order ``axes`` (``np.transpose`` / ``torch.permute``)."""
    return a.transpose(axes) if xp is np else a.permute(axes)


def constant(xp: Any, values: Any, like: Any) -> Any:
    """``values`` as an array of ``like``'s namespace and float dtype (for broadcasting)."""
    if xp is np:
        return np.asarray(values, dtype=float)
    return xp.as_tensor(values, dtype=like.dtype)


def solve(xp: Any, A: Any, b: Any) -> Any:
    """``A⁻¹ b`` batched over leading axes (``A`` ``(..., n, n)``, ``b`` ``(..., n, k)``).

    numpy: a row whose ``A`` is singular gives NaN instead of failing the whole batch (a plant
    simulation or a rollout that meets a singularity marks that move alone diverged); torch as
    ``torch.linalg.solve`` (autograd).
    """
    if xp is not np:
        return xp.linalg.solve(A, b)
    try:
        return np.linalg.solve(A, b)
    except np.linalg.LinAlgError:
        shape = np.broadcast_shapes(A.shape[:-2], b.shape[:-2])
        A_ = np.broadcast_to(A, (*shape, *A.shape[-2:])).reshape(-1, *A.shape[-2:])
        b_ = np.broadcast_to(b, (*shape, *b.shape[-2:])).reshape(-1, *b.shape[-2:])
        out = np.full(b_.shape, np.nan)
        for i in range(len(A_)):
            try:
                out[i] = np.linalg.solve(A_[i], b_[i])
            except np.linalg.LinAlgError:
                pass
        return out.reshape(*shape, *b.shape[-2:])


def concat(xp: Any, items: list[Any], axis: int) -> Any:
    """Join along an existing axis (``np.concatenate`` / ``torch.cat``).

    numpy: the result keeps the memory order of the first item when it is Fortran-ordered
    (batch axis fastest), so batched code stays in the layout that makes numpy's loops long.
    """
    if xp is not np:
        return xp.cat(items, axis)
    first = items[0]
    if first.ndim < 2 or not first.flags.f_contiguous or first.flags.c_contiguous:
        return np.concatenate(items, axis)
    shape = list(first.shape)
    shape[axis] = sum(a.shape[axis] for a in items)
    out = np.empty(shape, dtype=np.result_type(*items), order="F")
    start = 0
    index: list[Any] = [slice(None)] * first.ndim
    for a in items:
        index[axis] = slice(start, start + a.shape[axis])
        out[tuple(index)] = a
        start += a.shape[axis]
    return out


#: Leading size from which a numpy cumulative sum over axis 1 runs with that axis first in
#: memory (``np.cumsum`` along a middle axis walks it element by element).
_CUMSUM_LOOP_ROWS = 64


def cumsum1(xp: Any, a: Any) -> Any:
    """Cumulative sum along axis 1 (the same sums, in the same order, as ``xp.cumsum(a, 1)``).

    numpy with many rows: a loop over axis 1 in a Fortran-ordered result (``np.cumsum`` is
    elementwise-slow along a middle axis, and keeps the batch axis out of the inner loop).
    """
    if xp is not np or a.shape[0] < _CUMSUM_LOOP_ROWS:
        return xp.cumsum(a, 1)
    out = np.empty(a.shape, dtype=np.result_type(a, np.float64), order="F")
    out[:, 0] = a[:, 0]
    for k in range(1, a.shape[1]):
        np.add(out[:, k - 1], a[:, k], out=out[:, k])
    return out
