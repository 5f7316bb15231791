"""Online planner (SPEC §9): physical units in and out, pure numpy, save/load without pickle.

Cross-checks: the planner's folded, expanded arithmetic against the trained NeFuMOP on the
normalized data mapped back by the normalizers; save → load bit-identity; the shapes it
takes and rejects; damaged, tampered and half-written artifacts; the extrapolation policy.
"""

from __future__ import annotations

import json
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from pkmpipe.artifacts import canonical_json, sha256_bytes, sha256_file
from pkmpipe.exceptions import ArtifactError, DataError, ExtrapolationWarning, NotFittedError
from pkmpipe.fuzzy.nefumop import NeFuMOP, Normalizer
from pkmpipe.fuzzy.planner import (
    TRUST_MARGIN,
    OnlinePlanner,
    goal_frame_transform,
)
from pkmpipe.fuzzy.subclust import SubtractiveClustering

LO = np.array([-0.8, -1.72, -0.2, -0.2, -0.8, -1.72])
HI = np.array([0.8, -0.72, 0.2, 0.2, 0.8, -0.72])
Trained = tuple[OnlinePlanner, NeFuMOP, Normalizer, Normalizer]


def physical_data(rng: np.random.Generator, n: int, d: int) -> tuple[np.ndarray, np.ndarray]:
    """States in m, m/s (and goals in m); forces in N, periods in s, smooth in the inputs."""
    X = rng.uniform(LO[:d], HI[:d], size=(n, d))
    tau1 = 400 * np.sin(2 * X[:, 0]) + 900 * X[:, 2] + (40 * X[:, -1] if d == 6 else 0)
    tau2 = 500 * np.cos(X[:, 1] + 1.2) - 1200 * X[:, 3]
    h = 0.35 + 0.3 * np.tanh(X[:, 0] - X[:, 1] - 1.2)
    return X, np.column_stack([tau1, tau2, h])


def train(d: int, kind: str) -> Trained:
    rng = np.random.default_rng(d)
    X, Y = physical_data(rng, 300, d)
    xn, yn = Normalizer().fit(X), Normalizer().fit(Y)
    Xn, Yn = xn.transform(X), yn.transform(Y)
    sc = SubtractiveClustering(radius=0.6).fit(np.hstack([Xn, Yn]))
    model = NeFuMOP(consequent=kind, epochs=4).fit(Xn, Yn, sc.centers_, sc.sigmas_)
    return OnlinePlanner.from_estimator(model, xn, yn), model, xn, yn


@pytest.fixture(scope="module", params=["tsukamoto", "sugeno"])
def trained(request: pytest.FixtureRequest) -> Trained:
    return train(4, request.param)


def test_planner_equals_the_model_in_physical_units(trained: Trained) -> None:
    planner, model, xn, yn = trained
    rng = np.random.default_rng(1)
    X, _ = physical_data(rng, 200, 4)
    X[0] = 2 * HI[:4]  # out of the training box: still the model's value
    expected = yn.inverse_transform(model.predict(xn.transform(X)))
    got = planner.predict(X, extrapolate="ignore")
    assert got.shape == (200, 3)
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-9 * np.abs(expected).max())
    # one state of shape (4,): the lean path, same numbers
    np.testing.assert_allclose(planner.predict(X[3]), got[3:4], rtol=1e-12, atol=1e-10)
    assert planner.n_rules == model.n_rules_
    assert planner.input_names == ("x", "y", "xd", "yd")
    assert planner.output_names == ("tau1", "tau2", "h")


def test_far_inputs_fall_back_to_the_shifted_softmax(trained: Trained) -> None:
    planner, model, xn, yn = trained
    X = np.array([[40.0, 40.0, 9.0, -9.0]])  # every rule strength underflows to 0
    expected = yn.inverse_transform(model.predict(xn.transform(X)))
    for got in (planner.predict(X, "ignore"), planner.predict(X[0], "ignore")):
        assert np.all(np.isfinite(got))
        np.testing.assert_allclose(got, expected, rtol=1e-6)


