"""The evaluate stage (pkmpipe.evaluation.report, ``pkm evaluate``) on a tiny pipeline run.

One module-scoped run: 8 short moves (given pairs, so that they plan fast and converge) of
N = 15 samples, 3 training epochs; the evaluation's
own ALD solves are capped (2 outer x 15 inner iterations) to keep it fast, so they end
``max_iter``, which the report must carry as data. Checks: every file written, every metric
present and finite, figures real PNGs; numbers recomputed independently from the saved
artifacts (RMS from the saved model and the Parquet data set, closed loop from the saved model,
ALD figures from the data set); stage discipline (up-to-date skip, one-line errors naming the
command for a missing, mismatched or stale upstream).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from pkmpipe.artifacts import json_ready, read_manifest, sha256_file, write_manifest
from pkmpipe.config import Config
from pkmpipe.evaluation.markdown import render_markdown
from pkmpipe.evaluation.report import EvaluateResult, _load_result, run_evaluate
from pkmpipe.evaluation.rollout import closed_loop_batch
from pkmpipe.evaluation.sections import EvaluationReport, Solve
from pkmpipe.exceptions import ArtifactError
from pkmpipe.fuzzy.planner import OnlinePlanner

PIPELINE_SET = [
    "problem.N=15",
    "dataset.n_trajectories=8",
    "train.epochs=3",
    "evaluate.table2_N=[10, 15]",
]
EVALUATE_SET = [
    *PIPELINE_SET,
    "solver.max_outer=2",
    "solver.max_inner=15",
    "evaluate.robustness_m_ee=[200, 250]",
    "evaluate.robustness_friction=[2]",
]


FIGURES = (
    "fig06_07_paper_case.png",
    "fig06_paths_table2.png",
    "fig08_time_energy.png",
    "fig09_passages.png",
    "fig10_mass.png",
    "fig11_memberships_state.png",
    "fig11_memberships_goal.png",
    "fig12_training.png",
    "fig13_circle.png",
    "fig14_closed_loop.png",
    "fig15_online.png",
    "fig16_robustness.png",
    "fig17_kappa_map.png",
)


@pytest.fixture(scope="module")
def run(
    tmp_path_factory: pytest.TempPathFactory, short_pairs: np.ndarray
) -> tuple[Path, Config, EvaluateResult]:
    from pkmpipe.dataset.generate import generate_dataset
    from pkmpipe.fuzzy.stages import run_cluster, run_train

    run_dir = tmp_path_factory.mktemp("pipeline")
    cfg = Config().with_overrides(PIPELINE_SET)
    generate_dataset(cfg, run_dir, jobs=1, pairs=short_pairs)
    run_cluster(run_dir, cfg)
    run_train(run_dir, cfg)
    ev = Config().with_overrides(EVALUATE_SET)
    steps: list[tuple[str, int, int]] = []
    result = run_evaluate(run_dir, ev, progress=lambda d, i, n: steps.append((d, i, n)))
    assert steps, "no progress reported"
    assert steps[-1][1] == steps[-1][2], "progress did not reach its total"
    return run_dir, ev, result


def leaves(obj: Any, path: str = "") -> Iterator[tuple[str, Any]]:
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from leaves(v, f"{path}.{k}")
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from leaves(v, f"{path}[{i}]")
    else:
        yield path, obj


def test_every_file_is_written(run: tuple[Path, Config, EvaluateResult]) -> None:
    run_dir, cfg, result = run
    out = run_dir / "report"
    assert not result.skipped
    assert set(result.files) == {*FIGURES, "report.md", "metrics.json"}
    for name in FIGURES:
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n", name
        assert len(data) > 10_000, name
    manifest = read_manifest(out)
    assert manifest["stage"] == "evaluate"
    assert manifest["config_hash"] == cfg.hash()
    for name, entry in manifest["outputs"].items():
        assert sha256_file(out / name) == entry["sha256"]
    # the upstream hashes it was made from
    ds = read_manifest(run_dir / "dataset")
    assert (
        manifest["inputs"]["dataset/samples.parquet"] == ds["outputs"]["samples.parquet"]["sha256"]
    )
    assert "model/params.npz" in manifest["inputs"]
    # report.md is the metrics, rendered; it shows every figure
    text = (out / "report.md").read_text()
    stored = json.loads((out / "metrics.json").read_text())
    assert text == render_markdown(EvaluationReport.from_dict(stored))
    for name in FIGURES:
        assert f"]({name})" in text
    for heading in (
        "Table II",
        "Fig. 8",
        "Fig. 9",
        "Fig. 10",
        "Tables III–IV",
        "Fig. 13",
        "closed loop",
        "Speed",
        "Paper anchors",
        "Robustness",
    ):
        assert heading in text


def test_the_typed_report_is_metrics_json(run: tuple[Path, Config, EvaluateResult]) -> None:
    """metrics.json is the typed report written out, and reads back into the same records."""
    run_dir, _, result = run
    stored = json.loads((run_dir / "report" / "metrics.json").read_text())
    assert result.metrics == stored
    again = EvaluationReport.from_dict(stored)
    assert json_ready(again.to_dict()) == stored
    assert again.paper_case == result.report.paper_case
    assert again.closed_loop == result.report.closed_loop
    assert [row.N for row in again.table2] == [10, 15]
    assert all(isinstance(row.outcome, Solve) for row in again.table2)
    # the up-to-date report is read back as the same records
    loaded = _load_result(run_dir / "report")
    assert loaded is not None
    assert loaded.skipped
    assert loaded.report.rms == result.report.rms


def test_a_metrics_json_of_another_layout_is_not_loaded(tmp_path: Path) -> None:
    """An up-to-date report whose metrics.json another pkmpipe version wrote is rebuilt, not
    read as if complete."""
    out = tmp_path / "report"
    out.mkdir()
    (out / "metrics.json").write_text(json.dumps({"stage": "evaluate", "N": 20}))
    write_manifest(out, "evaluate", Config(), {}, ["metrics.json"])
    assert _load_result(out) is None


def test_every_metric_is_present_and_finite(run: tuple[Path, Config, EvaluateResult]) -> None:
    run_dir, _, _ = run
    m = json.loads((run_dir / "report" / "metrics.json").read_text())
    for key in (
        "table2",
        "paper_case",
        "time_energy",
        "passages",
        "mass_sensitivity",
        "models",
        "rms",
        "circle",
        "closed_loop",
        "robustness",
        "speed",
        "anchors",
        "figures",
        "dataset",
    ):
        assert key in m, key
    assert [r["N"] for r in m["table2"]] == [10, 15]
    for r in m["table2"]:
        for k in (
            "status",
            "n_outer",
            "n_inner",
            "cpu_seconds",
            "travel_time",
            "energy",
            "eq_precision",
            "ineq_precision",
        ):
            assert k in r, k
    assert "percent_faster" in m["time_energy"]
    assert len(m["passages"]["passage_errors"]) == 3
    assert set(m["rms"]) == {"state", "state+goal"}
    for entry in m["rms"].values():
        assert set(entry) == {"train", "test", "check", "test_perturbed", "check_perturbed"}
    assert set(m["circle"]) == {"ald", "state", "state+goal"}
    cl = m["closed_loop"]
    assert cl["n_pairs"] >= 1
    assert {"state", "state+goal"} <= set(cl["pairs"][0])
    for v in ("state", "state+goal"):
        assert m["speed"][v]["speedup_query_vs_ald"] > 1.0
    diverged = {
        f".closed_loop.pairs[{i}].{v}"
        for i, p in enumerate(cl["pairs"])
        for v in p
        if isinstance(p[v], dict) and p[v].get("diverged")
    }
    # with the capped solver no testing move has a converged ALD optimum: no cost ratio
    assert m["online"]["n_reference"] == 0
    no_reference = (
        ".online.planners",
        ".online.warm_start.cost_gap",
        ".online.warm_start.share_same_optimum",
    )
    # robustness: the true-plant ALD optima are capped too, so no cost ratio; the open loop
    # computes nothing per sample; a diverged step-wise move has no error
    rob = {
        f".robustness.rows[{i}].controllers.{c}"
        for i, r in enumerate(m["robustness"]["rows"])
        for c, s in r["controllers"].items()
        if s["n_diverged"]
    }
    rob |= {".robustness.plan_seconds"}

    def allowed(path: str) -> bool:
        if path.startswith(".robustness"):
            return (
                "cost_ratio" in path
                or ("open_loop.plan_seconds" in path)
                or any(path.startswith(r) for r in rob)
            )
        if path.startswith(no_reference):
            return "cost_ratio" in path or "warm_start" in path
        return any(path.startswith(d) for d in diverged)

    for path, value in leaves(m):
        if value is None:
            assert allowed(path), f"{path} is not finite"
        elif isinstance(value, float):
            assert math.isfinite(value), path
    # the anchors sit beside the paper's
    whats = [a["what"] for a in m["anchors"]]
    assert any("perturbed" in w for w in whats)
    assert m["anchors_paper"]["rms_train"] == 0.0154


def _split_arrays(
    run_dir: Path, inputs: tuple[str, ...]
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per-split inputs/outputs of converged trajectories, read straight from the Parquet files."""
    s = pq.read_table(run_dir / "dataset" / "samples.parquet").to_pandas()
    t = pq.read_table(run_dir / "dataset" / "trajectories.parquet").to_pandas()
    s = s.merge(t[["traj_id", "status", "xT", "yT"]], on="traj_id")
    s = s[s["status"] == "converged"]
    return {
        split: (g[list(inputs)].to_numpy(), g[["tau1", "tau2", "h"]].to_numpy())
        for split, g in s.groupby("split")
    }


