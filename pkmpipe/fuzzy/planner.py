"""The online planner: a trained NeFuMOP in physical units, pure numpy, saved without pickle.

``OnlinePlanner.load(DIR / "model").predict(inputs)`` maps states (the machine's pose and its
rates, e.g. ``x, y, xd, yd``, optionally with the goal ``xT, yT``) to the actuator forces and
the period (``tau1, tau2`` in N, ``h`` in s); names and units are the machine's
(:mod:`pkmpipe.machine.names`) and are saved with the model. The premises may see
fixed linear *features* of the inputs, ``f = inputs @ transform`` (the goal in the machine's
frame, ``xT - x, yT - y``: :func:`goal_frame_transform`); the transform is part of the saved
model, so callers always pass the raw inputs. The input and output normalizations are folded
into the model's arrays once, so a query is a handful of numpy operations on ``(n, k)``
arrays:

    log w = [x'^2, x'] @ W + c            (x' = f - mid, Gaussian premises, expanded)
    wbar  = softmax(log w)
    Tsukamoto:  out = wbar @ P + (wbar * logit(clip(w))) @ S
    Sugeno:     out = (wbar (x) [1, x']) @ Cs

with ``W``, ``c``, ``P``, ``S``, ``Cs`` in physical units (the output scaling and offset
included, since the ``wbar`` sum to one).

Artifact: ``params.npz`` (plain float arrays, loaded with ``allow_pickle=False``) and
``model.json`` (inputs, features, outputs and their units, consequent kind, rule count, bounds);
format version 2 adds the optional ``transform`` array; version 3 the content hashes that
:meth:`load` checks:
``params_sha256`` (of ``params.npz``, written first) and ``description_sha256`` (of the rest of
``model.json``, written last), so a half-written, mixed or edited model is refused. Files of
versions 1-2 load only where a stage manifest beside them lists their hashes.

Extrapolation: a query outside the *trusted box* (the training split's range of every feature,
widened by :data:`TRUST_MARGIN` of its span on each side) is handled by ``predict``'s
``extrapolate`` policy: ``"warn"`` (default: an :class:`~pkmpipe.exceptions.ExtrapolationWarning`
naming the feature, value and box; the prediction as computed), ``"raise"`` (a
:class:`~pkmpipe.exceptions.DataError`), ``"clip"`` (features clamped into the trusted box, no
warning) or ``"ignore"`` (for callers that measure extrapolation themselves).
"""

from __future__ import annotations

import io
import json
import math
import operator
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from pkmpipe.artifacts import (
    DESCRIPTION_HASH,
    MANIFEST,
    atomic_write_bytes,
    atomic_write_text,
    description_hash,
    npz_bytes,
    sha256_bytes,
)
from pkmpipe.exceptions import ArtifactError, DataError, ExtrapolationWarning
from pkmpipe.machine import names as qn
from pkmpipe.machine.biglide import Biglide

if TYPE_CHECKING:  # the planner never imports torch
    from pkmpipe.fuzzy.nefumop import NeFuMOP, Normalizer

__all__ = [
    "EXTRAPOLATE",
    "FORMAT",
    "GOAL_FRAMES",
    "TRUST_MARGIN",
    "OnlinePlanner",
    "goal_frame_transform",
]

FORMAT = "pkmpipe.online_planner"
FORMAT_VERSION = 3
_READABLE_VERSIONS = (1, 2, 3)
#: The first format version whose ``model.json`` holds the content hashes.
_HASHED_VERSION = 3
PARAMS_FILE, DESCRIPTION_FILE = "params.npz", "model.json"
#: The trusted box: the training range of each feature widened by this share of its span.
TRUST_MARGIN = 0.1
EXTRAPOLATE = ("warn", "raise", "clip", "ignore")
GOAL_FRAMES = ("offset", "absolute")
#: Names and units of a planner built without them: the paper's machine's.
_PAPER = Biglide()
_KINDS = ("tsukamoto", "sugeno")
_TINY = 1e-280
# Rows per block of a batch: cache-sized, and small enough that OpenBLAS stays on one thread
# (measured: its threads on these skinny products are up to 10x slower on a loaded machine).
_BLOCK = 1024
_ONE = np.ones(1)