def test_save_load_gives_identical_predictions(trained: Trained, tmp_path: Path) -> None:
    planner, model, _, _ = trained
    planner.save(tmp_path / "model")
    loaded = OnlinePlanner.load(tmp_path / "model")
    X, _ = physical_data(np.random.default_rng(2), 500, 4)
    np.testing.assert_array_equal(loaded.predict(X), planner.predict(X))
    np.testing.assert_array_equal(loaded.predict(X[7]), planner.predict(X[7]))
    meta = json.loads((tmp_path / "model" / "model.json").read_text())
    assert meta["consequent"] == model.consequent
    assert meta["n_rules"] == model.n_rules_
    assert meta["inputs"] == ["x", "y", "xd", "yd"]
    assert meta["units"]["tau1"] == "N"
    assert meta["metadata"]["best_epoch"] == model.best_epoch_
    with np.load(tmp_path / "model" / "params.npz", allow_pickle=False) as data:
        assert all(data[name].dtype == np.float64 for name in data.files)


def test_shapes_accepted_and_rejected(trained: Trained) -> None:
    planner = trained[0]
    assert planner.predict(np.array([0.0, -1.2, 0.0, 0.0])).shape == (1, 3)
    assert planner.predict(np.tile([0.0, -1.2, 0.0, 0.0], (5, 1))).shape == (5, 3)
    assert planner.predict([[0.1, -1.1, 0.0, 0.05]]).shape == (1, 3)
    for bad in (np.zeros(3), np.zeros((5, 6)), np.zeros((2, 2, 4)), np.float64(1.0)):
        with pytest.raises(DataError, match=r"this planner takes \(n, 4\) or \(4,\)"):
            planner.predict(bad)
    with pytest.raises(DataError, match="NaN"):
        planner.predict(np.array([[0.0, np.nan, 0.0, 0.0]]))
    with pytest.raises(DataError, match="NaN"):
        planner.predict(np.array([0.0, np.inf, 0.0, 0.0]))


def test_state_goal_planner_takes_six_inputs(tmp_path: Path) -> None:
    planner, model, xn, yn = train(6, "tsukamoto")
    X, _ = physical_data(np.random.default_rng(3), 50, 6)
    expected = yn.inverse_transform(model.predict(xn.transform(X)))
    np.testing.assert_allclose(
        planner.predict(X), expected, rtol=1e-9, atol=1e-9 * np.abs(expected).max()
    )
    assert planner.input_names == ("x", "y", "xd", "yd", "xT", "yT")
    assert planner.predict(X[0]).shape == (1, 3)
    with pytest.raises(DataError, match=r"\(n, 6\)"):
        planner.predict(X[:, :4])
    loaded = OnlinePlanner.load(planner.save(tmp_path / "m6"))
    np.testing.assert_array_equal(loaded.predict(X), planner.predict(X))


def test_goal_frame_transform_is_the_offset_of_the_goal() -> None:
    T, names = goal_frame_transform(("x", "y", "xd", "yd", "xT", "yT"), "offset")
    assert names == ("x", "y", "xd", "yd", "xT-x", "yT-y")
    assert T is not None
    X = np.random.default_rng(0).normal(size=(7, 6))
    expected = np.column_stack([X[:, :4], X[:, 4] - X[:, 0], X[:, 5] - X[:, 1]])
    np.testing.assert_array_equal(X @ T, expected)
    assert goal_frame_transform(("x", "y", "xd", "yd", "xT", "yT"), "absolute") == (
        None,
        ("x", "y", "xd", "yd", "xT", "yT"),
    )
    assert goal_frame_transform(("x", "y", "xd", "yd"), "offset") == (None, ("x", "y", "xd", "yd"))
    with pytest.raises(DataError, match="goal_frame = 'polar' is not allowed"):
        goal_frame_transform(("x", "y"), "polar")


