"""Fitting the proposal models on the data set (SPEC §10 stage 1), and saving the planner.

The data are whole moves: the converged trajectories of ``DIR/dataset`` with their periods and
accelerations. The training split fits every model; the checking split only selects (the
epoch of the MLP and of NeFuMOP, as NeFuMOP's MATLAB ``anfis`` semantics) and is scored as a
planner (share feasible, cost ratio to its ALD optima) for the record; the testing split is
never touched here.
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pkmpipe.config import Config
from pkmpipe.exceptions import DataError
from pkmpipe.fuzzy.baselines import KNNRegressor, MLPRegressor, RBFRegressor
from pkmpipe.machine import names
from pkmpipe.machine.base import Machine
from pkmpipe.online.encoding import ENCODING, TrajectoryBasis, encode
from pkmpipe.online.planner import PROPOSAL_DIR, MultiStagePlanner
from pkmpipe.online.proposal import (
    FORMAT,
    FORMAT_VERSION,
    KNNProposal,
    MLPProposal,
    NeFuMOPProposal,
    Proposal,
    RBFProposal,
    file_hashes,
    move_input_names,
    move_inputs,
    save_basis,
    write_json,
)
from pkmpipe.run_layout import DATASET, GENERATE_CMD, SAMPLES, TRAJECTORIES

__all__ = [
    "MIN_TRAINING_MOVES",
    "RELEVANCE",
    "MoveData",
    "fit_planner",
    "load_moves",
    "remove_planner",
    "save_planner",
]

#: Inputs whose learned RBF scale is below this fraction of the largest are left out of the
#: MLP and NeFuMOP inputs (the data say they do not matter).
RELEVANCE = 0.05
#: Fewest converged training moves the proposal models are fitted on.
MIN_TRAINING_MOVES = 6
#: Hidden layers of the MLP proposal.
MLP_HIDDEN = (32, 32)
#: Acceleration columns of ``samples.parquet`` (SPEC §9), in task-coordinate order.


@dataclass(frozen=True)
class MoveData:
    """Whole moves of a data set (converged trajectories), physical units.

    ``traj_id`` ``(m,)``, ``split`` ``(m,)`` (``train``/``test``/``check``), ``starts``,
    ``goals`` ``(m, n)`` (m), ``h`` ``(m, N)`` (s), ``v`` ``(m, N, n)`` (m/s²), ``cost``
    ``(m,)`` (the ALD optimum's eq. 17), ``n_excluded`` trajectories left out (not converged).
    """

    traj_id: np.ndarray
    split: np.ndarray
    starts: np.ndarray
    goals: np.ndarray
    h: np.ndarray
    v: np.ndarray
    cost: np.ndarray
    n_excluded: int = 0

    @property
    def n(self) -> int:
        return int(self.traj_id.size)

    def subset(self, split: str) -> MoveData:
        m = self.split == split
        return MoveData(
            self.traj_id[m],
            self.split[m],
            self.starts[m],
            self.goals[m],
            self.h[m],
            self.v[m],
            self.cost[m],
            0,
        )


def load_moves(run_dir: Path | str, machine: Machine) -> MoveData:
    """The converged moves of ``run_dir/dataset`` (columns named by ``machine``), from bytes
    checked against its manifest."""
    from pkmpipe.artifacts import check_upstream, read_output_table

    manifest = check_upstream(run_dir, DATASET, GENERATE_CMD)
    d = Path(run_dir) / DATASET
    start_cols, goal_cols = names.start_names(machine), names.goal_names(machine)
    accel = names.acceleration_names(machine)
    t = read_output_table(
        d,
        manifest,
        TRAJECTORIES,
        GENERATE_CMD,
        ["traj_id", "split", "status", *start_cols, *goal_cols, "cost"],
    )
    s = read_output_table(d, manifest, SAMPLES, GENERATE_CMD, ["traj_id", "k", "h", *accel])
    tid = t.column("traj_id").to_numpy().astype(np.int64)
    status = np.asarray(t.column("status").to_pylist(), dtype=object)
    keep = status == "converged"
    sid = s.column("traj_id").to_numpy().astype(np.int64)
    k = s.column("k").to_numpy().astype(np.int64)
    N = int(k.max()) + 1 if k.size else 0
    order = np.lexsort((k, sid))
    sid, k = sid[order], k[order]
    h_all = s.column("h").to_numpy()[order]
    v_all = np.stack([s.column(c).to_numpy()[order] for c in accel], -1)
    ids = tid[keep]
    pos = np.searchsorted(sid, ids)  # first row of each kept trajectory
    if N == 0 or sid.size != tid.size * N or np.any(sid[pos] != ids):
        raise DataError(f"{d / 'samples.parquet'}: expected {N} samples per trajectory")
    rows = pos[:, None] + np.arange(N)[None]
    h = h_all[rows]
    v = v_all[rows]
    col = {
        c: t.column(c).to_numpy().astype(np.float64)[keep]
        for c in (*start_cols, *goal_cols, "cost")
    }
    out = MoveData(
        traj_id=ids,
        split=np.asarray(t.column("split").to_pylist(), dtype=object)[keep],
        starts=np.stack([col[c] for c in start_cols], -1),
        goals=np.stack([col[c] for c in goal_cols], -1),
        h=h,
        v=v,
        cost=col["cost"],
        n_excluded=int((~keep).sum()),
    )
    if not (np.isfinite(out.h).all() and np.isfinite(out.v).all()):
        raise DataError(
            f"{d}: a converged trajectory holds NaN or infinite periods or accelerations"
        )
    return out


def fit_planner(moves: MoveData, config: Config) -> MultiStagePlanner:
    """Fit the proposal models of ``config.online.models`` on the training moves; the
    checking moves select epochs and are scored as a planner (in the planner's metadata)."""
    lim, on = config.limits, config.online
    train, check = moves.subset("train"), moves.subset("check")
    if train.n < MIN_TRAINING_MOVES:
        raise DataError(
            f"the training split has {train.n} converged moves; the proposal models need at "
            f"least {MIN_TRAINING_MOVES} (generate a larger data set)"
        )
    if train.h.shape[1] != config.problem.N:
        raise DataError(
            f"the data set's trajectories have {train.h.shape[1]} periods; problem.N = "
            f"{config.problem.N}"
        )
    t0 = time.perf_counter()
    F = encode(train.h, train.v, train.starts, train.goals, lim.h_max, lim.v_max)
    X = move_inputs(train.starts, train.goals)
    basis = TrajectoryBasis.fit(F, min(on.n_components, train.n - 1))
    t_rbf = time.perf_counter()
    rbf = RBFRegressor().fit(X, F)  # also the input relevance of the other models
    t_rbf = time.perf_counter() - t_rbf
    columns = tuple(int(j) for j in np.flatnonzero(rbf.scales_ >= RELEVANCE * rbf.scales_.max()))
    input_names = move_input_names(config.machine.task_names)
    Xc = move_inputs(check.starts, check.goals) if check.n else None
    Zc = (
        basis.coefficients(
            encode(check.h, check.v, check.starts, check.goals, lim.h_max, lim.v_max)
        )
        if check.n
        else None
    )
    Z = basis.coefficients(F)
    proposals: dict[str, Proposal] = {}
    seconds: dict[str, float] = {}
    for kind in on.models:
        t = time.perf_counter()
        if kind == "rbf":
            proposals[kind] = RBFProposal(rbf)
        elif kind == "knn":
            lo, span = rbf.state()["lo"], rbf.state()["span"]
            knn = KNNProposal(KNNRegressor(on.knn_neighbors, "distance"), lo, span, rbf.scales_)
            knn.model.fit(knn.metric(X), F)
            proposals[kind] = knn
        elif kind == "mlp":
            mlp = MLPRegressor(hidden=MLP_HIDDEN, epochs=on.mlp_epochs, seed=on.seed)
            sel = list(columns)
            mlp.fit(X[:, sel], Z, None if Xc is None else Xc[:, sel], Zc)
            proposals[kind] = MLPProposal(mlp, basis, columns)
        elif kind == "nefumop":
            proposals[kind] = _fit_nefumop(X, Z, Xc, Zc, columns, input_names, config, basis)
        seconds[kind] = time.perf_counter() - t + (t_rbf if kind == "rbf" else 0.0)
    meta: dict[str, Any] = {
        "n_training_moves": train.n,
        "n_checking_moves": check.n,
        "inputs": list(input_names),
        "input_scales": rbf.scales_.tolist(),
        "relevant_inputs": [input_names[j] for j in columns],
        "rbf_smoothing": rbf.smoothing_,
        "rbf_loo_rms": rbf.loo_rms_,
        "basis_components": basis.n_components,
        "basis_explained": float(basis.explained[-1]),
        "fit_seconds": {k: round(v, 6) for k, v in seconds.items()},
        "fit_seconds_total": round(time.perf_counter() - t0, 6),
        "models": {
            k: ({"columns": list(columns)} if k in ("mlp", "nefumop") else {}) for k in proposals
        },
    }
    planner = MultiStagePlanner(config, proposals, meta)
    if check.n:
        planner.metadata["checking"] = checking_figures(planner, check)
    meta["selected"] = [select_model(planner.metadata.get("checking", {}), tuple(proposals))]
    planner.metadata["selected"] = meta["selected"]
    default = list(proposals) if on.ensemble else meta["selected"]
    return MultiStagePlanner(config, proposals, planner.metadata, default)


def select_model(checking: Mapping[str, Any], models: tuple[str, ...]) -> str:
    """The model that plans best on the checking split: highest share feasible, then lowest
    median cost ratio; the first of ``models`` without checking figures."""
    scored = [
        (-checking[m]["feasible_share"], checking[m]["cost_ratio_median"] or np.inf, i, m)
        for i, m in enumerate(models)
        if m in checking
    ]
    return min(scored)[3] if scored else models[0]


def checking_figures(planner: MultiStagePlanner, check: MoveData) -> dict[str, Any]:
    """Each model alone and all together as a planner on ``check``'s moves: share feasible
    and cost ratio to the ALD optimum (median, max)."""
    out: dict[str, Any] = {}
    for name in (*planner.models, "all"):
        lb = planner.learned(check.starts, check.goals, None if name == "all" else (name,))
        ok = lb.feasible
        ratio = lb.scores.cost[ok] / check.cost[ok]
        out[name] = {
            "feasible_share": float(ok.mean()),
            "cost_ratio_median": float(np.median(ratio)) if ratio.size else None,
            "cost_ratio_max": float(ratio.max()) if ratio.size else None,
        }
    return out


def _fit_nefumop(
    X: np.ndarray,
    Z: np.ndarray,
    Xc: np.ndarray | None,
    Zc: np.ndarray | None,
    columns: tuple[int, ...],
    names: tuple[str, ...],
    config: Config,
    basis: TrajectoryBasis,
) -> NeFuMOPProposal:
    from pkmpipe.fuzzy.nefumop import Normalizer, fit_nefumop
    from pkmpipe.fuzzy.planner import OnlinePlanner
    from pkmpipe.fuzzy.subclust import SubtractiveClustering

    sel = list(columns)
    xn, zn = Normalizer().fit(X[:, sel]), Normalizer().fit(Z)
    Xt, Zt = xn.transform(X[:, sel]), zn.transform(Z)
    D = Xt.shape[1] + Zt.shape[1]
    unit = np.stack([np.zeros(D), np.ones(D)])
    cl = config.cluster
    sc = SubtractiveClustering(
        radius=config.online.nefumop_radius,
        squash_factor=cl.squash_factor,
        accept_ratio=cl.accept_ratio,
        reject_ratio=cl.reject_ratio,
        block_size=cl.block_size,
        bounds=unit,
    ).fit(np.hstack([Xt, Zt]))
    check = (
        (None, None) if Xc is None or Zc is None else (xn.transform(Xc[:, sel]), zn.transform(Zc))
    )
    model = fit_nefumop(Xt, Zt, check[0], check[1], sc.centers_, sc.sigmas_, config.train)
    planner = OnlinePlanner.from_estimator(
        model,
        xn,
        zn,
        input_names=[names[j] for j in sel],
        output_names=[f"c{i}" for i in range(Z.shape[1])],
        metadata={
            "role": "trajectory proposal: basis coefficients of (start, goal - start)",
            "n_rules": int(sc.n_clusters_),
            "radius": config.online.nefumop_radius,
        },
    )
    return NeFuMOPProposal(planner, basis, columns)


def remove_planner(model_dir: Path | str) -> None:
    """Remove ``model_dir/proposal`` (a model rebuilt without proposal models)."""
    directory = Path(model_dir) / PROPOSAL_DIR
    if directory.exists():
        shutil.rmtree(directory)


def save_planner(planner: MultiStagePlanner, model_dir: Path | str) -> list[str]:
    """Write ``model_dir/proposal/``; returns the files written, relative to ``model_dir``."""
    directory = Path(model_dir) / PROPOSAL_DIR
    remove_planner(model_dir)  # files of models no longer trained must not linger
    directory.mkdir(parents=True)
    basis = next((p.basis for p in planner.proposals.values() if hasattr(p, "basis")), None)
    files: list[str] = []
    for p in planner.proposals.values():
        files += p.save(directory)
    if basis is None:  # rbf / knn only: record the basis of nothing, for a uniform layout
        basis = TrajectoryBasis(np.zeros(1), np.ones(1), np.zeros((0, 1)), np.zeros(0))
    files.append(save_basis(directory, basis))
    doc: Mapping[str, Any] = {
        "format": FORMAT,
        "version": FORMAT_VERSION,
        "order": list(planner.proposals),
        "encoding": ENCODING,
        "files": file_hashes(directory, files),
        "config": planner.config.to_dict(),
        **planner.metadata,
    }
    files.append(write_json(directory, doc))
    return [f"{PROPOSAL_DIR}/{f}" for f in files]
