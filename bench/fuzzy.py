"""NeFuMOP benchmark (issue #4, item 5): clustering, training, accuracy against baselines,
online inference.

Data: the data set at ``data/`` (``--run-dir``) if it holds one, else 200 trajectories planned
into a temporary folder with ``pkm generate`` (``--n-trajectories``). Measured:

- subtractive clustering (paper parameters) of the normalized joint training data, of every
  converged row of the data set, and of ``--big-rows`` synthetic rows (training rows resampled
  with 2% jitter): time, and peak memory (tracemalloc, in a separate run for the small cases);
- training time of NeFuMOP for ``--epochs`` epochs;
- RMS per output and split, normalized (training split's bounds) and physical, for NeFuMOP
  (Tsukamoto, the paper's), its first-order Sugeno variant, an MLP with about as many
  parameters (10 000 full-batch Adam steps, the step kept chosen on the checking split, as
  NeFuMOP's epoch), k-NN and ridge, for ``state`` and ``state+goal`` inputs, with the paper's
  clustering parameters and 50 epochs (the defaults); ``state+goal`` in both goal frames
  (``train.goal_frame``: ``offset``, the default, and ``absolute``), every model given the
  same features; then NeFuMOP again with the settings of ``TUNED``, chosen on the checking
  split only (never the testing split), beside an MLP of its size;
- the online planner: one query of shape ``(d,)`` and a batch of 10^5;
- how well the labels themselves are defined: every converged pair planned again by an
  independent optimal planner (CasADi + IPOPT, the same problem), and the RMS between the two
  planners' ``tau1, tau2, h`` per split, in the same normalized units as the models' errors
  (the variable-period problem has near-equal local optima that shift its periods by one
  slot, so a learned map cannot be asked to be much closer to either than they are to each
  other).

Run as ``python -m bench.fuzzy [--run-dir DIR] [--big-rows N] [--epochs E]``; prints rich tables
and writes ``bench/results/fuzzy.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
import timeit
import tracemalloc
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.table import Table

from pkmpipe.artifacts import json_ready, package_versions, read_manifest
from pkmpipe.config import Config
from pkmpipe.fuzzy.planner import OnlinePlanner
from pkmpipe.fuzzy.stages import (
    SPLITS,
    TrainingData,
    load_training_data,
    model_features,
    output_names,
)
from pkmpipe.fuzzy.subclust import SubtractiveClustering
from pkmpipe.machine.names import units

RESULTS = Path(__file__).parent / "results"
#: The paper's machine's outputs and units (the benchmark's data set).
OUTPUTS = output_names(Config())
UNITS = units(Config().machine)
TARGET_TRAIN_S = 5.0
TARGET_TEST_RMS = {"state": 0.105, "state+goal": 0.05}
TARGET_ONE_QUERY_US = 20.0
TARGET_BATCH_QPS = 1e6
INPUT_SETS = ("state", "state+goal")
#: Rows of the accuracy tables: label -> (train.inputs, train.goal_frame); the labels of
#: INPUT_SETS are the defaults the targets are checked on.
VARIANTS: dict[str, tuple[str, str]] = {
    "state": ("state", "offset"),  # no goal: the frame does not apply
    "state+goal": ("state+goal", "offset"),
    "state+goal (absolute goal)": ("state+goal", "absolute"),
}
BATCH = 100_000
MLP_STEPS = 10_000

# Settings chosen on *checking* RMS only (the testing split played no part), training in
# <= ~10 s, with the current training code (after the floor on the LM damping scale,
# nefumop._SCALE_REL): a sweep of cluster radius (paper subclust ratios squash 0.5 / accept 1.0
# / reject 0.7, and MATLAB's 1.25 / 0.5 / 0.15), ridge (1e-6 .. 1e-3) and epochs (50, 100)
# (variable-projection LM), 104 settings per input set, on the checking split of the data set
# of `make reproduce` (seed 2024) gave the ten best as candidates, plus the defaults; of those,
# the one with the lowest checking RMS averaged over that data set and two more,
# `pkm generate --seed 2025` and `--seed 2026`, is kept. The best on the reproduce data alone
# lost on the other seeds (state: MATLAB ratios, radius 0.65, mean 0.1113; state+goal: paper
# ratios, radius 0.35, mean 0.0565, its rule count swinging 4x with the draw).
# Keys are labels of VARIANTS (state+goal: the offset goal frame, the default; the absolute
# frame's settings are those selected before train.goal_frame existed, on an earlier data set).
TUNED: dict[str, dict[str, dict[str, Any]]] = {
    # the paper's clustering; mean checking RMS 0.1102 (reproduce 0.1079, 2025 0.1203,
    # 2026 0.1025) vs the defaults' 0.1135 (0.1124, 0.1252, 0.1028)
    "state": {"cluster": {}, "train": {"epochs": 100, "ridge": 1e-6}},
    # mean checking RMS 0.0511 (reproduce 0.0579, 2025 0.0505, 2026 0.0449) vs the
    # defaults' 0.0564 (0.0617, 0.0544, 0.0531)
    "state+goal": {
        "cluster": {
            "radius": 0.55,
            "squash_factor": 1.25,
            "accept_ratio": 0.5,
            "reject_ratio": 0.15,
        },
        "train": {"epochs": 50, "ridge": 1e-6},
    },
    "state+goal (absolute goal)": {
        "cluster": {
            "radius": 0.7,
            "squash_factor": 1.25,
            "accept_ratio": 0.5,
            "reject_ratio": 0.15,
        },
        "train": {"epochs": 150, "ridge": 1e-5},
    },
}

Predict = Callable[[np.ndarray], np.ndarray]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.fuzzy", description=__doc__)
    parser.add_argument("--run-dir", type=Path, default=Path("data"))
    parser.add_argument("--n-trajectories", type=int, default=200)
    parser.add_argument("--big-rows", type=int, default=200_000)  # ~35 CPU-s on 2 cores
    parser.add_argument("--epochs", type=int, default=50)
    parser.add_argument("--out", type=Path, default=RESULTS / "fuzzy.json")
    args = parser.parse_args(argv if argv is not None else sys.argv[1:])
    # wide tables in logs (a terminal keeps its own width)
    console = Console() if sys.stdout.isatty() else Console(width=160)

    tmp: tempfile.TemporaryDirectory[str] | None = None
    run_dir: Path = args.run_dir
    if (run_dir / "dataset" / "manifest.json").is_file():
        source = f"{run_dir}/dataset (existing)"
    else:
        tmp = tempfile.TemporaryDirectory(prefix="pkm-bench-fuzzy-")
        run_dir = Path(tmp.name)
        console.print(
            f"no data set at {args.run_dir}: planning {args.n_trajectories} "
            f"trajectories with `pkm generate` into {run_dir} …"
        )
        t0 = time.perf_counter()
        subprocess.run(
            [
                sys.executable,
                "-m",
                "cli.main",
                "generate",
                "--n-trajectories",
                str(args.n_trajectories),
                "--run-dir",
                str(run_dir),
            ],
            check=True,
            stdout=subprocess.DEVNULL,
            env={**os.environ, "COLUMNS": "120"},
        )
        source = (
            f"{args.n_trajectories} trajectories generated for this run "
            f"({time.perf_counter() - t0:.0f} s)"
        )
    try:
        results = run(run_dir, source, args.epochs, args.big_rows, console)
    finally:
        if tmp is not None:
            tmp.cleanup()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(json_ready(results), indent=2) + "\n")
    console.print(f"wrote {args.out}")


def run(run_dir: Path, source: str, epochs: int, big_rows: int, console: Console) -> dict[str, Any]:
    """Every measurement on the data set of ``run_dir``; prints the tables, returns the JSON."""
    base = Config()
    base = base.replace(train=dataclasses.replace(base.train, epochs=epochs))
    manifest = read_manifest(run_dir / "dataset")
    datasets = {
        inputs: load_training_data(
            run_dir, base.replace(train=dataclasses.replace(base.train, inputs=inputs))
        )
        for inputs in INPUT_SETS
    }
    state = datasets["state"]
    info = {
        "source": source,
        "run_dir": str(run_dir),
        "dataset_config_hash": manifest.get("config_hash"),
        "N": manifest.get("config", {}).get("problem", {}).get("N"),
        "trajectories": dict(state.n_trajectories),
        "rows": {s: state.splits[s].n for s in SPLITS},
        "samples_sha256": state.dataset_hashes["dataset/samples.parquet"],
    }
    console.print(
        f"data: {source}; converged trajectories {dict(state.n_trajectories)}; "
        f"rows {info['rows']}; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores"
    )

    results: dict[str, Any] = {
        "machine": {
            "node": platform.node(),
            "cpu_count": os.cpu_count(),
            "python": platform.python_version(),
            "versions": package_versions(),
            # timings are wall-clock: a loaded machine inflates them
            "load_average_at_start": list(os.getloadavg()),
        },
        "data": info,
        "clustering": [],
        "models": {},
        "inference": {},
    }

    # --- clustering -----------------------------------------------------------------------
    Z_train = np.hstack([state.train.X, state.train.Y])
    lo, hi = Z_train.min(axis=0), Z_train.max(axis=0)
    Zn_train = (Z_train - lo) / (hi - lo)
    Z_all = np.vstack([np.hstack([state.splits[s].X, state.splits[s].Y]) for s in SPLITS])
    cases: list[tuple[str, np.ndarray, bool]] = [
        ("training split (the stage)", Zn_train, True),
        ("all converged rows", (Z_all - Z_all.min(0)) / (Z_all.max(0) - Z_all.min(0)), True),
    ]
    for label, Zn, repeat in cases:
        console.print(f"clustering {label}: {Zn.shape[0]} x {Zn.shape[1]} …")
        results["clustering"].append(_time_clustering(label, Zn, base, repeat))

    # --- models ---------------------------------------------------------------------------
    for variant, (inputs, frame) in VARIANTS.items():
        config = base.replace(
            train=dataclasses.replace(base.train, inputs=inputs, goal_frame=frame)
        )
        console.print(f"training the models on {variant} inputs …")
        entry, planner = _models(datasets[inputs], config)
        results["models"][variant] = entry
        console.print(_rms_table(variant, entry))
        if variant in INPUT_SETS:
            results["inference"][variant] = _inference(planner, datasets[inputs])
    results["tuned"] = {}
    for variant in TUNED:
        config = _tuned_config(base, variant)
        label = _tuned_label(variant)
        console.print(f"training NeFuMOP ({variant}) {label} …")
        entry, _ = _models(
            datasets[VARIANTS[variant][0]], config, kinds=("tsukamoto",), baselines=("MLP",)
        )
        entry["settings"] = TUNED[variant]
        results["tuned"][variant] = entry
        console.print(_rms_table(variant, entry, note=label))
    console.print(_inference_table(results["inference"]))

    # --- how well the labels are defined: a second optimal planner on the same pairs ---------
    console.print("planning every converged pair again with CasADi + IPOPT …")
    results["label_ambiguity"] = _label_ambiguity(run_dir, state, manifest)
    console.print(_ambiguity_table(results["label_ambiguity"]))

    # --- clustering at scale, last (the potentials are O(n^2): ~20 s wall at 200 000 rows) ---
    if big_rows:
        rng = np.random.default_rng(0)
        idx = rng.integers(0, Zn_train.shape[0], big_rows)
        big = np.clip(Zn_train[idx] + rng.normal(0.0, 0.02, (big_rows, Zn_train.shape[1])), 0, 1)
        label = f"{big_rows} synthetic rows (resampled, 2% jitter)"
        console.print(f"clustering {label}: {big.shape[0]} x {big.shape[1]} …")
        results["clustering"].append(_time_clustering(label, big, base, False))
    console.print(_clustering_table(results["clustering"], base))

    results["machine"]["load_average_at_end"] = list(os.getloadavg())
    results["targets"] = _targets(results)
    console.print(_targets_table(results["targets"]))
    return results


# --- measurements -----------------------------------------------------------------------------


def _time_clustering(label: str, Zn: np.ndarray, config: Config, repeat: bool) -> dict[str, Any]:
    unit = np.stack([np.zeros(Zn.shape[1]), np.ones(Zn.shape[1])])

    def fit() -> SubtractiveClustering:
        return SubtractiveClustering.from_config(config.cluster, bounds=unit).fit(Zn)

    seconds, cpu = [], []
    sc = None
    if repeat:  # small: time without tracemalloc (best of 3), then measure memory apart
        for _ in range(3):
            t0, c0 = time.perf_counter(), time.process_time()
            sc = fit()
            seconds.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
    tracemalloc.start()
    t0, c0 = time.perf_counter(), time.process_time()
    sc = fit()
    traced_seconds = time.perf_counter() - t0
    traced_cpu = time.process_time() - c0
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return {
        "case": label,
        "rows": int(Zn.shape[0]),
        "dims": int(Zn.shape[1]),
        "rules": int(sc.n_clusters_),
        "seconds": min(seconds) if seconds else traced_seconds,
        "cpu_seconds": min(cpu) if cpu else traced_cpu,
        "timed_under_tracemalloc": not seconds,
        "peak_traced_mib": peak / 2**20,
        "process_max_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "block_size": config.cluster.block_size,
    }


def _label_ambiguity(run_dir: Path, data: TrainingData, manifest: dict[str, Any]) -> dict[str, Any]:
    """RMS between the data set's labels (ALD) and those of IPOPT on the same pairs, per split.

    Normalized by the training split's output range, as the models' errors. Also: how many
    trajectories' periods differ by more than 0.01 s somewhere, and which planner found the
    lower cost (relative difference beyond 1e-6) where they differ.
    """
    import pyarrow.parquet as pq

    from pkmpipe.reference.ipopt import IpoptPlanner

    config = Config.from_dict(manifest["config"])
    table = pq.read_table(
        run_dir / "dataset" / "trajectories.parquet",
        columns=["traj_id", "x0", "y0", "xT", "yT", "cost"],
    ).to_pydict()
    pairs = {
        int(i): (x0, y0, xT, yT, c)
        for i, x0, y0, xT, yT, c in zip(
            table["traj_id"],
            table["x0"],
            table["y0"],
            table["xT"],
            table["yT"],
            table["cost"],
            strict=True,
        )
    }
    span = data.train.Y.max(axis=0) - data.train.Y.min(axis=0)
    planner = IpoptPlanner(config)
    out: dict[str, Any] = {"reference": "CasADi + IPOPT", "per_split": {}}
    t0 = time.perf_counter()
    for split in SPLITS:
        part = data.splits[split]
        diffs, shifted, ald_lower, ipopt_lower, failed = [], 0, 0, 0, 0
        for tid in np.unique(part.traj_id):
            rows = np.flatnonzero(part.traj_id == tid)
            rows = rows[np.argsort(part.k[rows])]
            x0, y0, xT, yT, cost = pairs[int(tid)]
            res = planner.solve((x0, y0), (xT, yT))
            if not res.success:
                failed += 1
                continue
            other = np.column_stack([res.tau_start, res.h])
            diff = other - part.Y[rows]
            diffs.append(diff / span)
            shifted += int(np.max(np.abs(diff[:, 2])) > 0.01)
            gap = (cost - res.cost) / abs(res.cost)
            ald_lower += int(gap < -1e-6)
            ipopt_lower += int(gap > 1e-6)
        D = np.vstack(diffs) if diffs else np.zeros((0, len(OUTPUTS)))
        out["per_split"][split] = {
            "trajectories": len(diffs),
            "ipopt_failed": failed,
            "rms_normalized": {
                **dict(zip(OUTPUTS, np.sqrt(np.mean(D**2, 0)).tolist(), strict=True)),
                "all": float(np.sqrt(np.mean(D**2))),
            }
            if D.size
            else None,
            "periods_differ": shifted,
            "ald_lower_cost": ald_lower,
            "ipopt_lower_cost": ipopt_lower,
        }
    out["seconds"] = time.perf_counter() - t0
    return out


def _tuned_config(base: Config, variant: str) -> Config:
    t = TUNED[variant]
    inputs, frame = VARIANTS[variant]
    return base.replace(
        cluster=dataclasses.replace(base.cluster, **t["cluster"]),
        train=dataclasses.replace(base.train, inputs=inputs, goal_frame=frame, **t["train"]),
    )


def _tuned_label(inputs: str) -> str:
    t = TUNED[inputs]
    parts = [f"{k}={v}" for sec in ("cluster", "train") for k, v in t[sec].items()]
    return "tuned on checking split: " + ", ".join(parts)


def _models(
    data: TrainingData,
    config: Config,
    kinds: tuple[str, ...] = ("tsukamoto", "sugeno"),
    baselines: tuple[str, ...] = ("MLP", "k-NN", "ridge"),
) -> tuple[dict[str, Any], OnlinePlanner]:
    from pkmpipe.fuzzy.baselines import KNNRegressor, MLPRegressor, RidgeRegressor
    from pkmpipe.fuzzy.nefumop import Normalizer, fit_nefumop

    # every model sees the same features (the goal offset under train.goal_frame = offset)
    T, features = model_features(config)

    def feat(X: np.ndarray) -> np.ndarray:
        return X if T is None else X @ T

    d = len(features)
    m = len(data.output_names)
    Z = np.hstack([feat(data.train.X), data.train.Y])
    lo, hi = Z.min(axis=0), Z.max(axis=0)
    xn = Normalizer.from_bounds(lo[:d], hi[:d])
    yn = Normalizer.from_bounds(lo[d:], hi[d:])
    unit = np.stack([np.zeros(d + m), np.ones(d + m)])
    sc = SubtractiveClustering.from_config(config.cluster, bounds=unit).fit((Z - lo) / (hi - lo))
    k = int(sc.n_clusters_)
    Xt, Yt = xn.transform(feat(data.train.X)), yn.transform(data.train.Y)
    Xc, Yc = xn.transform(feat(data.check.X)), yn.transform(data.check.Y)

    out: dict[str, Any] = {
        "rules": k,
        "features": list(features),
        "rows": {s: data.splits[s].n for s in SPLITS},
    }
    planner: OnlinePlanner | None = None
    tsuk_params = 0
    for kind in kinds:
        cfg = dataclasses.replace(config.train, consequent=kind)
        t0, c0 = time.perf_counter(), time.process_time()
        model = fit_nefumop(Xt, Yt, Xc, Yc, sc.centers_, sc.sigmas_, cfg)
        seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
        p = OnlinePlanner.from_estimator(
            model, xn, yn, data.input_names, data.output_names, transform=T, feature_names=features
        )
        n_params = 2 * k * d + (2 * k * m if kind == "tsukamoto" else k * (d + 1) * m)
        out[f"NeFuMOP ({kind})"] = {
            "train_seconds": seconds,
            "train_cpu_seconds": cpu,
            "epochs": int(model.n_epochs_),
            "best_epoch": int(model.best_epoch_),
            "n_params": n_params,
            "rms": _rms(p.predict, data, yn),
        }
        if kind == "tsukamoto":
            planner = p
            tsuk_params = n_params

    def via_norm(model: Any) -> Predict:
        return lambda X: yn.inverse_transform(model.predict(xn.transform(feat(X))))

    hidden = max(2, round((tsuk_params - m) / (d + 1 + m)))
    candidates: list[tuple[str, str, Any, int]] = [
        (
            "MLP",
            f"MLP (tanh, {hidden})",
            MLPRegressor(hidden=(hidden,), epochs=MLP_STEPS, lr=1e-2),
            (d + 1) * hidden + (hidden + 1) * m,
        ),
        ("k-NN", "k-NN (k=5)", KNNRegressor(n_neighbors=5), Xt.size + Yt.size),
        ("ridge", "ridge", RidgeRegressor(alpha=1e-8), (d + 1) * m),
    ]
    for key, name, model, n_params in candidates:
        if key not in baselines:
            continue
        t0, c0 = time.perf_counter(), time.process_time()
        if isinstance(model, MLPRegressor):  # the checking split picks the step, as for NeFuMOP
            model.fit(Xt, Yt, Xc, Yc)
        else:
            model.fit(Xt, Yt)
        seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
        out[name] = {
            "train_seconds": seconds,
            "train_cpu_seconds": cpu,
            "n_params": n_params,
            "rms": _rms(via_norm(model), data, yn),
        }
        if isinstance(model, MLPRegressor):
            out[name]["best_step"] = int(model.best_step_)
    if planner is None:  # pragma: no cover - the loop above sets it
        raise RuntimeError("no planner")
    return out, planner


def _rms(predict: Predict, data: TrainingData, yn: Any) -> dict[str, Any]:
    span = yn.max_ - yn.min_
    names = data.output_names
    out: dict[str, Any] = {}
    for split in SPLITS:
        part = data.splits[split]
        if not part.n:
            out[split] = None
            continue
        err = predict(part.X) - part.Y
        out[split] = {
            "normalized": {
                **dict(zip(names, np.sqrt(np.mean((err / span) ** 2, 0)).tolist(), strict=True)),
                "all": float(np.sqrt(np.mean((err / span) ** 2))),
            },
            "physical": dict(zip(names, np.sqrt(np.mean(err**2, 0)).tolist(), strict=True)),
        }
    return out


def _inference(planner: OnlinePlanner, data: TrainingData) -> dict[str, Any]:
    rng = np.random.default_rng(1)
    X_all = np.vstack([data.splits[s].X for s in SPLITS])
    one = np.ascontiguousarray(data.test.X[0] if data.test.n else X_all[0])
    batch = np.ascontiguousarray(X_all[rng.integers(0, len(X_all), BATCH)])
    planner.predict(one)
    number = 20_000
    per_call = min(timeit.repeat(lambda: planner.predict(one), number=number, repeat=5)) / number
    per_call_cpu = (
        min(
            timeit.repeat(
                lambda: planner.predict(one), number=number, repeat=5, timer=time.process_time
            )
        )
        / number
    )
    planner.predict(batch)
    batch_s = min(timeit.repeat(lambda: planner.predict(batch), number=1, repeat=5))
    batch_cpu = min(
        timeit.repeat(lambda: planner.predict(batch), number=1, repeat=5, timer=time.process_time)
    )
    return {
        "inputs": list(planner.input_names),
        "rules": planner.n_rules,
        "one_query_us": per_call * 1e6,
        "one_query_cpu_us": per_call_cpu * 1e6,
        "batch_rows": BATCH,
        "batch_seconds": batch_s,
        "batch_queries_per_s": BATCH / batch_s,
        "batch_cpu_seconds": batch_cpu,
    }


def _targets(results: dict[str, Any]) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = []
    test_labels = results.get("label_ambiguity", {}).get("per_split", {}).get("test") or {}
    labels = (test_labels.get("rms_normalized") or {}).get("all")
    beside = "" if labels is None else f" (the two optimal planners differ by {labels:.4f})"
    timed = [
        (
            f"{inputs}, Tsukamoto, {results['models'][inputs]['rules']} rules",
            results["models"][inputs]["NeFuMOP (tsukamoto)"],
        )
        for inputs in INPUT_SETS
    ]
    timed += [
        (f"{inputs}, Tsukamoto, tuned, {entry['rules']} rules", entry["NeFuMOP (tsukamoto)"])
        for inputs, entry in results.get("tuned", {}).items()
        if inputs in INPUT_SETS
    ]
    for label, st in timed:
        if st["epochs"] != 50:  # the target is for 50 epochs
            continue
        rows.append(
            {
                "what": f"training, 50 epochs ({label})",
                "target": f"<= {TARGET_TRAIN_S} s",
                "measured": f"{st['train_seconds']:.2f} s wall, "
                f"{st['train_cpu_seconds']:.2f} s CPU",
                "met": st["train_seconds"] <= TARGET_TRAIN_S,
            }
        )
    for inputs in INPUT_SETS:
        models = results["models"][inputs]
        mlp = next(v for k, v in models.items() if k.startswith("MLP"))
        limit = TARGET_TEST_RMS[inputs]
        for name in ("NeFuMOP (tsukamoto)", "NeFuMOP (sugeno)"):
            rms = _test_all(models[name])
            ref = _test_all(mlp)
            rows.append(
                {
                    "what": f"test RMS, normalized ({inputs}), {name}",
                    "target": f"<= {limit} and <= MLP {ref:.4f}",
                    "measured": f"{rms:.4f}{beside}",
                    "met": rms <= limit and rms <= ref,
                }
            )
        tuned = results.get("tuned", {}).get(inputs)
        if tuned is not None:
            t_mlp = next(v for k, v in tuned.items() if k.startswith("MLP"))
            rms, ref = _test_all(tuned["NeFuMOP (tsukamoto)"]), _test_all(t_mlp)
            rows.append(
                {
                    "what": f"test RMS, normalized ({inputs}), NeFuMOP (tsukamoto), "
                    f"{_tuned_label(inputs)}",
                    "target": f"<= {limit} and <= MLP of its size {ref:.4f}",
                    "measured": f"{rms:.4f}{beside}",
                    "met": rms <= limit and rms <= ref,
                }
            )
    for inputs in INPUT_SETS:
        inf = results["inference"][inputs]
        rows.append(
            {
                "what": f"one query ({inputs})",
                "target": f"<= {TARGET_ONE_QUERY_US} us",
                "measured": f"{inf['one_query_us']:.1f} us wall, "
                f"{inf['one_query_cpu_us']:.1f} us CPU",
                "met": inf["one_query_us"] <= TARGET_ONE_QUERY_US,
            }
        )
        rows.append(
            {
                "what": f"batch of 1e5 ({inputs})",
                "target": ">= 1e6 queries/s",
                "measured": f"{inf['batch_queries_per_s']:.3g} /s",
                "met": inf["batch_queries_per_s"] >= TARGET_BATCH_QPS,
            }
        )
    return rows


def _test_all(entry: dict[str, Any]) -> float:
    test = entry["rms"]["test"]
    return math.nan if test is None else float(test["normalized"]["all"])


# --- tables -----------------------------------------------------------------------------------


def _clustering_table(rows: list[dict[str, Any]], config: Config) -> Table:
    c = config.cluster
    table = Table(
        title=f"Subtractive clustering (radius {c.radius}, squash {c.squash_factor}, "
        f"accept {c.accept_ratio}, reject {c.reject_ratio}, block {c.block_size})"
    )
    for col in ("case", "rows", "dims", "rules", "time (s)", "CPU (s)", "peak traced (MiB)"):
        table.add_column(col, justify="right" if col != "case" else "left")
    for r in rows:
        star = " *" if r["timed_under_tracemalloc"] else ""
        table.add_row(
            r["case"],
            str(r["rows"]),
            str(r["dims"]),
            str(r["rules"]),
            f"{r['seconds']:.3f}{star}",
            f"{r['cpu_seconds']:.3f}",
            f"{r['peak_traced_mib']:.1f}",
        )
    return table


def _rms_table(inputs: str, entry: dict[str, Any], note: str = "paper defaults") -> Table:
    table = Table(
        title=f"RMS per split, {inputs} inputs ({entry['rules']} rules; {note}); "
        "normalized by the training split's range, and physical"
    )
    table.add_column("model")
    table.add_column("params", justify="right")
    table.add_column("fit s (CPU)", justify="right")
    table.add_column("split")
    table.add_column("all (norm.)", justify="right")
    for o in OUTPUTS:
        table.add_column(f"{o} (norm.)", justify="right")
    for o in OUTPUTS:
        table.add_column(f"{o} ({UNITS[o]})", justify="right")
    for name, model in entry.items():
        if not isinstance(model, dict) or "rms" not in model:
            continue
        for i, split in enumerate(SPLITS):
            r = model["rms"][split]
            fit = f"{model['train_seconds']:.2f} ({model['train_cpu_seconds']:.2f})"
            head = [name, str(model["n_params"]), fit] if i == 0 else ["", "", ""]
            if r is None:
                table.add_row(*head, split, *(["–"] * 7))
                continue
            table.add_row(
                *head,
                split,
                f"{r['normalized']['all']:.4f}",
                *(f"{r['normalized'][o]:.4f}" for o in OUTPUTS),
                *(f"{r['physical'][o]:.4g}" for o in OUTPUTS),
                end_section=i == len(SPLITS) - 1,
            )
    return table


def _inference_table(inference: dict[str, Any]) -> Table:
    table = Table(title="Online planner (numpy) inference")
    for col in (
        "inputs",
        "rules",
        "one query (us)",
        "CPU (us)",
        "batch 1e5 (ms)",
        "CPU (ms)",
        "queries/s",
    ):
        table.add_column(col, justify="right")
    for inputs, r in inference.items():
        table.add_row(
            inputs,
            str(r["rules"]),
            f"{r['one_query_us']:.1f}",
            f"{r['one_query_cpu_us']:.1f}",
            f"{r['batch_seconds'] * 1e3:.1f}",
            f"{r['batch_cpu_seconds'] * 1e3:.1f}",
            f"{r['batch_queries_per_s']:.3g}",
        )
    return table


def _ambiguity_table(amb: dict[str, Any]) -> Table:
    table = Table(
        title="How well the labels are defined: RMS between the data set's optimal "
        f"plans (ALD) and {amb['reference']}'s on the same pairs (normalized "
        "as the models' errors)"
    )
    for col in (
        "split",
        "trajectories",
        "all (norm.)",
        *(f"{o} (norm.)" for o in OUTPUTS),
        "periods differ > 0.01 s",
        "lower cost: ALD / IPOPT",
    ):
        table.add_column(col, justify="right" if col != "split" else "left")
    for split, r in amb["per_split"].items():
        rms = r["rms_normalized"]
        cells = [f"{rms['all']:.4f}", *(f"{rms[o]:.4f}" for o in OUTPUTS)] if rms else ["–"] * 4
        table.add_row(
            split,
            str(r["trajectories"]),
            *cells,
            str(r["periods_differ"]),
            f"{r['ald_lower_cost']} / {r['ipopt_lower_cost']}",
        )
    return table


def _targets_table(rows: list[dict[str, Any]]) -> Table:
    table = Table(title="Targets")
    for col in ("what", "target", "measured", "met"):
        table.add_column(col)
    for r in rows:
        table.add_row(
            r["what"], r["target"], r["measured"], "[green]yes[/]" if r["met"] else "[red]no[/]"
        )
    return table


if __name__ == "__main__":
    main()