def test_rms_recomputed_from_the_saved_model(run: tuple[Path, Config, EvaluateResult]) -> None:
    run_dir, cfg, _ = run
    m = json.loads((run_dir / "report" / "metrics.json").read_text())
    trained = json.loads((run_dir / "model" / "metrics.json").read_text())
    for variant, model_dir in (
        ("state", run_dir / "model"),
        ("state+goal", run_dir / "report" / "variant-goal" / "model"),
    ):
        planner = OnlinePlanner.load(model_dir)
        span = planner.output_bounds[1] - planner.output_bounds[0]
        data = _split_arrays(run_dir, planner.input_names)
        for split in ("train", "test", "check"):
            X, Y = data[split]
            err = (planner.predict(X, extrapolate="ignore") - Y) / span
            got = m["rms"][variant][split]
            assert got["n"] == X.shape[0]
            assert got["normalized"]["all"] == pytest.approx(np.sqrt(np.mean(err**2)), rel=1e-12)
            assert got["physical"]["h"] == pytest.approx(
                np.sqrt(np.mean((err[:, 2] * span[2]) ** 2)), rel=1e-12
            )
            if variant == "state":  # the train stage's own numbers
                assert got["normalized"]["all"] == pytest.approx(
                    trained[split]["normalized"]["all"], rel=1e-12
                )
        # Table IV: 5% of each input's range, uniform, the documented seed stream
        vi = 0 if variant == "state" else 1
        for si, split in enumerate(("test", "check")):
            X, Y = data[split]
            rng = np.random.default_rng(
                np.random.SeedSequence(cfg.evaluate.seed, spawn_key=(vi, si))
            )
            # each raw input's training range (the offset-frame planner's input_bounds are
            # those of its features)
            ispan = data["train"][0].max(axis=0) - data["train"][0].min(axis=0)
            Xp = X + cfg.evaluate.perturbation * ispan * rng.uniform(-1.0, 1.0, size=X.shape)
            err = (planner.predict(Xp, extrapolate="ignore") - Y) / span
            assert m["rms"][variant][f"{split}_perturbed"]["normalized"]["all"] == pytest.approx(
                np.sqrt(np.mean(err**2)), rel=1e-12
            )