@pytest.mark.parametrize("kind", ["tsukamoto", "sugeno"])
def test_offset_frame_planner_on_raw_inputs_equals_model_on_features(
    kind: str, tmp_path: Path
) -> None:
    T, names = goal_frame_transform(("x", "y", "xd", "yd", "xT", "yT"), "offset")
    assert T is not None
    rng = np.random.default_rng(5)
    X, Y = physical_data(rng, 300, 6)
    F = X @ T
    xn, yn = Normalizer().fit(F), Normalizer().fit(Y)
    Fn, Yn = xn.transform(F), yn.transform(Y)
    sc = SubtractiveClustering(radius=0.6).fit(np.hstack([Fn, Yn]))
    model = NeFuMOP(consequent=kind, epochs=3).fit(Fn, Yn, sc.centers_, sc.sigmas_)
    planner = OnlinePlanner.from_estimator(model, xn, yn, transform=T, feature_names=names)
    assert planner.input_names == ("x", "y", "xd", "yd", "xT", "yT")
    assert planner.feature_names == names
    assert (planner.n_inputs, planner.n_features) == (6, 6)

    Xq, _ = physical_data(np.random.default_rng(6), 100, 6)
    Xq[0] = [40.0, 40.0, 9.0, -9.0, -40.0, 40.0]  # every strength underflows: the fallback
    expected = yn.inverse_transform(model.predict(xn.transform(Xq @ T)))
    got = planner.predict(Xq, extrapolate="ignore")
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-9 * np.abs(expected).max())
    for i in (0, 3):  # the lean one-query path applies the transform too
        np.testing.assert_allclose(
            planner.predict(Xq[i], extrapolate="ignore"), got[i : i + 1], rtol=1e-9, atol=1e-9
        )

    directory = planner.save(tmp_path / "offset")
    loaded = OnlinePlanner.load(directory)
    np.testing.assert_array_equal(loaded.predict(Xq, extrapolate="ignore"), got)
    np.testing.assert_array_equal(loaded.predict(Xq[5]), planner.predict(Xq[5]))
    assert loaded.feature_names == names
    meta = json.loads((directory / "model.json").read_text())
    assert meta["version"] == 3
    assert meta["inputs"] == ["x", "y", "xd", "yd", "xT", "yT"]
    assert meta["features"] == list(names)
    assert meta["units"]["xT-x"] == "m"


def _manifest(directory: Path) -> None:
    """A stage manifest beside a saved planner listing its files' hashes (as `pkm train`)."""
    outputs = {n: {"sha256": sha256_file(directory / n)} for n in ("params.npz", "model.json")}
    (directory / "manifest.json").write_text(json.dumps({"outputs": outputs}))


def test_version_1_files_load_where_a_manifest_vouches_for_them(
    trained: Trained, tmp_path: Path
) -> None:
    planner = trained[0]
    directory = planner.save(tmp_path / "v1")
    meta = json.loads((directory / "model.json").read_text())
    for key in ("features", "n_features", "params_sha256", "description_sha256"):
        del meta[key]
    (directory / "model.json").write_text(json.dumps({**meta, "version": 1}))
    with pytest.raises(
        ArtifactError,
        match=r"format version 1, which records no content hashes"
        r".*nothing verifies .*params\.npz",
    ):
        OnlinePlanner.load(directory)
    _manifest(directory)
    loaded = OnlinePlanner.load(directory)
    assert loaded.transform is None
    assert loaded.feature_names == loaded.input_names == planner.input_names
    X, _ = physical_data(np.random.default_rng(4), 20, 4)
    np.testing.assert_array_equal(loaded.predict(X), planner.predict(X))
    with np.load(directory / "params.npz") as data:
        np.savez(
            directory / "params.npz",
            **{**data, "p": 30 * data["p"]}
            if planner.p is not None
            else {**data, "coef": 30 * data["coef"]},
        )
    with pytest.raises(ArtifactError, match=r"params\.npz does not match its hash in .*manifest"):
        OnlinePlanner.load(directory)
    (directory / "model.json").write_text(json.dumps({**meta, "version": 4}))
    with pytest.raises(ArtifactError, match="format version 4"):
        OnlinePlanner.load(directory)