def goal_frame_transform(
    input_names: Sequence[str], goal_frame: str
) -> tuple[np.ndarray | None, tuple[str, ...]]:
    """The fixed linear features the premises see, ``f = inputs @ T``, and their names.

    ``goal_frame = "offset"`` with inputs that hold a goal (a name ``<c>T`` beside the
    coordinate ``<c>``, e.g. ``x, y, xd, yd, xT, yT``): the goal relative to the current
    position, ``f = (x, y, xd, yd, xT - x, yT - y)`` (the same information; Gaussian product
    premises on absolute ``x, xT`` cannot express ``xT - x`` cheaply). Otherwise (``absolute``,
    or inputs without a goal) no transform: ``(None, input_names)``.
    """
    names = tuple(input_names)
    if goal_frame not in GOAL_FRAMES:
        raise DataError(
            f"goal_frame = {goal_frame!r} is not allowed; allowed: {', '.join(GOAL_FRAMES)}"
        )
    goals = [
        (j, names.index(n[:-1])) for j, n in enumerate(names) if n.endswith("T") and n[:-1] in names
    ]
    if goal_frame == "absolute" or not goals:
        return None, names
    T = np.eye(len(names))
    features = list(names)
    for j, i in goals:  # column j holds feature j: <c>T - <c>
        T[i, j] = -1.0
        features[j] = f"{names[j]}-{names[i]}"
    return T, tuple(features)