def test_closed_loop_and_ald_numbers_match_the_artifacts(
    run: tuple[Path, Config, EvaluateResult],
) -> None:
    run_dir, cfg, _ = run
    m = json.loads((run_dir / "report" / "metrics.json").read_text())
    t = pq.read_table(run_dir / "dataset" / "trajectories.parquet").to_pandas()
    test = t[(t["split"] == "test") & (t["status"] == "converged")].sort_values("traj_id")
    pairs = m["closed_loop"]["pairs"]
    assert [p["traj_id"] for p in pairs] == test["traj_id"].tolist()
    for p, (_, row) in zip(pairs, test.iterrows(), strict=True):
        assert p["ald"]["cost"] == row["cost"]
        assert p["ald"]["travel_time"] == row["tf"]
    planner = OnlinePlanner.load(run_dir / "model")
    starts = test[["x0", "y0"]].to_numpy()
    goals = test[["xT", "yT"]].to_numpy()
    ro = closed_loop_batch(planner.predict, starts, goals, cfg)
    for p, r in zip(pairs, ro, strict=True):
        assert p["state"]["final_position_error"] == pytest.approx(
            r.final_position_error, rel=1e-12
        )
        assert p["state"]["cost"] == pytest.approx(r.cost, rel=1e-12)
        assert p["state"]["cost_ratio"] == pytest.approx(r.cost / p["ald"]["cost"], rel=1e-12)
    # Table II's row at N = problem.N is the paper case of Fig. 6-7
    row = next(r for r in m["table2"] if r["N"] == cfg.problem.N)
    assert row["cost"] == m["paper_case"]["cost"]
    assert m["time_energy"]["percent_faster"] == pytest.approx(
        100
        * (m["time_energy"]["energy_only"]["travel_time"] - row["travel_time"])
        / m["time_energy"]["energy_only"]["travel_time"]
    )
    assert m["time_energy"]["energy_only"]["periods"] == pytest.approx(
        [cfg.limits.T_max / cfg.problem.N] * cfg.problem.N
    )


