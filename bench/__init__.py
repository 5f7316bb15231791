"""Benchmarks: ``python -m bench.<name>`` runs one, ``python -m bench.run`` all of them; each prints
rich tables and writes JSON to ``bench/results/`` (git-ignored)."""


def torch_host() -> dict[str, object]:
    """Where a torch timing ran: host name, Python and torch versions, torch's thread count."""
    import platform

    import torch

    return {
        "node": platform.node(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
    }
