"""Thread limiters: the tensors and matrices here are small, so extra compute threads only add
synchronization (and, on a loaded machine, spin-waiting), and a fixed thread count keeps the
round-off of every backend alike. One home for them."""

from __future__ import annotations

import contextlib
import ctypes
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any


@contextlib.contextmanager
def torch_single_thread() -> Iterator[None]:
    """Run torch on one thread (ALD's solves), then restore the previous count."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


@contextlib.contextmanager
def single_thread() -> Iterator[None]:
    """One compute thread, torch's and BLAS's (through threadpoolctl where installed), while a
    chunk of the data set is solved: workers do not oversubscribe the cores, and every backend
    (the in-process one too) computes with the same number of threads, hence the same
    round-off."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        limits: contextlib.AbstractContextManager[Any] = contextlib.nullcontext()
    else:
        limits = threadpool_limits(1)
    with torch_single_thread(), limits:
        yield


def openblas_thread_controls() -> list[tuple[Callable[[], int], Callable[[int], None]]]:
    """(get, set) thread-count functions of every OpenBLAS loaded in this process (Linux)."""
    maps = Path("/proc/self/maps")
    if not maps.exists():
        return []
    paths = sorted(
        {line.split()[-1] for line in maps.read_text().splitlines() if "openblas" in line.lower()}
    )
    controls = []
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for prefix in ("scipy_openblas", "openblas"):
            for suffix in ("64_", ""):
                get = getattr(lib, f"{prefix}_get_num_threads{suffix}", None)
                put = getattr(lib, f"{prefix}_set_num_threads{suffix}", None)
                if get is not None and put is not None:
                    get.restype = ctypes.c_int
                    put.argtypes = [ctypes.c_int]
                    controls.append((get, put))
                    break
            else:
                continue
            break
    return controls


@contextlib.contextmanager
def single_thread_blas(
    controls: list[tuple[Callable[[], int], Callable[[int], None]]] | None = None,
) -> Iterator[None]:
    """Run the block with one BLAS thread, then restore the previous counts.

    ``controls``: the OpenBLAS thread controls to use (default: threadpoolctl where installed,
    else every OpenBLAS loaded when the block starts, through its own API). The problems here
    are small (tens of variables): BLAS threads only add synchronization, and on a loaded
    machine their spin-waiting makes SciPy's SLSQP some ten times slower.
    """
    if controls is None:
        try:
            from threadpoolctl import threadpool_limits
        except ImportError:
            controls = openblas_thread_controls()
        else:
            with threadpool_limits(1):
                yield
            return
    before = [get() for get, _ in controls]
    for _, put in controls:
        put(1)
    try:
        yield
    finally:
        for (_, put), n in zip(controls, before, strict=True):
            put(n)
