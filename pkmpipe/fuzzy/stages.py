"""The ``cluster`` and ``train`` stages of the pipeline (SPEC §7, §9) as library functions.

``run_cluster(run_dir, config)`` reads ``DIR/dataset/`` (training split, converged trajectories
only), normalizes the joint input–output training data with the training split's bounds,
clusters it (subtractive clustering, the configuration's parameters) in the model's features
(:func:`model_features`: for ``state+goal`` the goal relative to the position, unless
``train.goal_frame = absolute``) and writes ``DIR/clusters/``:

- ``clusters.npz``: ``centers`` (k, D) and ``sigmas`` (D,) in normalized units, ``bounds``
  (2, D) the training split's minima and maxima (physical units), ``centers_physical``,
  ``sigmas_physical``, ``potentials`` (k,) and ``center_indices`` (k,); plain arrays, no pickle,
  written with fixed zip timestamps so that equal arrays give equal bytes;
- ``clusters.json``: column (feature) names and units, ``train.inputs`` and the goal frame, the
  clustering parameters and the rule count;
- ``manifest.json``: the stage's parameters, the hashes of the dataset files it read and of its
  outputs.

``run_train(run_dir, config)`` reads ``DIR/dataset/`` and ``DIR/clusters/``, trains NeFuMOP
(``train.consequent``), and writes ``DIR/model/``: the :class:`~pkmpipe.fuzzy.planner.OnlinePlanner`
(``params.npz``, ``model.json``), ``history.json`` (per epoch: training and checking RMS, LM
damping), ``metrics.json`` (RMS per split and output, normalized and physical units) and
``manifest.json``.

Stage discipline (DVC's ``deps``/``params``/``outs``): each manifest's ``inputs`` holds the
hashes of the upstream files read and a hash of the stage's own parameters (only the keys that
shape its outputs, so that changing ``train.epochs`` does not re-cluster). A stage whose
recorded inputs equal the current ones, and whose outputs are intact, is skipped unless
``force``; otherwise it is rebuilt and the result says why. ``train`` refuses clusters that were
made from another data set, other clustering parameters or other inputs: they are stale, and
``pkm cluster`` must be run first.
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pkmpipe.artifacts import (
    MANIFEST,
    atomic_write_bytes,
    atomic_write_text,
    begin_stage,
    canonical_json,
    check_upstream,
    config_differences,
    damaged_outputs,
    from_json,
    json_ready,
    npz_bytes,
    read_manifest,
    read_output,
    read_output_json,
    sha256_bytes,
    stage_lock,
    upstream_ready,
    write_manifest,
)
from pkmpipe.config import Config
from pkmpipe.dataset.generate import check_same_problem
from pkmpipe.dataset.reader import (
    SPLITS,
    SplitData,
    TrainingData,
    input_names,
    load_training_data,
    output_names,
)
from pkmpipe.exceptions import ArtifactError, DataError
from pkmpipe.fuzzy.planner import OnlinePlanner, goal_frame_transform
from pkmpipe.machine import names as qn
from pkmpipe.run_layout import (
    CLUSTER_CMD,
    CLUSTERS,
    CLUSTERS_JSON,
    CLUSTERS_NPZ,
    DATASET,
    GENERATE_CMD,
    HISTORY_JSON,
    METRICS_JSON,
    MODEL,
    PLANNER_FILES,
    SAMPLES,
    TRAIN_CMD,
    TRAJECTORIES,
)

__all__ = [
    "CLUSTERS",
    "DATASET",
    "MODEL",
    "SPLITS",
    "ClusterResult",
    "SplitData",
    "TrainResult",
    "TrainingData",
    "input_names",
    "load_clusters",
    "load_training_data",
    "model_features",
    "output_names",
    "rms_table",
    "run_cluster",
    "run_train",
]

PARAMS = "params"

#: ``callback(epoch, train_rms, check_rms, damping)`` after each training epoch.
EpochCallback = Callable[[int, float, float, float], object]


def model_features(config: Config) -> tuple[np.ndarray | None, tuple[str, ...]]:
    """The features the premises see, ``X @ T`` (``T`` ``None``: the inputs), and their names.

    ``state+goal`` with ``train.goal_frame = offset``: ``x, y, xd, yd, xT-x, yT-y``; see
    :func:`~pkmpipe.fuzzy.planner.goal_frame_transform`. Clustering and training both use it.
    """
    return goal_frame_transform(input_names(config), config.train.goal_frame)


def _features(X: np.ndarray, T: np.ndarray | None) -> np.ndarray:
    return X if T is None else X @ T


# --- stage bookkeeping ------------------------------------------------------------------------


def _cluster_params(config: Config) -> dict[str, Any]:
    """The configuration keys that shape ``DIR/clusters`` (besides the data set); the goal frame
    only where there is a goal, so that ``state`` clusters do not depend on it."""
    train: dict[str, Any] = {"inputs": config.train.inputs}
    if config.train.inputs == "state+goal":
        train["goal_frame"] = config.train.goal_frame
    return {"cluster": dataclasses.asdict(config.cluster), "train": train}


def _train_params(config: Config) -> dict[str, Any]:
    """The configuration keys that shape ``DIR/model`` (besides the data set and clusters)."""
    return {"train": dataclasses.asdict(config.train), "online": dataclasses.asdict(config.online)}


def _params_hash(params: Mapping[str, Any]) -> str:
    return sha256_bytes(canonical_json(params).encode())[:16]


def _stage_inputs(upstream: Mapping[str, str], params: Mapping[str, Any]) -> dict[str, str]:
    return {**upstream, PARAMS: _params_hash(params)}


def _staleness(
    directory: Path, inputs: Mapping[str, str], params: Mapping[str, Any]
) -> list[str] | None:
    """Why ``directory`` must be rebuilt (readable reasons), or ``None`` if it is up to date."""
    if not (directory / MANIFEST).is_file():
        return ["first build"] if not directory.exists() else [f"no {MANIFEST} (interrupted?)"]
    try:
        manifest = read_manifest(directory)
    except ArtifactError as e:
        return [str(e)]
    reasons: list[str] = []
    old = manifest.get("inputs", {})
    for name in sorted(set(old) | set(inputs)):
        if old.get(name) == inputs.get(name):
            continue
        if name == PARAMS:
            previous = manifest.get("extra", {}).get(PARAMS, {})
            reasons += config_differences(previous, params) or ["parameters changed"]
        elif name not in inputs:
            reasons.append(f"{name} is no longer an input")
        elif name not in old:
            reasons.append(f"{name} is a new input")
        else:
            reasons.append(f"{name} changed (hash {str(old[name])[:12]} -> {inputs[name][:12]})")
    reasons += [f"{name} missing or changed" for name in damaged_outputs(directory, manifest)]
    return reasons or None


def _upstream_hashes(
    manifest: Mapping[str, Any], stage: str, names: tuple[str, ...]
) -> dict[str, str]:
    return {f"{stage}/{n}": str(manifest["outputs"][n]["sha256"]) for n in names}


# --- clustering -------------------------------------------------------------------------------


@dataclass(frozen=True)
class ClusterResult:
    """What ``DIR/clusters`` holds, and whether this call built it.

    Attributes
    ----------
    directory : Path
    skipped : bool
        True if it was up to date and left alone.
    reasons : tuple of str
        Why it was (re)built (empty if skipped).
    columns : tuple of str
        The clustered dimensions: the model's features (the inputs, or with
        ``train.goal_frame = offset`` the goal relative to the position), then the outputs.
    n_inputs : int
        Number of features (the premise dimensions).
    centers : ndarray of shape (k, D)
        Rule centres, normalized units (the training split's bounds map into [0, 1]).
    sigmas : ndarray of shape (D,)
        ``subclust`` widths, normalized units.
    bounds : ndarray of shape (2, D)
        Training-split minima and maxima, physical units.
    seconds : float
        Clustering wall-clock (0 when skipped).
    """

    directory: Path
    skipped: bool
    reasons: tuple[str, ...]
    columns: tuple[str, ...]
    n_inputs: int
    centers: np.ndarray
    sigmas: np.ndarray
    bounds: np.ndarray
    potentials: np.ndarray
    n_rows: int
    seconds: float
    manifest: Mapping[str, Any] = field(repr=False)

    @property
    def n_rules(self) -> int:
        return int(self.centers.shape[0])

    @property
    def centers_physical(self) -> np.ndarray:
        """Rule centres in physical units, shape (k, D)."""
        return self.bounds[0] + self.centers * (self.bounds[1] - self.bounds[0])

    @property
    def sigmas_physical(self) -> np.ndarray:
        """Widths in physical units, shape (D,)."""
        return self.sigmas * (self.bounds[1] - self.bounds[0])


def run_cluster(
    run_dir: Path | str, config: Config, force: bool = False, wait: bool = False
) -> ClusterResult:
    """The ``pkm cluster`` stage: subtractive clustering of the joint training data.

    Reads ``run_dir/dataset``, writes ``run_dir/clusters`` (see the module docstring); skipped
    if up to date (same dataset files, same ``cluster`` section, ``train.inputs`` and goal
    frame, outputs intact) unless ``force``. One writer at a time: another process writing
    ``run_dir/clusters`` is a :class:`~pkmpipe.exceptions.StageLockedError`, or is waited for
    with ``wait`` (as is one still writing ``run_dir/dataset``).

    Raises
    ------
    ArtifactError
        The data set is missing or damaged, or was generated for another problem than
        ``config``'s (naming the keys).
    """
    upstream_ready(Path(run_dir), ((DATASET, GENERATE_CMD),), wait)
    with stage_lock(Path(run_dir) / CLUSTERS, CLUSTER_CMD, wait=wait):
        return _cluster(Path(run_dir), config, force)


def _cluster(run_dir: Path, config: Config, force: bool) -> ClusterResult:
    """:func:`run_cluster` under the stage's lock."""
    from pkmpipe.fuzzy.subclust import SubtractiveClustering

    directory = run_dir / CLUSTERS
    data_manifest = check_upstream(run_dir, DATASET, GENERATE_CMD)
    check_same_problem(run_dir / DATASET, data_manifest, config, CLUSTER_CMD)
    params = _cluster_params(config)
    upstream = _upstream_hashes(data_manifest, DATASET, (SAMPLES, TRAJECTORIES))
    inputs = _stage_inputs(upstream, params)
    reasons = _staleness(directory, inputs, params)
    if reasons is None and not force:
        return load_clusters(run_dir, skipped=True)

    data = load_training_data(run_dir, config)
    T, features = model_features(config)
    Z = np.hstack([_features(data.train.X, T), data.train.Y])
    columns = (*features, *data.output_names)
    bounds = _bounds(Z, columns, "training split")
    span = bounds[1] - bounds[0]
    Zn = (Z - bounds[0]) / span

    start = time.perf_counter()
    unit_box = np.stack([np.zeros(Z.shape[1]), np.ones(Z.shape[1])])
    sc = SubtractiveClustering.from_config(config.cluster, bounds=unit_box).fit(Zn)
    seconds = time.perf_counter() - start

    arrays = {
        "centers": sc.centers_,
        "sigmas": sc.sigmas_,
        "bounds": bounds,
        "centers_physical": bounds[0] + sc.centers_ * span,
        "sigmas_physical": sc.sigmas_ * span,
        "potentials": sc.potentials_,
        "center_indices": sc.center_indices_.astype(np.int64),
    }
    description = {
        "format": "pkmpipe.clusters",
        "version": 1,
        "columns": list(columns),
        "inputs": list(data.input_names),
        "features": list(features),
        "outputs": list(data.output_names),
        "units": {c: qn.units(config.machine)[c] for c in columns},
        "train_inputs": config.train.inputs,
        "goal_frame": config.train.goal_frame if T is not None else "absolute",
        "parameters": dataclasses.asdict(config.cluster),
        "n_rules": int(sc.n_clusters_),
        "n_rows": int(Z.shape[0]),
        "normalization": "min-max of the training split (converged trajectories)",
        "centers": "normalized units; centers_physical in the units above",
    }
    begin_stage(directory)
    atomic_write_bytes(directory / CLUSTERS_NPZ, npz_bytes(arrays))
    atomic_write_text(directory / CLUSTERS_JSON, json.dumps(description, indent=2) + "\n")
    manifest = write_manifest(
        directory,
        "cluster",
        config,
        inputs,
        [CLUSTERS_NPZ, CLUSTERS_JSON],
        extra={
            PARAMS: params,
            "n_rules": int(sc.n_clusters_),
            "n_rows": int(Z.shape[0]),
            "n_trajectories": dict(data.n_trajectories),
            "seconds": round(seconds, 6),
        },
    )
    return ClusterResult(
        directory=directory,
        skipped=False,
        reasons=tuple(reasons or ["--force"]),
        columns=columns,
        n_inputs=len(features),
        centers=sc.centers_,
        sigmas=sc.sigmas_,
        bounds=bounds,
        potentials=sc.potentials_,
        n_rows=int(Z.shape[0]),
        seconds=seconds,
        manifest=manifest,
    )


def load_clusters(run_dir: Path | str, skipped: bool = True) -> ClusterResult:
    """Read ``run_dir/clusters`` (checked against its manifest) as a :class:`ClusterResult`."""
    directory = Path(run_dir) / CLUSTERS
    manifest = check_upstream(run_dir, CLUSTERS, CLUSTER_CMD)
    description = read_output_json(directory, manifest, CLUSTERS_JSON, CLUSTER_CMD)
    npz = read_output(directory, manifest, CLUSTERS_NPZ, CLUSTER_CMD)
    try:
        with np.load(io.BytesIO(npz), allow_pickle=False) as f:
            arrays = {name: np.array(f[name]) for name in f.files}
        columns = tuple(description["columns"])
        n_inputs = len(description.get("features", description["inputs"]))
        centers, sigmas, bounds = arrays["centers"], arrays["sigmas"], arrays["bounds"]
    except (OSError, ValueError, KeyError) as e:
        raise ArtifactError(f"{directory} cannot be read ({e}): run `{CLUSTER_CMD} --force`") from e
    D = len(columns)
    if centers.ndim != 2 or centers.shape[1] != D or sigmas.shape != (D,) or bounds.shape != (2, D):
        raise ArtifactError(
            f"{directory / CLUSTERS_NPZ}: arrays of shapes {centers.shape}, {sigmas.shape}, "
            f"{bounds.shape} do not match the {D} columns of {CLUSTERS_JSON}: "
            f"run `{CLUSTER_CMD} --force`"
        )
    extra = manifest.get("extra", {})
    return ClusterResult(
        directory=directory,
        skipped=skipped,
        reasons=(),
        columns=columns,
        n_inputs=n_inputs,
        centers=centers,
        sigmas=sigmas,
        bounds=bounds,
        potentials=arrays.get("potentials", np.full(centers.shape[0], np.nan)),
        n_rows=int(description.get("n_rows", extra.get("n_rows", 0))),
        seconds=0.0,
        manifest=manifest,
    )


# --- training ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class TrainResult:
    """What ``DIR/model`` holds, and whether this call built it.

    Attributes
    ----------
    directory : Path
    skipped : bool
        True if it was up to date and left alone.
    reasons : tuple of str
        Why it was (re)built (empty if skipped).
    planner : OnlinePlanner
        The saved model (physical units).
    metrics : mapping
        ``metrics[split]`` = ``{"n": rows, "normalized": {output: rms, "all": rms},
        "physical": {output: rms}}``; RMS NaN for a split without rows.
    history : ndarray of shape (n_epochs, 3)
        Per epoch: training RMS, checking RMS (NaN without checking data), LM damping
        (normalized units, RMS over the three outputs).
    best_epoch, n_epochs : int
    seconds : float
        Training wall-clock (the recorded one when skipped).
    """

    directory: Path
    skipped: bool
    reasons: tuple[str, ...]
    planner: OnlinePlanner
    metrics: Mapping[str, Any]
    history: np.ndarray
    best_epoch: int
    n_epochs: int
    seconds: float
    manifest: Mapping[str, Any] = field(repr=False)


def run_train(
    run_dir: Path | str,
    config: Config,
    force: bool = False,
    callback: EpochCallback | None = None,
    wait: bool = False,
) -> TrainResult:
    """The ``pkm train`` stage: NeFuMOP on the data set's training split, from the clusters.

    Reads ``run_dir/dataset`` and ``run_dir/clusters`` and writes ``run_dir/model`` (see the
    module docstring); ``callback(epoch, train_rms, check_rms, damping)`` after each epoch.
    Skipped if up to date (same dataset and cluster files, same ``train`` section, outputs
    intact) unless ``force``. Without checking rows no epoch is selected: the final one is kept.
    One writer at a time, as :func:`run_cluster`.

    Raises
    ------
    ArtifactError
        An upstream folder is missing or damaged, the data set was generated for another
        problem, or the clusters are stale (made from another data set, other clustering
        parameters or other inputs): the message names the command.
    """
    upstream_ready(Path(run_dir), ((DATASET, GENERATE_CMD), (CLUSTERS, CLUSTER_CMD)), wait)
    with stage_lock(Path(run_dir) / MODEL, TRAIN_CMD, wait=wait):
        return _train(Path(run_dir), config, force, callback)


def _train(
    run_dir: Path, config: Config, force: bool, callback: EpochCallback | None
) -> TrainResult:
    """:func:`run_train` under the stage's lock."""
    directory = run_dir / MODEL
    data_manifest = check_upstream(run_dir, DATASET, GENERATE_CMD)
    check_same_problem(run_dir / DATASET, data_manifest, config, TRAIN_CMD)
    clusters_manifest = check_upstream(run_dir, CLUSTERS, CLUSTER_CMD)
    data_hashes = _upstream_hashes(data_manifest, DATASET, (SAMPLES, TRAJECTORIES))

    # Clusters from another data set or other parameters would silently mix: refuse them.
    expected = _stage_inputs(data_hashes, _cluster_params(config))
    stale = _staleness(run_dir / CLUSTERS, expected, _cluster_params(config))
    if stale is not None:
        raise ArtifactError(
            f"{run_dir / CLUSTERS} is stale ({'; '.join(stale)}): run `{CLUSTER_CMD}` first"
        )

    params = _train_params(config)
    upstream = {
        **data_hashes,
        **_upstream_hashes(clusters_manifest, CLUSTERS, (CLUSTERS_NPZ, CLUSTERS_JSON)),
    }
    inputs = _stage_inputs(upstream, params)
    reasons = _staleness(directory, inputs, params)
    if reasons is None and not force:
        return _load_train_result(directory)

    from pkmpipe.fuzzy.nefumop import Normalizer, fit_nefumop

    data = load_training_data(run_dir, config)
    clusters = load_clusters(run_dir)
    T, features = model_features(config)
    if clusters.columns[: len(features)] != features:  # pragma: no cover - the hash covers it
        raise ArtifactError(
            f"{run_dir / CLUSTERS} clusters {', '.join(clusters.columns)}; this model needs "
            f"{', '.join(features)}: run `{CLUSTER_CMD} --force`"
        )
    d = len(features)
    x_norm = Normalizer.from_bounds(clusters.bounds[0, :d], clusters.bounds[1, :d])
    y_norm = Normalizer.from_bounds(clusters.bounds[0, d:], clusters.bounds[1, d:])
    Xt = x_norm.transform(_features(data.train.X, T))
    Yt = y_norm.transform(data.train.Y)
    Xc = Yc = None
    if data.check.n:
        Xc, Yc = x_norm.transform(_features(data.check.X, T)), y_norm.transform(data.check.Y)

    start = time.perf_counter()
    model = fit_nefumop(
        Xt, Yt, Xc, Yc, clusters.centers, clusters.sigmas, config.train, callback=callback
    )
    seconds = time.perf_counter() - start

    planner = OnlinePlanner.from_estimator(
        model,
        x_norm,
        y_norm,
        data.input_names,
        data.output_names,
        metadata={"train": dataclasses.asdict(config.train), "seconds": round(seconds, 6)},
        transform=T,
        feature_names=features,
        units=qn.units(config.machine),
    )
    metrics = rms_table(planner, data)
    history = np.asarray(model.history_, dtype=np.float64)
    history_doc = {
        "columns": ["epoch", "train_rms", "check_rms", "damping"],
        "units": "normalized outputs (training split's bounds), RMS over "
        + ", ".join(data.output_names),
        "best_epoch": int(model.best_epoch_),
        "n_epochs": int(model.n_epochs_),
        "rows": [[i + 1, *json_ready(row.tolist())] for i, row in enumerate(history)],
    }
    online, skipped = _fit_proposals(run_dir, config)
    begin_stage(directory)
    planner.save(directory)
    atomic_write_text(directory / HISTORY_JSON, json.dumps(history_doc, indent=2) + "\n")
    atomic_write_text(directory / METRICS_JSON, json.dumps(json_ready(metrics), indent=2) + "\n")
    from pkmpipe.online.training import remove_planner, save_planner

    if online is not None:
        proposal_files = save_planner(online, directory)
        proposal = {
            "selected": online.metadata.get("selected"),
            "checking": online.metadata.get("checking"),
            "fit_seconds": online.metadata.get("fit_seconds"),
        }
    else:
        remove_planner(directory)
        proposal_files, proposal = [], {"skipped": skipped}
    manifest = write_manifest(
        directory,
        "train",
        config,
        inputs,
        [*PLANNER_FILES, HISTORY_JSON, METRICS_JSON, *proposal_files],
        extra={
            PARAMS: params,
            "n_rules": planner.n_rules,
            "best_epoch": int(model.best_epoch_),
            "n_epochs": int(model.n_epochs_),
            "seconds": round(seconds, 6),
            "proposal": json_ready(proposal),
        },
        seed=config.train.seed,
    )
    return TrainResult(
        directory=directory,
        skipped=False,
        reasons=tuple(reasons or ["--force"]),
        planner=planner,
        metrics=metrics,
        history=history,
        best_epoch=int(model.best_epoch_),
        n_epochs=int(model.n_epochs_),
        seconds=seconds,
        manifest=manifest,
    )


def _fit_proposals(run_dir: Path, config: Config) -> tuple[Any, str]:
    """The multi-stage planner's proposal models (SPEC §10), fitted on the data set's moves
    (generated for this configuration's problem: checked before); ``(None, reason)`` where the
    data set cannot train them (too few converged moves)."""
    from pkmpipe.online.training import fit_planner, load_moves

    try:
        return fit_planner(load_moves(run_dir, config.machine), config), ""
    except DataError as e:
        return None, str(e)


def rms_table(planner: OnlinePlanner, data: TrainingData) -> dict[str, Any]:
    """RMS error of ``planner`` per split and output, normalized and physical units.

    Normalized errors divide by the output ranges of ``planner.output_bounds`` (the training
    split's), as the paper's RMS; ``"all"`` is the RMS over the three normalized outputs.
    """
    span = planner.output_bounds[1] - planner.output_bounds[0]
    out: dict[str, Any] = {}
    for split in SPLITS:
        part = data.splits[split]
        entry: dict[str, Any] = {"n": part.n}
        if part.n:
            err = planner.predict(part.X, extrapolate="ignore") - part.Y  # measured
            phys = np.sqrt(np.mean(err**2, axis=0))
            norm = np.sqrt(np.mean((err / span) ** 2, axis=0))
            entry["normalized"] = {
                **{o: float(v) for o, v in zip(data.output_names, norm, strict=True)},
                "all": float(np.sqrt(np.mean((err / span) ** 2))),
            }
            entry["physical"] = {o: float(v) for o, v in zip(data.output_names, phys, strict=True)}
        else:
            entry["normalized"] = {o: math.nan for o in (*data.output_names, "all")}
            entry["physical"] = {o: math.nan for o in data.output_names}
        out[split] = entry
    return out


def _load_train_result(directory: Path) -> TrainResult:
    manifest = read_manifest(directory)
    planner = OnlinePlanner.load(directory)
    metrics = from_json(read_output_json(directory, manifest, METRICS_JSON, TRAIN_CMD))
    hist = read_output_json(directory, manifest, HISTORY_JSON, TRAIN_CMD)
    try:
        rows = np.asarray(
            [[math.nan if v is None else float(v) for v in row[1:]] for row in hist["rows"]],
            dtype=np.float64,
        ).reshape(-1, 3)
        best, n_epochs = int(hist["best_epoch"]), int(hist["n_epochs"])
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ArtifactError(f"{directory} cannot be read ({e}): run `{TRAIN_CMD} --force`") from e
    return TrainResult(
        directory=directory,
        skipped=True,
        reasons=(),
        planner=planner,
        metrics=metrics,
        history=rows,
        best_epoch=best,
        n_epochs=n_epochs,
        seconds=float(manifest.get("extra", {}).get("seconds", math.nan)),
        manifest=manifest,
    )


# --- helpers ----------------------------------------------------------------------------------


def _bounds(Z: np.ndarray, columns: tuple[str, ...], what: str) -> np.ndarray:
    """Column minima (row 0) and maxima (row 1) of ``Z``; :class:`DataError` if one is flat.

    (Min–max as :class:`~pkmpipe.fuzzy.nefumop.Normalizer`, without importing torch.)
    """
    lo, hi = Z.min(axis=0), Z.max(axis=0)
    flat = np.flatnonzero(hi <= lo)
    if flat.size:
        c = columns[int(flat[0])]
        raise DataError(
            f"column {c} is constant ({lo[flat[0]]!r}) over the {what}: it cannot be normalized "
            "or clustered (is the data set too small?)"
        )
    return np.stack([lo, hi])
