"""Memory: what an ALD solve needs, what this machine has, and the check before allocating.

ALD's inner loop works on dense ``(3N) x (3N)`` Hessians, their eigenbases and projections per
trajectory, so its peak memory grows as ``N²`` per trajectory of a batch. The estimate is
checked against the memory available (``MemAvailable``, and the cgroup limit of a container)
before a batch is allocated, so that an impossible size is refused in one line instead of
swapping or dying in the allocator.
"""

from __future__ import annotations

import os
from pathlib import Path

from pkmpipe.exceptions import ConfigError

#: Peak bytes per trajectory and per ``N²`` of an ALD solve of the planar machine, 3 variables
#: per period (``h`` and two accelerations); measured peak resident memory: 0.7-0.9 kB·N² at
#: N = 400 … 1600, one trajectory; rounded up.
BYTES_PER_N2 = 1000
#: Variables per period of the planar machine, which :data:`BYTES_PER_N2` was measured for.
PLANAR_VARIABLES = 3
#: Fixed bytes per trajectory of a batch (its data, records and results).
BYTES_PER_TRAJECTORY = 1 << 20


def solve_memory(N: int, batch: int = 1, variables: int = PLANAR_VARIABLES) -> int:
    """Estimated peak bytes of one ALD batch of ``batch`` trajectories with ``N`` periods of
    ``variables`` unknowns each (``1 + n`` for a machine of task dimension ``n``: the dense
    matrices grow as their square)."""
    per_n2 = BYTES_PER_N2 * variables * variables // (PLANAR_VARIABLES * PLANAR_VARIABLES)
    return batch * (per_n2 * N * N + BYTES_PER_TRAJECTORY)


def available_memory() -> int | None:
    """Bytes this process may still allocate: ``MemAvailable``, capped by the cgroup (v2 or v1)
    limit minus its usage; ``None`` where neither can be read."""
    found: list[int] = []
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                found.append(int(line.split()[1]) * 1024)
                break
    except (OSError, ValueError, IndexError):
        pass
    for limit, usage in (
        ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),
        (
            "/sys/fs/cgroup/memory/memory.limit_in_bytes",
            "/sys/fs/cgroup/memory/memory.usage_in_bytes",
        ),
    ):
        try:
            cap = Path(limit).read_text().strip()
            if cap != "max" and int(cap) < 1 << 60:
                found.append(int(cap) - int(Path(usage).read_text().strip()))
                break
        except (OSError, ValueError):
            continue
    if not found:
        try:
            found.append(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
        except (OSError, ValueError, AttributeError):
            return None
    return max(min(found), 0)


def check_solve_memory(
    N: int, batch: int, workers: int = 1, variables: int = PLANAR_VARIABLES
) -> None:
    """Refuse a solve whose estimated memory exceeds what is available.

    Parameters
    ----------
    N : int
        Sampling periods of each trajectory.
    batch : int
        Trajectories solved together (a chunk, at most ``solver.batch_size``).
    workers : int
        Batches solved at the same time on this machine.
    variables : int
        Unknowns per period (``1 + n``, see :func:`solve_memory`).

    Raises
    ------
    ConfigError
        Naming the estimate, what is available and what to lower.
    """
    need = workers * solve_memory(N, batch, variables)
    have = available_memory()
    if have is None or need <= have:
        return
    who = f"{workers} workers x " if workers > 1 else ""
    each = "trajectory" if batch == 1 else "trajectories"
    raise ConfigError(
        f"problem.N = {N} needs about {_gib(need)} for ALD ({who}{batch} {each} x "
        f"{solve_memory(1, 1, variables) - BYTES_PER_TRAJECTORY} B x N²), but {_gib(have)} "
        "are available: lower problem.N, solver.batch_size or --jobs"
    )


def _gib(n: int) -> str:
    return f"{n / 2**30:.1f} GiB" if n >= 2**30 else f"{n / 2**20:.0f} MiB"