class OnlinePlanner:
    """A trained NeFuMOP in physical units (pure numpy inference).

    Parameters
    ----------
    input_bounds : array_like of shape (2, d)
        Training-split minima (row 0) and maxima (row 1) of the premise features (the inputs
        without a ``transform``), physical units.
    output_bounds : array_like of shape (2, m)
        Same for the outputs.
    a, b : array_like of shape (k, d)
        Premise centres and widths, normalized feature units.
    consequent : {"tsukamoto", "sugeno"}
    p, s : array_like of shape (k, m), optional
        Tsukamoto consequents (normalized output units).
    coef : array_like of shape (k, d + 1, m), optional
        Sugeno consequents ``[c_j0, c_j1 .. c_jd]`` (normalized units).
    input_names, output_names : sequence of str
        Column names (defaults: ``x, y, xd, yd[, xT, yT]`` and ``tau1, tau2, h``).
    transform : array_like of shape (d_in, d), optional
        Features ``f = inputs @ transform`` seen by the premises (and the Sugeno consequents);
        ``None``: the inputs themselves (``d_in = d``). See :func:`goal_frame_transform`.
    feature_names : sequence of str, optional
        Names of the ``d`` features (default: the input names without a transform).
    units : mapping, optional
        Unit of each input, feature and output name (saved in ``model.json``; default: the
        paper's machine's, :func:`pkmpipe.machine.names.units`).
    eps : float
        Strength clipping of the Tsukamoto inversion (as trained).
    metadata : mapping, optional
        JSON-serializable extras written to ``model.json`` (e.g. training history).
    """

    def __init__(
        self,
        input_bounds: Any,
        output_bounds: Any,
        a: Any,
        b: Any,
        consequent: str = "tsukamoto",
        p: Any = None,
        s: Any = None,
        coef: Any = None,
        input_names: Sequence[str] | None = None,
        output_names: Sequence[str] | None = None,
        eps: float = 1e-6,
        metadata: Mapping[str, Any] | None = None,
        transform: Any = None,
        feature_names: Sequence[str] | None = None,
        units: Mapping[str, str] | None = None,
    ) -> None:
        if consequent not in _KINDS:
            raise DataError(
                f"consequent = {consequent!r} is not allowed; allowed: {', '.join(_KINDS)}"
            )
        self.a = _array("a", a, 2)
        self.b = _array("b", b, 2)
        k, d = self.a.shape
        if self.b.shape != (k, d) or not np.all(self.b > 0.0):
            raise DataError(f"b must have the shape of a, {(k, d)}, and be > 0; got {self.b.shape}")
        self.input_bounds = _bounds("input_bounds", input_bounds, d)
        self.transform: np.ndarray | None = None
        d_in = d
        if transform is not None:
            self.transform = _array("transform", transform, 2)
            if self.transform.shape[1] != d:
                raise DataError(
                    f"transform has shape {self.transform.shape}; expected (d_in, {d}) for "
                    f"premises on {d} features"
                )
            d_in = self.transform.shape[0]
        if consequent == "tsukamoto":
            if p is None or s is None:
                raise DataError("a tsukamoto planner needs p and s")
            pa, sa = _array("p", p, 2), _array("s", s, 2)
            m = pa.shape[1]
            if pa.shape != (k, m) or sa.shape != (k, m):
                raise DataError(f"p and s must have shape ({k}, m); got {pa.shape}, {sa.shape}")
            self.p: np.ndarray | None = pa
            self.s: np.ndarray | None = sa
            self.coef: np.ndarray | None = None
        else:
            if coef is None:
                raise DataError("a sugeno planner needs coef")
            self.p = self.s = None
            self.coef = _array("coef", coef, 3)
            m = self.coef.shape[2]
            if self.coef.shape != (k, d + 1, m):
                raise DataError(f"coef must have shape ({k}, {d + 1}, m); got {self.coef.shape}")
        self.output_bounds = _bounds("output_bounds", output_bounds, m)
        if not 0.0 < eps < 0.5:
            raise DataError(f"eps = {eps} is not allowed: it must lie in (0, 0.5)")
        self.consequent = consequent
        self.eps = float(eps)
        self.input_names = tuple(input_names) if input_names is not None else _default_inputs(d_in)
        self.output_names = tuple(output_names) if output_names is not None else _default_outputs(m)
        if feature_names is not None:
            self.feature_names = tuple(feature_names)
        elif self.transform is None:
            self.feature_names = self.input_names
        else:
            self.feature_names = tuple(f"f{i}" for i in range(d))
        if len(self.input_names) != d_in or len(self.output_names) != m:
            raise DataError(
                f"{len(self.input_names)} input names and {len(self.output_names)} output names "
                f"for a model of {d_in} inputs and {m} outputs"
            )
        if len(self.feature_names) != d:
            raise DataError(f"{len(self.feature_names)} feature names for {d} features")
        self.metadata = dict(metadata or {})
        known = qn.units(_PAPER) if units is None else dict(units)
        self.units = {
            name: known.get(name, "")
            for name in dict.fromkeys((*self.input_names, *self.feature_names, *self.output_names))
        }
        self._source: Path | None = None  # the folder it was loaded from
        self._multi: Any = None  # its multi-stage planner, loaded on first use
        self._prepare()

    @property
    def n_inputs(self) -> int:
        """Columns of ``predict``'s inputs."""
        return len(self.input_names)

    @property
    def n_features(self) -> int:
        """Columns the premises see (``n_inputs`` without a transform)."""
        return int(self.a.shape[1])

    @property
    def n_outputs(self) -> int:
        return int(self.output_bounds.shape[1])

    @property
    def n_rules(self) -> int:
        return int(self.a.shape[0])

    @classmethod
    def from_estimator(
        cls,
        model: NeFuMOP,
        x_norm: Normalizer,
        y_norm: Normalizer,
        input_names: Sequence[str] | None = None,
        output_names: Sequence[str] | None = None,
        metadata: Mapping[str, Any] | None = None,
        transform: Any = None,
        feature_names: Sequence[str] | None = None,
        units: Mapping[str, str] | None = None,
    ) -> OnlinePlanner:
        """The planner of a fitted :class:`NeFuMOP` and the normalizers of its training data.

        With a ``transform``, the model was trained on the features ``inputs @ transform`` and
        ``x_norm`` normalizes those features.
        """
        if not hasattr(model, "a_"):
            from pkmpipe.exceptions import NotFittedError

            raise NotFittedError("the NeFuMOP is not fitted yet: call fit first")
        history = [[None if math.isnan(v) else float(v) for v in row] for row in model.history_]
        meta: dict[str, Any] = {
            "n_epochs": int(model.n_epochs_),
            "best_epoch": int(model.best_epoch_),
            "history_columns": ["train_rms", "check_rms", "damping"],
            "history": history,
        }
        meta.update(metadata or {})
        return cls(
            input_bounds=x_norm.bounds_,
            output_bounds=y_norm.bounds_,
            a=model.a_,
            b=model.b_,
            consequent=model.consequent,
            p=model.p_,
            s=model.s_,
            coef=model.coef_,
            input_names=input_names,
            output_names=output_names,
            eps=model.eps,
            metadata=meta,
            transform=transform,
            feature_names=feature_names,
            units=units,
        )

    # --- inference ---------------------------------------------------------------------------

    def predict(self, inputs: Any, extrapolate: str = "warn") -> np.ndarray:
        """Outputs in physical units.

        Parameters
        ----------
        inputs : array_like of shape (n, d_in) or (d_in,)
            Inputs in physical units, in the order of ``input_names`` (raw: the model applies
            its own ``transform``); ``n = 0`` (or an empty list) gives ``(0, m)``.
        extrapolate : {"warn", "raise", "clip", "ignore"}
            What to do with rows outside the trusted box (the training range of every feature
            widened by :data:`TRUST_MARGIN`; module docstring): warn and predict, raise a
            :class:`~pkmpipe.exceptions.DataError`, clamp the features into the box, or
            predict silently.

        Returns
        -------
        ndarray of shape (n, m)
            The outputs (``output_names``: the actuator forces and ``h`` in s); ``n = 1`` for a
            single input of shape ``(d,)``.

        Raises
        ------
        DataError
            Non-numeric, NaN or infinite inputs, a wrong shape, an unknown policy, or (with
            ``"raise"``) rows outside the trusted box.
        """
        try:
            x = np.asarray(inputs, dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise DataError(
                f"inputs must be numbers, an array of shape (n, {self._shape1[0]}) (columns "
                f"{', '.join(self.input_names)}); got {type(inputs).__name__}: {e}"
            ) from None
        if extrapolate not in EXTRAPOLATE:
            raise DataError(
                f"extrapolate = {extrapolate!r} is not allowed; allowed: {', '.join(EXTRAPOLATE)}"
            )
        if x.shape == self._shape1:
            f = x if self._T is None else x @ self._T
            if not math.isfinite(f @ f):
                raise DataError("inputs hold NaN or infinite values")
            # plain floats: a fifth of the cost of numpy's comparisons on a handful of values
            if extrapolate != "ignore" and not (
                all(map(operator.le, self._trust[0], v := f.tolist()))
                and all(map(operator.le, v, self._trust[1]))
            ):
                f = self._extrapolation(f.reshape(1, -1), extrapolate).ravel()
            return self._predict_one(f)
        d_in = self._shape1[0]
        if x.size == 0 and (x.ndim == 1 or (x.ndim == 2 and x.shape[1] == d_in)):
            return np.empty((0, self.n_outputs))
        if x.ndim != 2 or x.shape[1] != d_in:
            raise DataError(
                f"inputs have shape {x.shape}; this planner takes (n, {d_in}) or "
                f"({d_in},): columns {', '.join(self.input_names)}"
            )
        if not np.isfinite(x).all():
            raise DataError("inputs hold NaN or infinite values")
        if self._T is not None:
            x = x @ self._T
        if extrapolate != "ignore":
            x = self._extrapolation(x, extrapolate)
        n = x.shape[0]
        if n <= _BLOCK:
            return self._predict_block(x)
        out = np.empty((n, self.n_outputs))
        for start in range(0, n, _BLOCK):
            out[start : start + _BLOCK] = self._predict_block(x[start : start + _BLOCK])
        return out

    def _extrapolation(self, f: np.ndarray, policy: str) -> np.ndarray:
        """Features ``f`` (n, d) after the extrapolation ``policy`` (not ``"ignore"``)."""
        lo, hi = self._trust_lo, self._trust_hi
        outside = (f < lo) | (f > hi)
        if not outside.any():
            return f
        if policy == "clip":
            return np.clip(f, lo, hi)
        rows = np.flatnonzero(outside.any(axis=1))
        i, j = int(rows[0]), int(np.flatnonzero(outside[rows[0]])[0])
        name = self.feature_names[j]
        unit = self.units.get(name, "")
        many = f" ({rows.size} of {f.shape[0]} rows are)" if f.shape[0] > 1 else ""
        message = (
            f"{name} = {f[i, j]:.6g} {unit} (row {i + 1}) lies outside the trusted box "
            f"[{lo[j]:.6g}, {hi[j]:.6g}] {unit} of this model (its training range "
            f"± {TRUST_MARGIN:.0%}){many}: the prediction is an extrapolation"
        )
        if policy == "raise":
            raise DataError(f"{message}; pass extrapolate='warn' or 'clip' to predict anyway")
        warnings.warn(
            f"{message} (extrapolate='raise' refuses, 'clip' clamps)",
            ExtrapolationWarning,
            stacklevel=3,
        )
        return f

    def _predict_block(self, x: np.ndarray) -> np.ndarray:
        """Rows of a block small enough for the cache (and for single-threaded BLAS calls);
        ``x`` holds the features."""
        n, d = x.shape
        f = np.empty((n, 2 * d))
        np.subtract(x, self._mid, out=f[:, d:])
        np.multiply(f[:, d:], f[:, d:], out=f[:, :d])
        log_w = f @ self._W
        log_w += self._c
        # log w <= 0 everywhere; exp underflows (all rules) only ~27 widths out of the box
        e = np.exp(log_w)
        tot = e.sum(axis=1)
        if tot.min() < _TINY:
            far = tot < _TINY
            lw = log_w[far]
            e[far] = np.exp(lw - lw.max(axis=1, keepdims=True))
            tot[far] = e[far].sum(axis=1)
        if self._tsukamoto:
            np.clip(log_w, self._log_lo, self._log_hi, out=log_w)
            g = np.expm1(log_w)
            np.negative(g, out=g)
            np.log(g, out=g)
            np.subtract(log_w, g, out=g)  # ln(w / (1 - w)), clipped
            g *= e
            out = e @ self._P
            out += g @ self._S
        else:
            M = (e @ self._Cm).reshape(n, d + 1, -1)
            out = M[:, 0, :].copy()
            for i in range(d):
                out += f[:, d + i, None] * M[:, i + 1, :]
        out /= tot[:, None]
        return np.asarray(out)

    def _predict_one(self, x: np.ndarray) -> np.ndarray:
        """The lean path for one feature vector of shape ``(d,)``: 1-D arrays, few numpy calls.

        ``u = x alpha + beta`` directly in physical units (no expansion); the sum of the
        strengths comes out of the last matmul as an extra column.
        """
        u = x * self._alpha1
        u += self._beta1
        u *= u
        log_w = u @ self._neg_ones
        e = np.exp(log_w)
        if self._tsukamoto:
            w = np.minimum(np.maximum(e, self.eps), 1.0 - self.eps)
            g = np.log(w / (1.0 - w))
            out = np.concatenate((e, e * g)) @ self._PS1
        else:
            M = e @ self._Cm1
            out = np.concatenate((_ONE, x)) @ M[:-1].reshape(self._d + 1, -1)
            out = np.append(out, M[-1])
        tot = out[-1]
        if not tot >= _TINY:  # far out of the box: every strength underflows
            return self._predict_block(x.reshape(1, -1))
        return (out[:-1] / tot).reshape(1, -1)

    # --- persistence -------------------------------------------------------------------------

    def save(self, directory: Path | str) -> Path:
        """Write ``params.npz`` and ``model.json`` into ``directory`` (created); returns it.

        Each file is written atomically, ``model.json`` last with the content hashes that
        :meth:`load` checks: a save interrupted between the two files is refused, never mixed.
        """
        out = Path(directory)
        out.mkdir(parents=True, exist_ok=True)
        arrays: dict[str, Any] = {
            "input_bounds": self.input_bounds,
            "output_bounds": self.output_bounds,
            "a": self.a,
            "b": self.b,
        }
        if self.p is not None and self.s is not None:
            arrays.update(p=self.p, s=self.s)
        if self.coef is not None:
            arrays["coef"] = self.coef
        if self.transform is not None:
            arrays["transform"] = self.transform
        meta = {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "consequent": self.consequent,
            "inputs": list(self.input_names),
            "features": list(self.feature_names),
            "outputs": list(self.output_names),
            "units": dict(self.units),
            "n_rules": self.n_rules,
            "n_inputs": self.n_inputs,
            "n_features": self.n_features,
            "n_outputs": self.n_outputs,
            "eps": self.eps,
            "input_bounds": self.input_bounds.tolist(),
            "output_bounds": self.output_bounds.tolist(),
            "arrays": sorted(arrays),
            "metadata": self.metadata,
        }
        params = npz_bytes(arrays)
        meta["params_sha256"] = sha256_bytes(params)
        meta[DESCRIPTION_HASH] = description_hash(meta)
        atomic_write_bytes(out / PARAMS_FILE, params)
        atomic_write_text(out / DESCRIPTION_FILE, json.dumps(meta, indent=2, sort_keys=True) + "\n")
        return out

    @classmethod
    def load(cls, directory: Path | str) -> OnlinePlanner:
        """Read a planner written by :meth:`save` (no pickle), verified.

        The format and its version are checked, then the content hashes: ``params.npz``
        against ``model.json``'s ``params_sha256`` and ``model.json`` against its
        ``description_sha256`` (format 3; older files against a stage manifest beside them).
        The arrays are parsed from the very bytes that were verified.

        Raises
        ------
        ArtifactError
            Naming the path and the reason: a file missing or unreadable, another format or
            version, a hash mismatch (a half-written or edited model), inconsistent arrays.
        """
        src = Path(directory)
        meta_path, params_path = src / DESCRIPTION_FILE, src / PARAMS_FILE
        for path in (meta_path, params_path):
            if not path.is_file():
                raise ArtifactError(
                    f"{path} is missing: {src} is not a saved planner (run `pkm train`)"
                )
        try:
            text = meta_path.read_bytes()
            meta = json.loads(text)
            params = params_path.read_bytes()
        except OSError as e:
            raise ArtifactError(f"{e.filename or src} cannot be read: {e.strerror}") from e
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            raise ArtifactError(f"{meta_path} is not valid JSON: {e}") from e
        if not isinstance(meta, dict) or meta.get("format") != FORMAT:
            raise ArtifactError(f"{meta_path} is not a {FORMAT} description")
        if meta.get("version") not in _READABLE_VERSIONS:
            raise ArtifactError(
                f"{meta_path} has format version {meta.get('version')!r}; this pkmpipe reads "
                f"versions {', '.join(map(str, _READABLE_VERSIONS))}"
            )
        _verify(src, meta, text, params)
        try:
            with np.load(io.BytesIO(params), allow_pickle=False) as data:
                arrays = {name: np.array(data[name]) for name in data.files}
        except (OSError, ValueError, EOFError, KeyError) as e:
            raise ArtifactError(f"{params_path} cannot be read as plain arrays: {e}") from e
        listed = meta.get("arrays")
        if isinstance(listed, list) and sorted(arrays) != sorted(listed):
            raise ArtifactError(
                f"{params_path} holds the arrays {', '.join(sorted(arrays))}; {meta_path} lists "
                f"{', '.join(map(str, listed))}"
            )
        try:
            planner = cls(
                input_bounds=arrays["input_bounds"],
                output_bounds=arrays["output_bounds"],
                a=arrays["a"],
                b=arrays["b"],
                consequent=meta["consequent"],
                p=arrays.get("p"),
                s=arrays.get("s"),
                coef=arrays.get("coef"),
                input_names=meta["inputs"],
                output_names=meta["outputs"],
                eps=float(meta["eps"]),
                metadata=meta.get("metadata") or {},
                transform=arrays.get("transform"),
                feature_names=meta.get("features"),
                units=meta.get("units"),
            )
        except KeyError as e:
            raise ArtifactError(f"{src}: saved planner lacks {e.args[0]!r}") from e
        except (DataError, TypeError, ValueError) as e:
            raise ArtifactError(f"{src}: saved planner is inconsistent: {e}") from e
        if planner.n_rules != meta.get("n_rules"):
            raise ArtifactError(
                f"{meta_path} says n_rules = {meta.get('n_rules')!r}; {params_path} holds "
                f"{planner.n_rules} rules"
            )
        planner._source = src
        return planner

    # --- whole moves (SPEC §10) ----------------------------------------------------------------

    def plan(
        self,
        starts: Any,
        goals: Any,
        refine: bool | str = True,
        models: Sequence[str] | None = None,
    ) -> list[Any]:
        """Plan whole moves with the multi-stage planner saved beside this model by ``pkm train``
        (``DIR/model/proposal``; see :mod:`pkmpipe.online.planner`).

        ``starts``, ``goals``: ``(B, 2)`` or ``(2,)`` (m), rest to rest. ``refine``: ``True``
        refines with ALD the moves whose learned plan fails verification, ``"always"`` every
        move, ``False`` none. Returns one :class:`~pkmpipe.online.planner.MovePlan` per move.
        :meth:`predict` (the paper's step-wise planner) is unaffected.
        """
        if self._source is None:
            raise ArtifactError(
                "this planner was not loaded from a model folder: use OnlinePlanner.load(DIR) on "
                "a folder written by `pkm train`"
            )
        if self._multi is None:
            from pkmpipe.online.planner import MultiStagePlanner

            self._multi = MultiStagePlanner.load(self._source)
        return list(self._multi.plan(starts, goals, refine, models))

    # --- internals ---------------------------------------------------------------------------

    def _prepare(self) -> None:
        """Fold both normalizations into the model arrays (physical units in and out)."""
        lo, hi = self.input_bounds
        self._trust_lo = lo - TRUST_MARGIN * (hi - lo)
        self._trust_hi = hi + TRUST_MARGIN * (hi - lo)
        self._trust = (self._trust_lo.tolist(), self._trust_hi.tolist())
        self._d = lo.size
        self._mid = 0.5 * (lo + hi)
        inv = 1.0 / (hi - lo)
        # u_ji = (x_n,i - a_ji) / b_ji with x_n = x' inv + 1/2, x' = x - mid:
        alpha = inv / self.b  # (k, d)
        beta = (0.5 - self.a) / self.b
        self._W = np.ascontiguousarray(np.concatenate([-(alpha**2).T, -(2.0 * alpha * beta).T]))
        self._c = -np.sum(beta**2, axis=1)
        self._log_lo, self._log_hi = math.log(self.eps), math.log1p(-self.eps)
        ylo, yhi = self.output_bounds
        yr = yhi - ylo
        self._tsukamoto = self.consequent == "tsukamoto"
        self._T = None if self.transform is None else np.ascontiguousarray(self.transform)
        self._shape1 = (self._d if self._T is None else self._T.shape[0],)
        # the lean single-input path: u = x alpha1 + beta1 in physical units
        self._alpha1 = np.ascontiguousarray(alpha * np.ones_like(self.a))
        self._beta1 = np.ascontiguousarray(beta - self._mid * alpha)
        self._neg_ones = -np.ones(self._d)
        empty = np.empty((0, yr.size))
        self._P, self._S, self._PS1, self._Cm, self._Cm1 = empty, empty, empty, empty, empty
        if self.p is not None and self.s is not None:
            self._P = np.ascontiguousarray(self.p * yr + ylo)
            self._S = np.ascontiguousarray(self.s * yr)
            PS = np.concatenate([self._P, self._S])
            ones = np.concatenate([np.ones(self.n_rules), np.zeros(self.n_rules)])
            self._PS1 = np.ascontiguousarray(np.column_stack([PS, ones]))  # + sum of w
        if self.coef is not None:
            # c_j0 + c_j . x_n with x_n = x' inv + 1/2, then scaled to physical outputs
            c0 = self.coef[:, 0, :] + 0.5 * self.coef[:, 1:, :].sum(axis=1)
            ci = self.coef[:, 1:, :] * inv[None, :, None]
            Cs = np.concatenate([c0[:, None, :], ci], axis=1) * yr
            Cs[:, 0, :] += ylo
            self._Cm = np.ascontiguousarray(Cs.reshape(Cs.shape[0], -1))
            # raw x (not x - mid) on the lean path: fold mid into the constant term
            C1 = Cs.copy()
            C1[:, 0, :] -= np.einsum("i,kim->km", self._mid, Cs[:, 1:, :])
            self._Cm1 = np.ascontiguousarray(
                np.column_stack([C1.reshape(C1.shape[0], -1), np.ones(self.n_rules)])
            )


def _array(name: str, value: Any, ndim: int) -> np.ndarray:
    try:
        A = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise DataError(f"{name} must be a numeric array: {e}") from e
    if A.ndim != ndim or A.size == 0:
        raise DataError(f"{name} has shape {A.shape}; expected a non-empty {ndim}-D array")
    if not np.all(np.isfinite(A)):
        raise DataError(f"{name} holds NaN or infinite values")
    return A


def _bounds(name: str, value: Any, d: int) -> np.ndarray:
    B = _array(name, value, 2)
    if B.shape != (2, d):
        raise DataError(f"{name} has shape {B.shape}; expected (2, {d})")
    if not np.all(B[1] > B[0]):
        raise DataError(f"{name}: every maximum (row 1) must exceed its minimum (row 0)")
    return B


def _default_inputs(d: int) -> tuple[str, ...]:
    """The paper's machine's inputs of that count (``state``, ``state+goal``), else ``x0 …``."""
    for names in (qn.state_inputs(_PAPER), qn.state_goal_inputs(_PAPER)):
        if d == len(names):
            return names
    return tuple(f"x{i}" for i in range(d))


def _default_outputs(m: int) -> tuple[str, ...]:
    names = qn.model_outputs(_PAPER)
    return names if m == len(names) else tuple(f"y{i}" for i in range(m))


def _verify(src: Path, meta: Mapping[str, Any], text: bytes, params: bytes) -> None:
    """Check the content hashes of a saved planner (see :meth:`OnlinePlanner.load`)."""
    meta_path, params_path = src / DESCRIPTION_FILE, src / PARAMS_FILE
    retrain = "retrain it (`pkm train --force`) or save it again"
    if meta["version"] >= _HASHED_VERSION:
        if meta.get("params_sha256") != sha256_bytes(params):
            raise ArtifactError(
                f"{params_path} does not match the content hash in {meta_path}: the model is "
                f"half-written (interrupted save) or was edited; {retrain}"
            )
        if meta.get(DESCRIPTION_HASH) != description_hash(meta):
            raise ArtifactError(
                f"{meta_path} does not match its own content hash: it was edited; {retrain}"
            )
        return
    # older formats: only a stage manifest beside the files can vouch for them
    try:
        outputs = json.loads((src / MANIFEST).read_text()).get("outputs", {})
        recorded = {name: outputs[name]["sha256"] for name in (PARAMS_FILE, DESCRIPTION_FILE)}
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        raise ArtifactError(
            f"{meta_path} has format version {meta['version']}, which records no content "
            f"hashes, and no {MANIFEST} beside it lists them: nothing verifies {params_path}; "
            f"{retrain}"
        ) from None
    for name, data in ((PARAMS_FILE, params), (DESCRIPTION_FILE, text)):
        if recorded[name] != sha256_bytes(data):
            raise ArtifactError(
                f"{src / name} does not match its hash in {src / MANIFEST}: the model is "
                f"half-written or was edited; {retrain}"
            )