def test_up_to_date_is_skipped(run: tuple[Path, Config, EvaluateResult]) -> None:
    run_dir, cfg, first = run
    again = run_evaluate(run_dir, cfg)
    assert again.skipped
    assert again.metrics["config_hash"] == first.metrics["config_hash"]


def test_cli_prints_tables_and_skips(run: tuple[Path, Config, EvaluateResult]) -> None:
    from cli.main import app

    run_dir, _, _ = run
    args = ["evaluate", "--run-dir", str(run_dir)]
    for item in EVALUATE_SET:
        args += ["--set", item]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    assert "up to date" in res.output
    for title in (
        "Paper anchors",
        "Table II",
        "RMS error per split",
        "closed loop",
        "Robustness",
        "Speed",
    ):
        assert title in res.output


def test_a_missing_upstream_names_the_command(tmp_path: Path) -> None:
    from cli.main import app

    with pytest.raises(ArtifactError, match=r"run `pkm generate` first"):
        run_evaluate(tmp_path, Config())
    res = CliRunner().invoke(app, ["evaluate", "--run-dir", str(tmp_path)])
    assert res.exit_code == 1
    assert "pkm generate" in res.output
    assert "Traceback" not in res.output


def test_a_mismatched_configuration_is_refused(run: tuple[Path, Config, EvaluateResult]) -> None:
    run_dir, cfg, _ = run
    with pytest.raises(ArtifactError, match=r"problem\.N: 15 -> 20.*pkm generate --force"):
        run_evaluate(run_dir, cfg.with_overrides(["problem.N=20"]))
    with pytest.raises(ArtifactError, match=r"train\.epochs: 3 -> 4.*`pkm train`"):
        run_evaluate(run_dir, cfg.with_overrides(["train.epochs=4"]))
    with pytest.raises(ArtifactError, match=r"train\.inputs: state -> state\+goal.*`pkm cluster`"):
        run_evaluate(run_dir, cfg.with_overrides(["train.inputs=state+goal"]))


def test_a_given_goal_model_is_used(
    run: tuple[Path, Config, EvaluateResult], tmp_path: Path
) -> None:
    import shutil

    run_dir, cfg, first = run
    copy = tmp_path / "run"
    for stage in ("dataset", "clusters", "model"):
        shutil.copytree(run_dir / stage, copy / stage)
    shutil.copytree(run_dir / "report" / "variant-goal" / "model", copy / "model-goal")
    result = run_evaluate(copy, cfg)
    assert "model-goal" in result.metrics["models"]["state+goal"]["source"]
    assert not (copy / "report" / "variant-goal").exists()
    assert "model-goal/params.npz" in read_manifest(copy / "report")["inputs"]
    # the same model, so the same numbers
    assert result.metrics["rms"]["state+goal"] == first.metrics["rms"]["state+goal"]
    # a given model of the wrong kind is refused
    shutil.rmtree(copy / "model-goal")
    shutil.copytree(run_dir / "model", copy / "model-goal")
    with pytest.raises(ArtifactError, match="state\\+goal variant needs"):
        run_evaluate(copy, cfg)


@pytest.mark.slow
def test_full_solver_report(run: tuple[Path, Config, EvaluateResult]) -> None:
    """The same run evaluated with the configuration's own solver settings (minutes)."""
    run_dir, _, _ = run
    cfg = Config().with_overrides(PIPELINE_SET)
    result = run_evaluate(run_dir, cfg, force=True)
    assert result.reasons == ("--force",)
    m = result.metrics
    assert m["paper_case"]["status"] == "converged"
    assert m["time_energy"]["percent_faster"] > 0.0


