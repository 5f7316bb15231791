"""Trajectory proposals (SPEC §10 stage 1): learned models that give a whole move from its start
and goal in one evaluation, and their persistence without pickle.

A proposal model maps the *move inputs* ``(X_0, X_T - X_0)`` (``2 n`` numbers, m) of ``B``
moves to their encoded trajectories (:mod:`pkmpipe.online.encoding`: periods and the velocity
profile in the move frame). Four kinds, all fitted on the data set's training split
(:mod:`pkmpipe.online.training`):

``rbf``
    Thin-plate-spline interpolation of every feature (:class:`~pkmpipe.fuzzy.baselines.RBFRegressor`),
    its input scales learned by leave-one-out. Its scales also say which inputs matter: the
    others are left out of the ``mlp`` and ``nefumop`` inputs, and they weight the ``knn``
    distance.
``knn``
    Inverse-distance-weighted mean of the ``k`` nearest training moves' features (distance in
    the scaled inputs): k-NN with interpolation.
``mlp``
    A tanh network on the relevant inputs, predicting the coefficients of the trajectories'
    principal-component basis (:class:`~pkmpipe.online.encoding.TrajectoryBasis`).
``nefumop``
    The paper's learner (SPEC §7: subtractive clustering, Tsukamoto or Sugeno rules, hybrid
    LSE / Levenberg–Marquardt) with the same inputs and outputs as ``mlp``, saved as a
    :class:`~pkmpipe.fuzzy.planner.OnlinePlanner` (pure numpy inference).

Persistence: ``DIR/proposal/`` holds ``proposal.json`` (format, the models, the basis size,
the inputs kept, the SHA-256 of every other file) and one plain-array ``.npz`` per model
(``nefumop/`` is an ``OnlinePlanner`` folder, which verifies itself), parsed from bytes
checked against those hashes, with ``allow_pickle=False``.
"""

from __future__ import annotations

import abc
import io
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from pkmpipe.artifacts import (
    DESCRIPTION_HASH,
    MANIFEST,
    atomic_write_bytes,
    description_hash,
    npz_bytes,
    read_manifest,
    sha256_bytes,
    sha256_file,
)
from pkmpipe.exceptions import ArtifactError, DataError
from pkmpipe.fuzzy.baselines import KNNRegressor, MLPRegressor, RBFRegressor
from pkmpipe.fuzzy.planner import OnlinePlanner
from pkmpipe.online.encoding import ENCODING, TrajectoryBasis

__all__ = [
    "BASIS_NPZ",
    "FORMAT",
    "PROPOSAL_JSON",
    "KNNProposal",
    "MLPProposal",
    "NeFuMOPProposal",
    "Proposal",
    "RBFProposal",
    "load_proposal",
    "move_inputs",
]

FORMAT = "pkmpipe.proposals"
FORMAT_VERSION = 1
PROPOSAL_JSON, BASIS_NPZ = "proposal.json", "basis.npz"


