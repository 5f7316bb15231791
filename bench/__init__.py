"""Benchmarks: ``python -m bench.<name>`` runs one, ``python -m bench.run`` all of them; each prints
rich tables and writes JSON to ``bench/results/`` (git-ignored)."""