def test_tampered_weights_and_description_are_refused(trained: Trained, tmp_path: Path) -> None:
    planner = trained[0]
    directory = planner.save(tmp_path / "m")
    with np.load(directory / "params.npz") as data:
        arrays = dict(data)
    name = "p" if planner.p is not None else "coef"
    np.savez(directory / "params.npz", **{**arrays, name: 30 * arrays[name]})  # 30x the forces
    with pytest.raises(ArtifactError) as caught:
        OnlinePlanner.load(directory)
    assert str(caught.value).startswith(
        f"{directory / 'params.npz'} does not match the content "
        f"hash in {directory / 'model.json'}: the model is half-"
        "written (interrupted save) or was edited"
    )
    planner.save(directory)
    meta = json.loads((directory / "model.json").read_text())
    (directory / "model.json").write_text(json.dumps({**meta, "eps": 0.01}))
    with pytest.raises(ArtifactError, match=r"model\.json does not match its own content hash"):
        OnlinePlanner.load(directory)


def test_a_save_interrupted_between_the_two_files_is_refused(
    trained: Trained, tmp_path: Path
) -> None:
    old = trained[0]
    new = OnlinePlanner(
        old.input_bounds,
        old.output_bounds,
        old.a,
        1.5 * old.b,
        old.consequent,
        old.p,
        old.s,
        old.coef,
    )
    directory = old.save(tmp_path / "m")
    staging = new.save(tmp_path / "new")
    (staging / "params.npz").replace(directory / "params.npz")  # killed before model.json
    with pytest.raises(ArtifactError, match="half-written"):
        OnlinePlanner.load(directory)
    (staging / "model.json").replace(directory / "model.json")  # the save completed
    X, _ = physical_data(np.random.default_rng(8), 30, 4)
    np.testing.assert_array_equal(OnlinePlanner.load(directory).predict(X), new.predict(X))


def test_predict_edges_empty_non_numeric_and_extrapolation(trained: Trained) -> None:
    planner = trained[0]
    for empty in ([], np.empty((0, 4)), np.empty(0)):
        out = planner.predict(empty)
        assert out.shape == (0, 3)
        assert out.dtype == np.float64
    for junk in ("abc", [["a", "b", "c", "d"]], [{}, 1, 2, 3]):
        with pytest.raises(DataError, match=r"inputs must be numbers, an array of shape \(n, 4\)"):
            planner.predict(junk)
    with pytest.raises(
        DataError, match="extrapolate = 'maybe' is not allowed; allowed: warn, raise, clip, ignore"
    ):
        planner.predict(np.zeros(4), extrapolate="maybe")

    lo, hi = planner.input_bounds
    edge = hi + TRUST_MARGIN * (hi - lo)  # on the trusted box: no warning
    far = np.array([[0.0, -1.2, 0.0, 0.0], [50.0, -1.2, 0.0, 0.0]])  # x = 50 m
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        planner.predict(edge)
        planner.predict(far[:1])
    for q in (far, far[1]):
        with pytest.warns(
            ExtrapolationWarning,
            match=r"x = 50 m \(row \d\) lies outside the "
            r"trusted box \[-?[\d.]+, [\d.]+\] m",
        ):
            warned = planner.predict(q)
        np.testing.assert_array_equal(warned, planner.predict(q, extrapolate="ignore"))
        with pytest.raises(DataError, match=r"x = 50 m .* extrapolation; pass extrapolate="):
            planner.predict(q, extrapolate="raise")
    clamped = np.array([edge[0], -1.2, 0.0, 0.0])
    np.testing.assert_allclose(
        planner.predict(far[1], extrapolate="clip"), planner.predict(clamped), rtol=1e-12
    )
    np.testing.assert_allclose(
        planner.predict(far, extrapolate="clip"),
        planner.predict(np.stack([far[0], clamped])),
        rtol=1e-12,
    )
    with pytest.warns(ExtrapolationWarning, match=r"\(1 of 2 rows are\)"):
        planner.predict(far)