def test_online_section(run: tuple[Path, Config, EvaluateResult]) -> None:
    """The multi-stage planner's section: every model, the floor and the step-wise planners;
    its feasible share recounted from the saved planner, with an independent rollout."""
    import sys

    sys.path.insert(0, str(Path(__file__).parent))
    from test_online_planner import _check_plan

    from pkmpipe.online.planner import MultiStagePlanner
    from pkmpipe.online.training import load_moves

    run_dir, ev, result = run
    on = result.metrics["online"]
    names = [p["name"] for p in on["planners"]]
    assert names[0].startswith("planner (")
    assert {"rbf", "knn", "mlp", "nefumop", "ensemble"} <= set(names)
    assert any(n.startswith("crude k-NN") for n in names)
    assert sum(n.startswith("NeFuMOP step-wise") for n in names) == 2
    test = load_moves(run_dir, ev.machine).subset("test")
    planner = MultiStagePlanner.load(run_dir / "model", ev)
    lb = planner.learned(test.starts, test.goals)
    for i in np.flatnonzero(lb.feasible):
        _check_plan(planner.config, test.starts[i], test.goals[i], lb.h[i], lb.v[i])
    assert on["planners"][0]["feasible_share"] == pytest.approx(float(lb.feasible.mean()))
    w = on["warm_start"]
    assert w["n"] == test.n
    assert "Multi-stage online planning" in (run_dir / "report" / "report.md").read_text()


def test_online_planner_plan_from_the_model_folder(
    run: tuple[Path, Config, EvaluateResult],
) -> None:
    """``OnlinePlanner.load(DIR).plan(...)``: whole moves with the planner `pkm train` saved
    beside the step-wise model, whose ``predict`` is unchanged."""
    from pkmpipe.online.planner import MovePlan, PlanStatus

    run_dir, _, _ = run
    planner = OnlinePlanner.load(run_dir / "model")
    before = planner.predict(np.array([[-0.2, -1.2, 0.0, 0.0]]), extrapolate="ignore")
    plans = planner.plan([[-0.2, -1.2], [0.1, -1.0]], [[0.1, -1.4], [0.3, -1.2]], refine=True)
    assert len(plans) == 2
    assert all(isinstance(p, MovePlan) for p in plans)
    for p in plans:
        assert p.success or p.status in (PlanStatus.MAX_ITER, PlanStatus.INFEASIBLE)
        if p.success:
            assert p.worst_violation <= 1e-6
            assert p.final_position_error <= 1e-9
    np.testing.assert_array_equal(
        planner.predict(np.array([[-0.2, -1.2, 0.0, 0.0]]), extrapolate="ignore"), before
    )
    fresh = OnlinePlanner(
        planner.input_bounds, planner.output_bounds, planner.a, planner.b, p=planner.p, s=planner.s
    )
    with pytest.raises(ArtifactError, match="not loaded from a model folder"):
        fresh.plan([-0.2, -1.2], [0.1, -1.4])


def test_robustness_sweep_of_the_testing_moves(run: tuple[Path, Config, EvaluateResult]) -> None:
    run_dir, cfg, result = run
    r = result.metrics["robustness"]  # the fixture's build (a later test may rebuild the file)
    labels = [row["label"] for row in r["rows"]]
    assert labels == ["m_ee = 200 kg", "m_ee = 250 kg", "friction × 2"]  # EVALUATE_SET's
    assert (r["kp"], r["kd"]) == (cfg.execute.kp, cfg.execute.kd)
    n = r["n_moves"]
    assert n == len(
        [
            s
            for s in pq.read_table(run_dir / "dataset" / "trajectories.parquet").to_pylist()
            if s["split"] == "test" and s["status"] == "converged"
        ]
    )
    for row in r["rows"]:
        assert set(row["controllers"]) == {"replan", "open_loop", "stepwise"}
        replan = row["controllers"]["replan"]
        assert replan["n_moves"] == n
        assert replan["n_within"] == n  # the re-planning controller reaches every goal
    # the model's own mass: a perfect plant, executed exactly by both plan-based controllers
    perfect = r["rows"][0]["controllers"]
    for name in ("replan", "open_loop"):
        assert perfect[name]["final_position_error"]["max"] < 1e-9
    assert r["rows"][1]["controllers"]["open_loop"]["final_position_error"]["max"] > 1e-3