def move_inputs(starts: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """``(B, 2n)``: the start and the displacement ``X_T - X_0`` of each move (m)."""
    S = np.asarray(starts, dtype=np.float64)
    return np.concatenate([S, np.asarray(goals, dtype=np.float64) - S], axis=1)


def move_input_names(task_names: Sequence[str]) -> tuple[str, ...]:
    """Names of :func:`move_inputs`'s columns: ``x0, y0, dx, dy`` for ``(x, y)``."""
    return (*(f"{t}0" for t in task_names), *(f"d{t}" for t in task_names))


class Proposal(abc.ABC):
    """A fitted proposal model: move inputs ``(B, 2n)`` to encoded trajectories."""

    kind: ClassVar[str]

    @abc.abstractmethod
    def predict(self, inputs: np.ndarray) -> np.ndarray:
        """Encoded trajectories ``(B, n_features)`` of move inputs ``(B, 2n)`` (physical)."""

    @abc.abstractmethod
    def save(self, directory: Path) -> list[str]:
        """Write the model into ``directory``; returns the file names (relative)."""

    @classmethod
    @abc.abstractmethod
    def load(cls, directory: Path, basis: TrajectoryBasis, meta: Mapping[str, Any]) -> Proposal:
        """Read a model written by :meth:`save`."""


@dataclass(frozen=True)
class RBFProposal(Proposal):
    """Thin-plate-spline interpolation of every feature."""

    model: RBFRegressor
    kind: ClassVar[str] = "rbf"

    def predict(self, inputs: np.ndarray) -> np.ndarray:
        return self.model.predict(inputs)

    def save(self, directory: Path) -> list[str]:
        return [_write_npz(directory, "rbf.npz", self.model.state())]

    @classmethod
    def load(cls, directory: Path, basis: TrajectoryBasis, meta: Mapping[str, Any]) -> Proposal:
        return cls(RBFRegressor.from_state(_read_npz(directory, "rbf.npz", meta)))


@dataclass(frozen=True)
class KNNProposal(Proposal):
    """Inverse-distance-weighted k nearest training moves, in scaled inputs ``(x - lo) / span *
    scales`` (those of the ``rbf`` model)."""

    model: KNNRegressor
    lo: np.ndarray
    span: np.ndarray
    scales: np.ndarray
    kind: ClassVar[str] = "knn"

    def predict(self, inputs: np.ndarray) -> np.ndarray:
        return self.model.predict(self.metric(inputs))

    def metric(self, inputs: np.ndarray) -> np.ndarray:
        return (np.asarray(inputs) - self.lo) / self.span * self.scales

    def save(self, directory: Path) -> list[str]:
        arrays = {**self.model.state(), "lo": self.lo, "span": self.span, "scales": self.scales}
        return [_write_npz(directory, "knn.npz", arrays)]

    @classmethod
    def load(cls, directory: Path, basis: TrajectoryBasis, meta: Mapping[str, Any]) -> Proposal:
        a = _read_npz(directory, "knn.npz", meta)
        return cls(KNNRegressor.from_state(a), a["lo"], a["span"], a["scales"])


@dataclass(frozen=True)
class MLPProposal(Proposal):
    """A tanh network from the relevant inputs (columns ``columns``) to basis coefficients."""

    model: MLPRegressor
    basis: TrajectoryBasis
    columns: tuple[int, ...]
    kind: ClassVar[str] = "mlp"

    def predict(self, inputs: np.ndarray) -> np.ndarray:
        coef = self.model.predict(np.asarray(inputs)[:, list(self.columns)])
        return self.basis.features(coef.reshape(len(coef), -1))

    def save(self, directory: Path) -> list[str]:
        return [_write_npz(directory, "mlp.npz", self.model.state())]

    @classmethod
    def load(cls, directory: Path, basis: TrajectoryBasis, meta: Mapping[str, Any]) -> Proposal:
        model = MLPRegressor.from_state(_read_npz(directory, "mlp.npz", meta))
        return cls(model, basis, tuple(int(c) for c in meta["columns"]))


@dataclass(frozen=True)
class NeFuMOPProposal(Proposal):
    """NeFuMOP from the relevant inputs to basis coefficients (numpy inference)."""

    planner: OnlinePlanner
    basis: TrajectoryBasis
    columns: tuple[int, ...]
    kind: ClassVar[str] = "nefumop"

    def predict(self, inputs: np.ndarray) -> np.ndarray:
        # a move outside the training box gives a poorer proposal, which verification sees
        coef = self.planner.predict(np.asarray(inputs)[:, list(self.columns)], extrapolate="ignore")
        return self.basis.features(coef)

    def save(self, directory: Path) -> list[str]:
        self.planner.save(directory / "nefumop")
        return ["nefumop/params.npz", "nefumop/model.json"]

    @classmethod
    def load(cls, directory: Path, basis: TrajectoryBasis, meta: Mapping[str, Any]) -> Proposal:
        planner = OnlinePlanner.load(directory / "nefumop")
        return cls(planner, basis, tuple(int(c) for c in meta["columns"]))


KINDS: dict[str, type[Proposal]] = {
    c.kind: c for c in (RBFProposal, KNNProposal, MLPProposal, NeFuMOPProposal)
}


def load_proposal(
    kind: str, directory: Path, basis: TrajectoryBasis, meta: Mapping[str, Any]
) -> Proposal:
    """The saved proposal model ``kind`` of ``directory``."""
    if kind not in KINDS:
        raise ArtifactError(
            f"{directory / PROPOSAL_JSON}: unknown proposal model {kind!r}; this pkmpipe "
            f"knows {', '.join(KINDS)}"
        )
    try:
        return KINDS[kind].load(directory, basis, meta)
    except (KeyError, ValueError, DataError) as e:
        raise ArtifactError(f"{directory}: the {kind} proposal cannot be read ({e})") from e


def write_json(directory: Path, doc: Mapping[str, Any]) -> str:
    doc = {**doc, DESCRIPTION_HASH: description_hash(doc)}  # last: the files' hashes are in doc
    text = json.dumps(doc, indent=2, sort_keys=True) + "\n"
    atomic_write_bytes(directory / PROPOSAL_JSON, text.encode())
    return PROPOSAL_JSON


def read_json(directory: Path) -> dict[str, Any]:
    path = directory / PROPOSAL_JSON
    if not path.is_file():
        raise ArtifactError(
            f"{path} is missing: {directory.parent} has no proposal models (run `pkm train`)"
        )
    try:
        text = path.read_bytes()
        doc = json.loads(text)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ArtifactError(f"{path} is not valid JSON: {e}") from e
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise ArtifactError(f"{path} is not a {FORMAT} description")
    _verify_description(directory, doc, text)
    if doc.get("version") != FORMAT_VERSION:
        raise ArtifactError(
            f"{path} has format version {doc.get('version')!r}; this pkmpipe reads {FORMAT_VERSION}"
        )
    if doc.get("encoding") != ENCODING:
        raise ArtifactError(
            f"{path}: trajectories encoded as {doc.get('encoding')!r}; this pkmpipe reads "
            f"{ENCODING!r}: run `pkm train --force`"
        )
    return doc


def _verify_description(directory: Path, doc: Mapping[str, Any], text: bytes) -> None:
    """``proposal.json`` against its own content hash (it holds the other files' hashes, so an
    edited or mixed model is refused); one written before that hash existed, against the SHA-256
    that the train stage's manifest beside ``directory`` recorded for it, if there is one."""
    path = directory / PROPOSAL_JSON
    retrain = "a half-written or edited model: run `pkm train --force`"
    if DESCRIPTION_HASH in doc:
        if doc[DESCRIPTION_HASH] != description_hash(doc):
            raise ArtifactError(f"{path} does not match its own content hash ({retrain})")
        return
    if not (directory.parent / MANIFEST).is_file():
        return  # saved from Python, outside a run directory
    record = read_manifest(directory.parent)["outputs"].get(f"{directory.name}/{PROPOSAL_JSON}")
    if isinstance(record, dict) and record.get("sha256") != sha256_bytes(text):
        raise ArtifactError(
            f"{path} does not match the SHA-256 that {directory.parent / MANIFEST} recorded for "
            f"it ({retrain})"
        )


def save_basis(directory: Path, basis: TrajectoryBasis) -> str:
    return _write_npz(directory, BASIS_NPZ, basis.arrays())


def load_basis(directory: Path, doc: Mapping[str, Any]) -> TrajectoryBasis:
    try:
        return TrajectoryBasis.from_arrays(_read_npz(directory, BASIS_NPZ, doc))
    except KeyError as e:
        raise ArtifactError(f"{directory / BASIS_NPZ} lacks {e.args[0]!r}") from e


def _write_npz(directory: Path, name: str, arrays: Mapping[str, Any]) -> str:
    atomic_write_bytes(directory / name, npz_bytes({k: np.asarray(v) for k, v in arrays.items()}))
    return name


def file_hashes(directory: Path, names: list[str]) -> dict[str, str]:
    """SHA-256 of the files ``names`` of ``directory``, recorded in ``proposal.json``."""
    return {n: sha256_file(directory / n) for n in names}


def _read_npz(directory: Path, name: str, doc: Mapping[str, Any]) -> dict[str, np.ndarray]:
    """The arrays of ``directory/name``, parsed from bytes checked against the SHA-256 that
    ``proposal.json`` recorded for it (``doc["files"]``)."""
    path = directory / name
    if not path.is_file():
        raise ArtifactError(f"{path} is missing: run `pkm train --force`")
    try:
        data = path.read_bytes()
    except OSError as e:
        raise ArtifactError(f"{path} cannot be read: {e.strerror}") from e
    expected = (doc.get("files") or {}).get(name)
    if expected != sha256_bytes(data):
        raise ArtifactError(
            f"{path} does not match the SHA-256 {PROPOSAL_JSON} recorded for it (a half-written "
            "or edited model): run `pkm train --force`"
        )
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            return {k: np.array(npz[k]) for k in npz.files}
    except (OSError, ValueError, EOFError) as e:
        raise ArtifactError(f"{path} cannot be read as plain arrays: {e}") from e