def test_transform_of_the_wrong_shape_is_rejected(trained: Trained) -> None:
    p = trained[0]
    args = dict(
        input_bounds=p.input_bounds,
        output_bounds=p.output_bounds,
        a=p.a,
        b=p.b,
        consequent=p.consequent,
        p=p.p,
        s=p.s,
        coef=p.coef,
    )
    with pytest.raises(DataError, match=r"transform has shape \(4, 3\)"):
        OnlinePlanner(**args, transform=np.ones((4, 3)))
    with pytest.raises(DataError, match="3 feature names for 4 features"):
        OnlinePlanner(**args, transform=np.eye(4), feature_names=("a", "b", "c"))
    wide = OnlinePlanner(**args, transform=np.ones((5, 4)))  # 5 raw inputs, 4 features
    assert (wide.n_inputs, wide.n_features) == (5, 4)
    assert wide.predict(np.zeros(5), extrapolate="ignore").shape == (1, 3)


def _rehash(directory: Path) -> None:
    """Make model.json's hashes agree with the files again: a consistent but malformed model."""
    meta = json.loads((directory / "model.json").read_text())
    meta["params_sha256"] = sha256_file(directory / "params.npz")
    meta["description_sha256"] = sha256_bytes(
        canonical_json({k: v for k, v in meta.items() if k != "description_sha256"}).encode()
    )
    (directory / "model.json").write_text(json.dumps(meta))


def test_damaged_artifacts_raise_artifact_error(trained: Trained, tmp_path: Path) -> None:
    planner = trained[0]
    with pytest.raises(ArtifactError, match=r"model\.json is missing"):
        OnlinePlanner.load(tmp_path / "nowhere")
    good = planner.save(tmp_path / "good")

    bad_json = planner.save(tmp_path / "bad_json")
    (bad_json / "model.json").write_text("{not json")
    with pytest.raises(ArtifactError, match="not valid JSON"):
        OnlinePlanner.load(bad_json)

    wrong_format = planner.save(tmp_path / "wrong_format")
    meta = json.loads((good / "model.json").read_text())
    (wrong_format / "model.json").write_text(json.dumps({**meta, "format": "other"}))
    with pytest.raises(ArtifactError, match=r"is not a pkmpipe\.online_planner"):
        OnlinePlanner.load(wrong_format)

    with np.load(good / "params.npz", allow_pickle=False) as data:
        arrays = {name: data[name] for name in data.files}
    missing = planner.save(tmp_path / "missing")
    np.savez(missing / "params.npz", **{k: v for k, v in arrays.items() if k != "b"})
    _rehash(missing)
    with pytest.raises(ArtifactError, match=r"holds the arrays .*; .*model\.json lists"):
        OnlinePlanner.load(missing)
    meta = json.loads((missing / "model.json").read_text())
    meta["arrays"] = sorted(k for k in arrays if k != "b")
    (missing / "model.json").write_text(json.dumps(meta))
    _rehash(missing)
    with pytest.raises(ArtifactError, match="lacks 'b'"):
        OnlinePlanner.load(missing)

    pickled = planner.save(tmp_path / "pickled")
    np.savez(pickled / "params.npz", **{**arrays, "a": np.array([object()], dtype=object)})
    _rehash(pickled)
    with pytest.raises(ArtifactError, match="plain arrays"):
        OnlinePlanner.load(pickled)

    inconsistent = planner.save(tmp_path / "inconsistent")
    np.savez(inconsistent / "params.npz", **{**arrays, "a": arrays["a"][:, :3]})
    _rehash(inconsistent)
    with pytest.raises(ArtifactError, match="inconsistent"):
        OnlinePlanner.load(inconsistent)


def test_from_unfitted_estimator_raises() -> None:
    norm = Normalizer.from_bounds(np.zeros(4), np.ones(4))
    with pytest.raises(NotFittedError, match="not fitted"):
        OnlinePlanner.from_estimator(NeFuMOP(), norm, norm)


def test_inference_does_not_import_torch(trained: Trained, tmp_path: Path) -> None:
    directory = trained[0].save(tmp_path / "model")
    code = (
        "import sys\n"
        "from pkmpipe import OnlinePlanner\n"
        f"p = OnlinePlanner.load({str(directory)!r})\n"
        "p.predict([[0.0, -1.2, 0.0, 0.0]])\n"
        "assert 'torch' not in sys.modules, 'torch was imported'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)
