"""The ``evaluate`` stage (SPEC §8–9): the paper's tables and figures, and online planning in
closed loop, written to ``DIR/report/``.

``run_evaluate(run_dir, config)`` reads ``DIR/dataset``, ``DIR/clusters`` and ``DIR/model`` and
writes ``DIR/report/``:

- ``report.md``: every table and figure, readable alone, the paper's figures beside ours;
- ``metrics.json``: every number of the report: the typed sections of
  :class:`~pkmpipe.evaluation.sections.EvaluationReport`, which ``report.md``
  (:mod:`pkmpipe.evaluation.markdown`) and ``pkm evaluate`` are rendered from;
- ``fig*.png``: the figures (labelled axes, units);
- ``manifest.json``: configuration, upstream hashes, outputs (written last).

Two planner variants are compared side by side: ``state`` (the paper's: inputs ``x, y, xd,
yd``) and ``state+goal`` (adds ``xT, yT``). ``DIR/model`` holds the one of ``train.inputs``.
**(choice)** The other one is taken from ``DIR/model-goal`` (``DIR/model-state``) if such a
folder holds a trained model with a manifest; otherwise the evaluate stage trains it itself,
with the same configuration apart from ``train.inputs``, in the run sub-directory
``DIR/report/variant-goal`` (``variant-state``): ``dataset`` there links to ``DIR/dataset``, and
``clusters/`` and ``model/`` are made by the ordinary ``cluster`` and ``train`` stages
(:func:`~pkmpipe.fuzzy.stages.run_cluster`, :func:`~pkmpipe.fuzzy.stages.run_train`), with
their own manifests, so they are rebuilt only when the data set or the parameters change
(``--force`` rebuilds the report, not an up-to-date variant).

Stage discipline: a missing or damaged upstream folder is an :class:`ArtifactError` naming the
command to run; so is a data set generated for another problem (``machine``, ``workspace``,
``limits``, ``cost``, ``problem``), clusters or a model made from another data set, or a model
trained with other ``cluster``/``train`` settings than the configuration's. The report is
skipped when its manifest matches the configuration and the upstream hashes, unless ``force``.

ALD solves of the paper's cases go through one :func:`~pkmpipe.ald.solve_batch` call: cases of
equal structure are solved together as one batch, identical problems once.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import shutil
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pkmpipe.artifacts import (
    MANIFEST,
    atomic_write_bytes,
    atomic_write_text,
    begin_stage,
    check_upstream,
    config_differences,
    damaged_outputs,
    is_up_to_date,
    json_ready,
    manifest_differences,
    read_manifest,
    read_output_json,
    read_output_table,
    sha256_file,
    stage_lock,
    upstream_ready,
    write_manifest,
)
from pkmpipe.config import Config
from pkmpipe.dataset.generate import check_same_problem
from pkmpipe.evaluation import metrics as mx
from pkmpipe.evaluation.markdown import render_markdown
from pkmpipe.evaluation.online import OnlineEvaluation
from pkmpipe.evaluation.sections import (
    Anchor,
    CaseGeometry,
    CircleCase,
    CircleGeometry,
    CirclePrediction,
    ClosedLoop,
    ClosedLoopPair,
    ClosedLoopSummary,
    Conditioning,
    ConditioningReference,
    DatasetSummary,
    EvaluationReport,
    MachineSummary,
    MassSensitivity,
    ModelSummary,
    OptimaSummary,
    Outcome,
    PairOptimum,
    PairRollout,
    PaperCase,
    PassagesCase,
    Perturbation,
    QuerySpeed,
    RmsSplit,
    Solve,
    Speed,
    Stats,
    Table2Row,
    TimeEnergy,
    TrainingHistory,
)
from pkmpipe.exceptions import ArtifactError, ConfigError, ConvergenceWarning
from pkmpipe.execution.robustness import RobustnessResult
from pkmpipe.formatting import unit_text
from pkmpipe.fuzzy.planner import OnlinePlanner
from pkmpipe.machine import names as qn
from pkmpipe.ocp.cases import ReferenceCases, reference_cases
from pkmpipe.ocp.problem import PlanningProblem, make_problem
from pkmpipe.records import Skipped
from pkmpipe.result import PlanResult
from pkmpipe.run_layout import (
    CLUSTER_CMD,
    CLUSTERS,
    DATASET,
    EVALUATE_CMD,
    GENERATE_CMD,
    METRICS_JSON,
    MODEL,
    PLANNER_FILES,
    REPORT,
    REPORT_MD,
    SAMPLES,
    TIMINGS,
    TRAIN_CMD,
    TRAJECTORIES,
)

__all__ = [
    "EVALUATE_CMD",
    "METRICS_JSON",
    "REPORT",
    "REPORT_MD",
    "EvaluateResult",
    "EvaluationReport",
    "run_evaluate",
]

MODEL_FILES = PLANNER_FILES

VARIANTS = ("state", "state+goal")
VARIANT_TAG = {"state": "state", "state+goal": "goal"}
#: The paper's planner, the one the anchors of SPEC §8 are compared with.
PAPER_VARIANT = "state"

#: ``progress(description, done, total)``: called as the stage advances.
ProgressCallback = Callable[[str, int, int], None]


@dataclass(frozen=True)
class EvaluateResult:
    """What ``DIR/report`` holds, and whether this call built it.

    Attributes
    ----------
    directory : Path
    skipped : bool
        True if the report was up to date and left alone.
    reasons : tuple of str
        Why it was (re)built (empty if skipped).
    report : EvaluationReport
        Every section of the report, as read back from ``metrics.json``.
    files : tuple of str
        The files written (or, if skipped, listed in the manifest).
    seconds : float
        Wall-clock of the stage (0 when skipped).
    """

    directory: Path
    skipped: bool
    reasons: tuple[str, ...]
    report: EvaluationReport
    files: tuple[str, ...]
    seconds: float
    manifest: Mapping[str, Any] = field(repr=False, default_factory=dict)

    @property
    def metrics(self) -> dict[str, Any]:
        """The content of ``metrics.json`` (NaN as ``None``)."""
        return json_ready(self.report.to_dict())


@dataclass(frozen=True)
class _Variant:
    """One trained planner variant and where it comes from."""

    inputs: str
    planner: OnlinePlanner
    directory: Path
    source: str
    manifest: Mapping[str, Any]
    run_dir: Path | None  # the run (sub-)directory holding its clusters, if any

    @property
    def label(self) -> str:
        return "NeFuMOP (state)" if self.inputs == "state" else "NeFuMOP (state+goal)"


class _Steps:
    """Announce the stage's steps to a progress callback."""

    def __init__(self, total: int, progress: ProgressCallback | None) -> None:
        self.total, self.done, self.progress = total, 0, progress

    def start(self, description: str) -> None:
        if self.progress is not None:
            self.progress(description, self.done, self.total)

    def finish(self, n: int = 1) -> None:
        self.done += n
        if self.progress is not None:
            self.progress("", self.done, self.total)


# --- the stage ---------------------------------------------------------------------------------


def run_evaluate(
    run_dir: Path | str,
    config: Config,
    force: bool = False,
    progress: ProgressCallback | None = None,
    wait: bool = False,
) -> EvaluateResult:
    """The ``pkm evaluate`` stage: build ``run_dir/report`` (see the module docstring).

    One writer at a time: another process writing ``run_dir/report`` is a
    :class:`~pkmpipe.exceptions.StageLockedError`, or is waited for with ``wait``.

    Raises
    ------
    ArtifactError
        An upstream folder is missing, damaged or stale, or was made for another problem; the
        message names the command to run.
    """
    upstream_ready(
        Path(run_dir), ((DATASET, GENERATE_CMD), (CLUSTERS, CLUSTER_CMD), (MODEL, TRAIN_CMD)), wait
    )
    with stage_lock(Path(run_dir) / REPORT, EVALUATE_CMD, wait=wait):
        return _evaluate(Path(run_dir), config, force, progress)


def _evaluate(
    run_dir: Path, config: Config, force: bool, progress: ProgressCallback | None
) -> EvaluateResult:
    """:func:`run_evaluate` under the stage's lock."""
    out = run_dir / REPORT
    manifests = _check_upstream(run_dir, config)
    other = next(v for v in VARIANTS if v != config.train.inputs)
    given = run_dir / f"{MODEL}-{VARIANT_TAG[other]}"
    inputs = _upstream_inputs(run_dir, manifests, given)
    stale_layout = False
    if not force and is_up_to_date(out, config.hash(), inputs):
        loaded = _load_result(out)
        if loaded is not None:
            return loaded
        stale_layout = True
    reasons = (
        [f"{METRICS_JSON} of another layout"]
        if stale_layout
        else _reasons(out, config, inputs, force)
    )

    start_clock = time.perf_counter()
    t2 = list(dict.fromkeys(config.evaluate.table2_N))
    steps = _Steps(10, progress)
    begin_stage(out)  # an interrupted rebuild never looks up to date

    steps.start("reading the data set and the models")
    main = _load_variant(
        config,
        config.train.inputs,
        run_dir / MODEL,
        manifests[MODEL],
        run_dir,
        f"{run_dir / MODEL} (`{TRAIN_CMD}`)",
    )
    steps.finish()
    steps.start(f"the {other} variant: " + ("loading" if _has_model(given) else "training"))
    second = _other_variant(run_dir, out, config, other, given)
    variants = {v.inputs: v for v in (main, second)}
    steps.finish()

    refs = reference_cases(config)
    machine = _machine_summary(config, refs)
    dataset = _dataset_summary(run_dir, manifests[DATASET])

    # --- ALD: the paper's cases in one batched call -------------------------------------------
    steps.start("ALD: planning the paper's cases")
    cases = _paper_cases(config, refs, t2)
    solved, n_warn = _solve_cases(cases, steps)
    steps.finish()
    figures: dict[str, tuple[Any, str]] = {}
    ald = _ald_sections(config, refs, t2, cases, solved, figures)
    conditioning = _conditioning(config, run_dir, manifests[DATASET], solved.get("paper"), figures)

    # --- learned planners ---------------------------------------------------------------------
    steps.start("NeFuMOP: RMS per split (Tables III-IV), memberships, training history")
    data = {v: _load_data(run_dir, config, v) for v in VARIANTS}
    learning = _learning(config, variants, data, figures)
    steps.finish()

    steps.start("NeFuMOP along the ALD circle (Fig. 13)")
    circle = _circle(config, refs, variants, solved.get("circle"), ald.circle, figures)
    steps.finish()

    steps.start("online planning in closed loop vs ALD (testing pairs)")
    pairs = _testing_pairs(run_dir, config, manifests[DATASET])
    closed_loop = _closed_loop(config, variants, pairs, figures)
    steps.finish()

    steps.start("timing: online query vs ALD solve")
    speed = _speed(config, refs, variants, solved.get("paper"), dataset, learning.models)
    steps.finish()

    steps.start("multi-stage online planner vs ALD on the testing pairs (SPEC §10)")
    online = _online(run_dir, config, variants, figures)
    steps.finish()

    steps.start("robustness: the testing moves executed on perturbed plants (SPEC §11)")
    robustness = _robustness(run_dir, config, variants, figures)
    steps.finish()

    steps.start("writing report.md, metrics.json and the figures")
    built = EvaluationReport(
        stage="evaluate",
        config_hash=config.hash(),
        N=config.problem.N,
        anchors_paper=dict(mx.PAPER),
        machine=machine,
        dataset=dataset,
        convergence_warnings=n_warn,
        table2=ald.table2,
        paper_case=ald.paper_case,
        time_energy=ald.time_energy,
        passages=ald.passages,
        mass_sensitivity=ald.mass_sensitivity,
        circle=circle,
        conditioning=conditioning,
        models=learning.models,
        rms=learning.rms,
        perturbation=learning.perturbation,
        closed_loop=closed_loop,
        speed=speed,
        online=online,
        robustness=robustness,
        anchors=_anchors(config, refs, ald, learning),
        figures={name: caption for name, (_, caption) in figures.items()},
        seconds=time.perf_counter() - start_clock,
    )
    ready = json_ready(built.to_dict())
    report = EvaluationReport.from_dict(ready)  # what metrics.json gives back, NaN and all
    files = _write(out, ready, report, figures)
    steps.finish()
    manifest = write_manifest(
        out,
        "evaluate",
        config,
        inputs,
        files,
        extra={
            "seconds": round(float(ready["seconds"]), 3),
            "convergence_warnings": n_warn,
            "variants": {v: variants[v].source for v in VARIANTS},
        },
        seed=config.evaluate.seed,
    )
    return EvaluateResult(
        out,
        False,
        tuple(reasons),
        report,
        tuple(files),
        time.perf_counter() - start_clock,
        manifest,
    )


# --- upstream ----------------------------------------------------------------------------------


def _check_upstream(run_dir: Path, config: Config) -> dict[str, dict[str, Any]]:
    """Upstream manifests, checked for damage, staleness and a matching configuration."""
    ds = check_upstream(run_dir, DATASET, GENERATE_CMD)
    cl = check_upstream(run_dir, CLUSTERS, CLUSTER_CMD)
    md = check_upstream(run_dir, MODEL, TRAIN_CMD)
    current = config.to_dict()
    check_same_problem(run_dir / DATASET, ds, config, EVALUATE_CMD)
    _check_made_from(run_dir / CLUSTERS, cl, {DATASET: ds}, CLUSTER_CMD)
    _check_made_from(run_dir / MODEL, md, {DATASET: ds, CLUSTERS: cl}, TRAIN_CMD)
    for name, man, sections, cmd in (
        (CLUSTERS, cl, ("cluster",), CLUSTER_CMD),
        (MODEL, md, ("cluster", "train"), TRAIN_CMD),
    ):
        old = man.get("config", {})
        d = config_differences(
            {s: old.get(s, {}) for s in sections}, {s: current[s] for s in sections}
        )
        if name == CLUSTERS and old.get("train", {}).get("inputs") != config.train.inputs:
            d.append(f"train.inputs: {old.get('train', {}).get('inputs')} -> {config.train.inputs}")
        # clusters made before train.goal_frame existed are in the absolute frame
        old_frame = old.get("train", {}).get("goal_frame", "absolute")
        if (
            name == CLUSTERS
            and config.train.inputs == "state+goal"
            and not d
            and (old_frame != config.train.goal_frame)
        ):
            d.append(f"train.goal_frame: {old_frame} -> {config.train.goal_frame}")
        if d:
            raise ArtifactError(
                f"{run_dir / name} was made with other settings ({'; '.join(d)}): run `{cmd}` "
                f"with this configuration, or pass its settings to `{EVALUATE_CMD}`"
            )
    return {DATASET: ds, CLUSTERS: cl, MODEL: md}


def _check_made_from(
    directory: Path,
    manifest: Mapping[str, Any],
    upstream: Mapping[str, Mapping[str, Any]],
    command: str,
) -> None:
    """Every ``stage/file`` input recorded in ``manifest`` must equal the upstream file's hash."""
    for key, value in manifest.get("inputs", {}).items():
        stage, _, name = str(key).partition("/")
        if stage not in upstream or not name:
            continue
        entry = upstream[stage].get("outputs", {}).get(name)
        if entry is None or entry.get("sha256") != value:
            raise ArtifactError(
                f"{directory} is stale (made from another {stage}/{name}): run `{command}`"
            )


def _upstream_inputs(
    run_dir: Path, manifests: Mapping[str, Mapping[str, Any]], given: Path
) -> dict[str, str]:
    inputs: dict[str, str] = {}
    for stage, man in manifests.items():
        for name, entry in sorted(man.get("outputs", {}).items()):
            inputs[f"{stage}/{name}"] = str(entry["sha256"])
    if _has_model(given):
        for name in MODEL_FILES:
            inputs[f"{given.name}/{name}"] = sha256_file(given / name)
    else:
        inputs["variant"] = "trained by the evaluate stage from the data set"
    return inputs


def _reasons(out: Path, config: Config, inputs: Mapping[str, str], force: bool) -> list[str]:
    if force:
        return ["--force"]
    if not (out / MANIFEST).is_file():
        return ["first build"]
    try:
        manifest = read_manifest(out)
    except ArtifactError as e:
        return [str(e)]
    found = manifest_differences(manifest, config, inputs)
    found += [f"{n} missing or changed" for n in damaged_outputs(out, manifest)]
    return found or ["rebuild"]


def _load_result(out: Path) -> EvaluateResult | None:
    """The up-to-date report as stored; None if its ``metrics.json`` has another layout (made
    by another version of pkmpipe)."""
    manifest = read_manifest(out)
    metrics = read_output_json(out, manifest, METRICS_JSON, EVALUATE_CMD)
    try:
        report = EvaluationReport.from_dict(metrics)
    except (KeyError, TypeError, ValueError, AttributeError):
        return None
    return EvaluateResult(out, True, (), report, tuple(manifest.get("outputs", {})), 0.0, manifest)


def _has_model(directory: Path) -> bool:
    return (directory / MANIFEST).is_file() and all((directory / n).is_file() for n in MODEL_FILES)


def _load_variant(
    config: Config,
    inputs: str,
    directory: Path,
    manifest: Mapping[str, Any],
    run_dir: Path | None,
    source: str,
) -> _Variant:
    from pkmpipe.fuzzy.stages import input_names

    planner = OnlinePlanner.load(directory)
    expected = input_names(_variant_config(config, inputs))
    if tuple(planner.input_names) != expected:
        raise ArtifactError(
            f"{directory} holds a planner with inputs {', '.join(planner.input_names)}; the "
            f"{inputs} variant needs {', '.join(expected)}"
        )
    return _Variant(inputs, planner, directory, source, manifest, run_dir)


def _other_variant(run_dir: Path, out: Path, config: Config, inputs: str, given: Path) -> _Variant:
    """The variant not in ``DIR/model``: from ``given`` if it holds a model, else trained here."""
    if _has_model(given):
        manifest = check_upstream(run_dir, given.name, f"{TRAIN_CMD} (train.inputs = {inputs})")
        ds = read_manifest(run_dir / DATASET)
        _check_made_from(given, manifest, {DATASET: ds}, f"{TRAIN_CMD} (train.inputs = {inputs})")
        return _load_variant(config, inputs, given, manifest, None, f"{given} (given)")
    from pkmpipe.fuzzy.stages import run_cluster, run_train

    sub = out / f"variant-{VARIANT_TAG[inputs]}"
    _link_dataset(sub, run_dir / DATASET)
    cfg = _variant_config(config, inputs)
    run_cluster(sub, cfg)
    result = run_train(sub, cfg)
    return _Variant(
        inputs,
        result.planner,
        result.directory,
        f"{result.directory} (trained by `{EVALUATE_CMD}`: train.inputs = {inputs})",
        result.manifest,
        sub,
    )


def _variant_config(config: Config, inputs: str) -> Config:
    return config.replace(train=dataclasses.replace(config.train, inputs=inputs))


def _link_dataset(sub: Path, dataset: Path) -> None:
    """``sub/dataset`` → ``dataset`` (a relative symlink; a copy where links are not allowed)."""
    sub.mkdir(parents=True, exist_ok=True)
    link = sub / DATASET
    target = os.path.relpath(dataset.resolve(), sub.resolve())
    if link.is_symlink():
        if str(link.readlink()) == target:
            return
        link.unlink()
    elif link.is_dir():
        if not damaged_outputs(link, read_manifest(link)) and (
            sha256_file(link / MANIFEST) == sha256_file(dataset / MANIFEST)
        ):
            return
        shutil.rmtree(link)
    try:
        link.symlink_to(target, target_is_directory=True)
    except OSError:
        link.mkdir()
        for name in (*read_manifest(dataset).get("outputs", {}), MANIFEST):
            shutil.copy2(dataset / name, link / name)


def _load_data(run_dir: Path, config: Config, inputs: str) -> Any:
    from pkmpipe.fuzzy.stages import load_training_data

    return load_training_data(run_dir, _variant_config(config, inputs))


def _dataset_summary(run_dir: Path, manifest: Mapping[str, Any]) -> DatasetSummary:
    d = run_dir / DATASET
    t = read_output_table(d, manifest, TRAJECTORIES, GENERATE_CMD, ["split", "status"]).to_pydict()
    status: dict[str, int] = {}
    for s in t["status"]:
        status[s] = status.get(s, 0) + 1
    splits = {s: int(sum(1 for x in t["split"] if x == s)) for s in ("train", "test", "check")}
    solve = math.nan
    if TIMINGS in manifest.get("outputs", {}):
        timings = read_output_table(d, manifest, TIMINGS, GENERATE_CMD, ["solve_seconds"])
        secs = np.asarray(timings.column("solve_seconds").to_numpy(), float)
        solve = Stats.of(secs).median
    return DatasetSummary(len(t["status"]), status, splits, solve)


# --- ALD cases -----------------------------------------------------------------------------------


def _with_N(config: Config, N: int) -> Config:
    return (
        config
        if N == config.problem.N
        else config.replace(problem=dataclasses.replace(config.problem, N=int(N)))
    )


def _mass_pair(config: Config, refs: ReferenceCases) -> tuple[float, float]:
    """The configured EE mass ``machine.m_ee`` (kg) and the one set beside it (NaN: none)."""
    m = float(getattr(config.machine, "m_ee", math.nan))
    return m, refs.mass_beside(m)


def _machine_summary(config: Config, refs: ReferenceCases) -> MachineSummary:
    """What the report's tables are laid out by: the machine's names and units, the cases."""
    m = config.machine
    circle = (
        None
        if refs.circle is None
        else CircleGeometry(tuple(float(c) for c in refs.circle[0]), float(refs.circle[1]))
    )
    cases = CaseGeometry(
        tuple(refs.start),
        tuple(refs.goal),
        tuple(tuple(p) for p in refs.passages),
        circle,
        refs.source,
    )
    return MachineSummary(
        m.kind,
        tuple(m.task_names),
        tuple(m.task_units),
        tuple(m.actuator_names),
        tuple(m.actuator_units),
        tuple(qn.model_outputs(m)),
        qn.units(m),
        cases,
    )


def _paper_cases(
    config: Config, refs: ReferenceCases, table2_N: Sequence[int]
) -> dict[str, PlanningProblem | str]:
    """The ALD problems of the report; a case the configuration does not admit gives its reason."""
    cases: dict[str, PlanningProblem | str] = {}
    start, goal = refs.start, refs.goal

    def add(name: str, build: Callable[[], PlanningProblem]) -> None:
        try:
            cases[name] = build()
        except ConfigError as e:
            cases[name] = str(e)

    add("paper", lambda: make_problem(config, start, goal))
    for N in table2_N:
        add(f"table2_N{N}", functools.partial(make_problem, _with_N(config, N), start, goal))
    add("energy_only", lambda: make_problem(config, start, goal, energy_only=True))
    kind = config.machine.kind
    if refs.passages:
        add("passages", lambda: make_problem(config, start, goal, refs.passages))
    else:
        cases["passages"] = f"no passage case for machine.kind = {kind}"
    _, m2 = _mass_pair(config, refs)
    if hasattr(config.machine, "m_ee"):
        heavy = config.replace(machine=dataclasses.replace(config.machine, m_ee=m2))  # type: ignore[type-var]
        add("mass", lambda: make_problem(heavy, start, goal))
    else:
        cases["mass"] = f"machine.kind = {kind} has no EE mass machine.m_ee"

    def circle() -> PlanningProblem:
        pts, idx = refs.circle_points(config.problem.N)
        return make_problem(config, refs.circle_start, refs.circle_start, pts, idx)

    if refs.circle is not None:
        add("circle", circle)
    else:
        cases["circle"] = f"no well-conditioned circle in the box of machine.kind = {kind}"
    return cases


def _solve_cases(
    cases: Mapping[str, PlanningProblem | str], steps: _Steps
) -> tuple[dict[str, tuple[PlanResult, float]], int]:
    """Solve every case, identical problems once, problems of equal structure in one batch.

    Returns ``{case: (result, wall_seconds)}`` and the number of convergence warnings; the
    wall time of a case is that of its batch divided by the batch's size.
    """
    from pkmpipe.ald import solve_batch

    groups: dict[object, dict[PlanningProblem, list[str]]] = {}
    for name, p in cases.items():
        if isinstance(p, PlanningProblem):
            groups.setdefault(p.structure, {}).setdefault(p, []).append(name)
    solved: dict[str, tuple[PlanResult, float]] = {}
    n_warn = 0
    for group in groups.values():
        problems = list(group)
        names = ", ".join(n for ns in group.values() for n in ns)
        steps.start(f"ALD: {names} ({len(solved)}/{len(cases)} cases done)")
        t0 = time.perf_counter()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", ConvergenceWarning)
            results = solve_batch(problems)
        wall = (time.perf_counter() - t0) / len(problems)
        for w in caught:
            if issubclass(w.category, ConvergenceWarning):
                n_warn += 1
            else:  # not ours to swallow
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
        for p, r in zip(problems, results, strict=True):
            for name in group[p]:
                solved[name] = (r, wall)
    return solved, n_warn


@dataclass(frozen=True)
class _AldSections:
    """The report's ALD cases (the circle without the learned planners' predictions)."""

    table2: tuple[Table2Row, ...]
    paper_case: PaperCase
    time_energy: TimeEnergy
    passages: PassagesCase
    mass_sensitivity: MassSensitivity
    circle: CircleCase


def _ald_sections(
    config: Config,
    refs: ReferenceCases,
    table2_N: Sequence[int],
    cases: Mapping[str, PlanningProblem | str],
    solved: Mapping[str, tuple[PlanResult, float]],
    figures: dict[str, tuple[Any, str]],
) -> _AldSections:
    from pkmpipe.evaluation.figures import (
        plot_mass_sensitivity,
        plot_passages,
        plot_path,
        plot_plan,
        plot_time_energy,
    )

    exact = config.limits.tol_pass == 0.0

    def pm(name: str) -> Outcome:
        if name not in solved:
            return Skipped(str(cases[name]))
        r, wall = solved[name]
        return Solve.of(r, wall, exact_passages=exact and name in ("passages", "circle"))

    table2 = tuple(Table2Row(int(N), pm(f"table2_N{N}")) for N in table2_N)
    paper_case = PaperCase(tuple(refs.start), tuple(refs.goal), pm("paper"))
    if "paper" in solved:
        paper = solved["paper"][0]
        figures["fig06_07_paper_case.png"] = (
            plot_plan(paper, config, f"Fig. 6-7 analogue: {refs.name}, N = {config.problem.N}"),
            f"Fig. 6-7 analogue: the {refs.name} (ALD optimum vs its initial guess): x(t), y(t), "
            "sampling periods, forces against their limits, cumulative electric energy.",
        )
        figures.update(_spatial_figures(paper, config, refs.name))
        runs = [
            (f"N = {N}", solved[f"table2_N{N}"][0]) for N in table2_N if f"table2_N{N}" in solved
        ]
        figures["fig06_paths_table2.png"] = (
            plot_path(runs or [("ALD", paper)], config, "Table II runs: EE paths"),
            f"EE paths of the Table II runs (the {refs.name} planned with each N).",
        )

    faster = energy_change = None
    if "paper" in solved and "energy_only" in solved:
        a, b = solved["paper"][0], solved["energy_only"][0]
        faster = mx.percent_faster(a.travel_time, b.travel_time)
        energy_change = (
            100.0 * (a.cost_energy - b.cost_energy) / b.cost_energy if b.cost_energy else math.nan
        )
        figures["fig08_time_energy.png"] = (
            plot_time_energy(a, b, config, mx.PAPER["time_energy_percent_faster"]),
            "Fig. 8 analogue: time-energy optimum vs energy-only (w_t = 0, periods frozen at "
            "T_max / N): periods, positions, forces, travel times.",
        )
    time_energy = TimeEnergy(
        pm("paper"),
        pm("energy_only"),
        mx.PAPER["time_energy_percent_faster"],
        mx.PAPER["time_energy_percent_faster_ipopt"],
        faster,
        energy_change,
    )

    passages = PassagesCase(
        tuple(tuple(p) for p in refs.passages),
        config.limits.tol_pass,
        mx.PAPER["passage_precision"],
        pm("passages"),
    )
    if "passages" in solved:
        r = solved["passages"][0]
        prob = cases["passages"]
        assert isinstance(prob, PlanningProblem)  # solved implies a problem
        passages = dataclasses.replace(
            passages,
            passage_indices=tuple(int(k) for k in prob.passage_indices),
            passage_errors=tuple(r.passage_errors.tolist()),
            max_passage_error=float(r.passage_errors.max()) if r.passage_errors.size else 0.0,
        )
        figures["fig09_passages.png"] = (
            plot_passages(r, refs.passages, config, mx.PAPER["passage_precision"]),
            f"Fig. 9 analogue: the {refs.name} through "
            f"{ {1: 'one', 2: 'two', 3: 'three'}.get(len(refs.passages), len(refs.passages)) } "
            "imposed passages: path, forces, "
            "precision achieved at each passage vs tol_pass and the paper's 7e-4.",
        )

    m1, m2 = _mass_pair(config, refs)
    time_change = mass_energy_change = None
    if "paper" in solved and "mass" in solved:
        a, b = solved["paper"][0], solved["mass"][0]
        time_change = 100.0 * (b.travel_time - a.travel_time) / a.travel_time
        mass_energy_change = (
            100.0 * (b.cost_energy - a.cost_energy) / a.cost_energy if a.cost_energy else math.nan
        )
        figures["fig10_mass.png"] = (
            plot_mass_sensitivity([(f"m_ee = {m1:g} kg", a), (f"m_ee = {m2:g} kg", b)], config),
            f"Fig. 10 analogue: the {refs.name} with m_ee = {m1:g} kg and {m2:g} kg.",
        )
    mass = MassSensitivity((m1, m2), pm("paper"), pm("mass"), time_change, mass_energy_change)
    circle = CircleCase(pm("circle"))
    if "circle" in solved:
        r = solved["circle"][0]
        circle = CircleCase(
            circle.ald, float(r.passage_errors.max()) if r.passage_errors.size else 0.0
        )
    return _AldSections(table2, paper_case, time_energy, passages, mass, circle)


def _spatial_figures(r: PlanResult, config: Config, name: str) -> dict[str, tuple[Any, str]]:
    """The reference move of a machine with more than two task coordinates, where the planar
    Fig. 6-7 panels show only the first two: the platform's path in 3-D (a machine that draws
    itself: :meth:`~pkmpipe.machine.stewart.Stewart.platform_joints`), every actuator's force
    against its limits, and the sampling periods."""
    from pkmpipe.evaluation.figures import plot_leg_forces, plot_periods, plot_stewart_path
    from pkmpipe.machine.stewart import Stewart

    machine, lim = config.machine, config.limits
    if machine.n_dof <= 2:
        return {}
    tr = r.trajectory
    t = np.concatenate([[0.0], np.cumsum(tr.h)])
    out: dict[str, tuple[Any, str]] = {}
    if isinstance(machine, Stewart):
        out["fig06_path_3d.png"] = (
            plot_stewart_path(machine, t, tr.X, title=f"{name}: the platform in 3-D"),
            f"The {name}'s ALD optimum in 3-D: base, legs and platform at four samples, the "
            "platform centre's path with the platform's x axis and normal, the Euler angles.",
        )
    out["fig06_forces.png"] = (
        plot_leg_forces(
            t, tr.tau_start, lim.tau_min, lim.tau_max, tr.tau_end, title=f"{name}: actuator forces"
        ),
        f"The {name}'s actuator forces at both ends of every period against their limits.",
    )
    out["fig06_periods.png"] = (
        plot_periods(tr.h, lim.h_min, lim.h_max, title=f"{name}: sampling periods"),
        f"The {name}'s sampling periods against their bounds h_min, h_max.",
    )
    return out


# --- conditioning ----------------------------------------------------------------------------

#: Relative tolerance under which the conditioning limit counts as active at a sample.
KAPPA_ACTIVE_TOL = 1e-5
#: Data-set paths drawn on the kappa map, beside the reference move.
KAPPA_MAP_PATHS = 8


def _conditioning(
    config: Config,
    run_dir: Path,
    manifest: Mapping[str, Any],
    paper: tuple[PlanResult, float] | None,
    figures: dict[str, tuple[Any, str]],
) -> Conditioning:
    """How the conditioning limit shapes the moves: the share of the box it excludes, the share
    of the data set's moves on which it is active (some sample at ``kappa_max``), the share of
    their straight lines it cuts, and the reference move's straight line against ALD's path."""
    from pkmpipe.machine.workspace import admissible, box_grid, straight_paths

    machine, lim, ws = config.machine, config.limits, config.workspace
    planar = machine.n_dof == 2
    d = machine.n_dof
    directory = run_dir / DATASET
    t = read_output_table(directory, manifest, TRAJECTORIES, GENERATE_CMD).to_pydict()
    task = list(machine.task_names)
    s = read_output_table(
        directory, manifest, SAMPLES, GENERATE_CMD, ["traj_id", "k", "kappa", *task]
    ).to_pydict()
    converged = {
        tid for tid, st in zip(t["traj_id"], t["status"], strict=True) if st == "converged"
    }
    sid, sk = np.asarray(s["traj_id"]), np.asarray(s["k"])
    kappa = np.asarray(s["kappa"], dtype=float)
    hit = (sk >= 1) & (kappa >= lim.kappa_max * (1.0 - KAPPA_ACTIVE_TOL))
    active_ids = sorted({int(i) for i in sid[hit]} & converged)
    out = Conditioning(
        kappa_max=lim.kappa_max,
        n_converged=len(converged),
        n_active=len(active_ids),
        active_share=len(active_ids) / len(converged) if converged else math.nan,
        kappa_max_seen=float(np.nanmax(kappa[np.isin(sid, list(converged))]))
        if converged
        else math.nan,
        rule=f"active: some sample k >= 1 with kappa >= kappa_max (1 - {KAPPA_ACTIVE_TOL:g})",
    )
    if planar:
        P = box_grid(ws.lower, ws.upper, 201)
        pairs = np.column_stack([np.asarray(t[c], float) for c in qn.pair_columns(machine)])
        ok = np.asarray([tid in converged for tid in t["traj_id"]])
        cut = ~admissible(machine, straight_paths(pairs), lim.kappa_max).all(-1)
        out = dataclasses.replace(
            out,
            box_share_excluded=float(1.0 - admissible(machine, P, lim.kappa_max).mean()),
            straight_line_cut_share=float(cut.mean()) if cut.size else math.nan,
            straight_line_cut_converged=int(np.sum(cut & ok)),
            straight_line_cut_n=int(cut.sum()),
        )
    if paper is not None:
        r = paper[0]
        line = straight_paths(np.concatenate([r.trajectory.X[0], r.trajectory.X[-1]])[None])[0]
        with np.errstate(all="ignore"):
            k_line = np.asarray(machine.condition_number(line), dtype=float)
            s_line = np.asarray(machine.inverse_condition_number(line), dtype=float)
        out = dataclasses.replace(
            out,
            reference=ConditioningReference(
                status=r.status.value,
                straight_line_max_kappa=float(np.max(np.where(s_line > 0, k_line, np.inf))),
                initial_max_kappa=float(np.max(r.initial.kappa[1:-1])),
                optimum_max_kappa=float(np.max(r.trajectory.kappa[1:-1])),
                optimum_conditioning_violation=float(r.violations.get("conditioning", math.nan)),
                active=int(r.active.get("conditioning", 0)),
            ),
        )
    if not planar:
        return out
    from pkmpipe.evaluation.figures import plot_kappa_map

    paths: list[tuple[str, np.ndarray]] = []
    if paper is not None:
        r = paper[0]
        paths += [
            ("reference move: initial guess (straight line)", r.initial.X),
            ("reference move: ALD optimum", r.trajectory.X),
        ]
    xy = np.column_stack([np.asarray(s[c], dtype=float) for c in task])
    goal_cols = list(qn.goal_names(machine))
    goals = {tid: [t[c][i] for c in goal_cols] for i, tid in enumerate(t["traj_id"])}
    for j, tid in enumerate(active_ids[:KAPPA_MAP_PATHS]):
        rows = np.flatnonzero(sid == tid)
        rows = rows[np.argsort(sk[rows])]
        paths.append(
            (
                f"data set, conditioning active (traj {tid})" if j == 0 else "_nolegend_",
                np.vstack([xy[rows], [goals[tid][:d]]]),
            )
        )
    figures["fig17_kappa_map.png"] = (
        plot_kappa_map(machine, ws, lim.kappa_max, paths),
        f"Condition number over the workspace box with the kappa_max = {lim.kappa_max:g} "
        "contour: the reference move's straight-line initial guess and ALD's optimum, and "
        f"data-set paths on which the conditioning constraint is active ({len(active_ids)} of "
        f"{len(converged)} converged moves).",
    )
    return out


# --- learned planners ----------------------------------------------------------------------------


def _measured(planner: OnlinePlanner) -> Callable[[np.ndarray], np.ndarray]:
    """``planner.predict`` without extrapolation warnings: the evaluation queries states off
    the training box on purpose (perturbed inputs, closed loop) and measures the outcome."""
    return functools.partial(planner.predict, extrapolate="ignore")


def _history(variant: _Variant) -> tuple[np.ndarray, int, int, float]:
    """Per-epoch history (n, 3), best epoch, epochs run and training seconds of a variant."""
    meta = variant.planner.metadata
    try:
        doc = read_output_json(variant.directory, variant.manifest, "history.json", TRAIN_CMD)
        rows = np.asarray(
            [[math.nan if v is None else float(v) for v in r[1:4]] for r in doc["rows"]],
            dtype=float,
        ).reshape(-1, 3)
        best, n = int(doc["best_epoch"]), int(doc["n_epochs"])
    except (ArtifactError, ValueError, KeyError, TypeError):
        rows = np.asarray(
            [[math.nan if v is None else float(v) for v in r] for r in meta.get("history", [])],
            dtype=float,
        ).reshape(-1, 3)
        best, n = int(meta.get("best_epoch", 0)), int(meta.get("n_epochs", rows.shape[0]))
    seconds = variant.manifest.get("extra", {}).get("seconds", meta.get("seconds", math.nan))
    return rows, best, n, float(seconds)


@dataclass(frozen=True)
class _Learning:
    """The trained planner variants, their RMS errors per split, the perturbation of Table IV."""

    models: dict[str, ModelSummary]
    rms: dict[str, dict[str, RmsSplit]]
    perturbation: Perturbation


def _learning(
    config: Config,
    variants: Mapping[str, _Variant],
    data: Mapping[str, Any],
    figures: dict[str, tuple[Any, str]],
) -> _Learning:
    from pkmpipe.evaluation.figures import plot_memberships, plot_training_history
    from pkmpipe.fuzzy.stages import load_clusters

    ev = config.evaluate
    models: dict[str, ModelSummary] = {}
    rms: dict[str, dict[str, RmsSplit]] = {}
    histories = []
    for vi, name in enumerate(VARIANTS):
        v = variants[name]
        p = v.planner
        hist, best, n_ep, secs = _history(v)
        d = data[name]
        models[name] = ModelSummary(
            source=v.source,
            inputs=tuple(p.input_names),
            features=tuple(p.feature_names),
            consequent=p.consequent,
            n_rules=p.n_rules,
            n_epochs=n_ep,
            best_epoch=best,
            training_seconds=secs,
            training_rows=d.train.n,
            history=TrainingHistory(tuple(hist[:, 0].tolist()), tuple(hist[:, 1].tolist())),
        )
        entry: dict[str, RmsSplit] = {}
        # 5% of the training range of each raw input (p.input_bounds are the premise features')
        raw_bounds = np.stack([d.train.X.min(axis=0), d.train.X.max(axis=0)])
        for split in ("train", "test", "check"):
            part = d.splits[split]
            entry[split] = RmsSplit.of(
                _measured(p), part.X, part.Y, p.output_bounds, p.output_names
            )
        for si, split in enumerate(("test", "check")):
            part = d.splits[split]
            Xp = mx.perturbed_inputs(part.X, raw_bounds, ev.perturbation, ev.seed, (vi, si))
            entry[f"{split}_perturbed"] = RmsSplit.of(
                _measured(p), Xp, part.Y, p.output_bounds, p.output_names
            )
        rms[name] = entry
        histories.append((name, hist, best))
        initial = None
        if v.run_dir is not None:
            try:
                cl = load_clusters(v.run_dir)
                k = p.n_features
                initial = (
                    cl.centers[:, :k],
                    math.sqrt(2.0) * np.broadcast_to(cl.sigmas[:k], cl.centers[:, :k].shape),
                )
            except ArtifactError:
                initial = None
        tag = VARIANT_TAG[name]
        figures[f"fig11_memberships_{tag}.png"] = (
            plot_memberships(
                p.input_bounds,
                p.a,
                p.b,
                p.feature_names,
                [qn.units(config.machine).get(n, "") for n in p.feature_names],
                initial,
                f"Fig. 11 analogue: memberships after training, {v.label}",
            ),
            f"Fig. 11 analogue: Gaussian membership functions of the {p.n_rules} rules of "
            f"{v.label} after training, per input (physical units).",
        )
    perturbation = Perturbation(
        ev.perturbation,
        ev.seed,
        "x + fraction * (max - min) * u, u ~ U[-1, 1] per entry (training-split range); "
        "targets unchanged; one stream SeedSequence(seed, spawn_key=(variant, split))",
    )
    figures["fig12_training.png"] = (
        plot_training_history(
            histories,
            [
                ("paper: training RMS 0.0154", mx.PAPER["rms_train"]),
                ("paper: testing RMS 0.0019", mx.PAPER["rms_test"]),
            ],
        ),
        "Fig. 12 analogue: training and checking RMS per epoch (normalized units), both "
        "variants; the kept epoch (lowest checking RMS) dotted.",
    )
    return _Learning(models, rms, perturbation)


def _circle(
    config: Config,
    refs: ReferenceCases,
    variants: Mapping[str, _Variant],
    solved: tuple[PlanResult, float] | None,
    ald: CircleCase,
    figures: dict[str, tuple[Any, str]],
) -> CircleCase:
    """The ALD circle with each variant's predictions along its states (paper Fig. 13)."""
    if solved is None:
        return ald
    from pkmpipe.evaluation.figures import plot_circle

    r = solved[0]
    tr = r.trajectory
    N = tr.h.size
    preds = []
    predictions: dict[str, CirclePrediction] = {}
    for name in VARIANTS:
        p = variants[name].planner
        X = np.column_stack([tr.X[:N], tr.Xd[:N]])
        if name == "state+goal":
            X = np.column_stack([X, np.tile(np.asarray(refs.circle_start), (N, 1))])
        pred = _measured(p)(X)
        predictions[name] = CirclePrediction.of(r, pred, config)
        preds.append((variants[name].label, pred))
    figures["fig13_circle.png"] = (
        plot_circle(r, preds, config),
        "Fig. 13 analogue: the circle planned by ALD, and NeFuMOP's forces and periods "
        "predicted along the same states (both variants).",
    )
    return dataclasses.replace(ald, predictions=predictions)


# --- closed loop -------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Pairs:
    """The ALD optima of the testing pairs (converged), from the data set."""

    traj_id: np.ndarray  # (n,)
    starts: np.ndarray  # (n, d)
    goals: np.ndarray  # (n, d)
    cost: np.ndarray
    travel_time: np.ndarray
    max_violation: np.ndarray
    paths: list[np.ndarray]  # (N+1, d) each
    n_excluded: int


def _testing_pairs(run_dir: Path, config: Config, manifest: Mapping[str, Any]) -> _Pairs:
    machine = config.machine
    task, d = list(machine.task_names), machine.n_dof
    start_cols, goal_cols = list(qn.start_names(machine)), list(qn.goal_names(machine))
    directory = run_dir / DATASET
    t = read_output_table(directory, manifest, TRAJECTORIES, GENERATE_CMD).to_pydict()
    s = read_output_table(
        directory, manifest, SAMPLES, GENERATE_CMD, ["traj_id", "k", *task]
    ).to_pydict()
    test = [i for i, sp in enumerate(t["split"]) if sp == "test"]
    keep = [i for i in test if t["status"][i] == "converged"]
    sid = np.asarray(s["traj_id"])
    sk = np.asarray(s["k"])
    sxy = np.column_stack([np.asarray(s[c], float) for c in task])
    paths = []
    for i in keep:
        rows = np.flatnonzero(sid == t["traj_id"][i])
        rows = rows[np.argsort(sk[rows])]
        paths.append(np.vstack([sxy[rows], [[t[c][i] for c in goal_cols]]]))

    def col(name: str) -> np.ndarray:
        return np.asarray([t[name][i] for i in keep], dtype=float)

    return _Pairs(
        traj_id=np.asarray([t["traj_id"][i] for i in keep], dtype=int),
        starts=np.column_stack([col(c) for c in start_cols]).reshape(-1, d),
        goals=np.column_stack([col(c) for c in goal_cols]).reshape(-1, d),
        cost=col("cost"),
        travel_time=col("tf"),
        max_violation=col("max_violation"),
        paths=paths,
        n_excluded=len(test) - len(keep),
    )


def _closed_loop(
    config: Config,
    variants: Mapping[str, _Variant],
    pairs: _Pairs,
    figures: dict[str, tuple[Any, str]],
) -> ClosedLoop:
    """The paper's step-wise planners in closed loop on the testing pairs, against ALD."""
    from pkmpipe.evaluation.figures import plot_closed_loop
    from pkmpipe.evaluation.rollout import closed_loop_batch

    n = pairs.traj_id.size
    rollouts: list[dict[str, PairRollout]] = [{} for _ in range(n)]
    summary: dict[str, ClosedLoopSummary] = {}
    plotted = []
    for name in VARIANTS:
        ro = (
            closed_loop_batch(
                _measured(variants[name].planner), pairs.starts, pairs.goals, config, inputs=name
            )
            if n
            else []
        )
        err = np.asarray([r.final_position_error for r in ro], dtype=float)
        ratio = np.asarray([r.cost / pairs.cost[i] for i, r in enumerate(ro)], dtype=float)
        for i, r in enumerate(ro):
            rollouts[i][name] = PairRollout(
                diverged=r.diverged,
                final_position_error=r.final_position_error,
                final_speed=r.final_speed,
                travel_time=r.travel_time,
                cost=r.cost,
                cost_energy=r.cost_energy,
                cost_kinetic=r.cost_kinetic,
                cost_time=r.cost_time,
                max_violation=r.max_violation,
                violations=dict(r.violations),
                h_clipped=r.h_clipped,
                cost_ratio=float(ratio[i]),
            )
        summary[name] = ClosedLoopSummary(
            n_diverged=int(sum(r.diverged for r in ro)),
            n_within_tol_pass=int(np.sum(err <= config.limits.tol_pass)),
            n_within_1cm=int(np.sum(err <= 0.01)),
            final_position_error=Stats.of(err),
            final_speed=Stats.of([r.final_speed for r in ro]),
            travel_time=Stats.of([r.travel_time for r in ro]),
            cost=Stats.of([r.cost for r in ro]),
            cost_ratio=Stats.of(ratio),
            max_violation=Stats.of([r.max_violation for r in ro]),
            h_clipped=int(sum(r.h_clipped for r in ro)),
        )
        plotted.append((variants[name].label, [r.trajectory.X for r in ro], err.tolist()))
    if n:
        figures["fig14_closed_loop.png"] = (
            plot_closed_loop(pairs.paths, plotted, config, labels=[str(i) for i in pairs.traj_id]),
            "Online planning in closed loop on the testing pairs: paths against the ALD optimum "
            "and the final position error, both variants.",
        )
    return ClosedLoop(
        n_pairs=n,
        n_excluded_not_converged=pairs.n_excluded,
        N=config.problem.N,
        rule="tau, h from the planner at the current state (+ goal); v = forward dynamics of "
        "tau at that state, held over h (decoupling law, exact step); h clipped to "
        "[h_min, h_max]; N periods; scored with the OCP's cost and constraints",
        optima=OptimaSummary(
            Stats.of(pairs.cost), Stats.of(pairs.travel_time), Stats.of(pairs.max_violation)
        ),
        variants=summary,
        pairs=tuple(
            ClosedLoopPair(
                int(pairs.traj_id[i]),
                tuple(pairs.starts[i].tolist()),
                tuple(pairs.goals[i].tolist()),
                PairOptimum(
                    float(pairs.cost[i]), float(pairs.travel_time[i]), float(pairs.max_violation[i])
                ),
                rollouts[i],
            )
            for i in range(n)
        ),
    )


# --- the multi-stage online planner (SPEC §10) ---------------------------------------------------


def _online(
    run_dir: Path,
    config: Config,
    variants: Mapping[str, _Variant],
    figures: dict[str, tuple[Any, str]],
) -> OnlineEvaluation | Skipped:
    """Proposal models, the planner, the step-wise planners and the crude k-NN floor on the
    testing moves (:mod:`pkmpipe.evaluation.online`)."""
    from pkmpipe.evaluation.online import evaluate_online, plot_online
    from pkmpipe.online.planner import PROPOSAL_DIR, MultiStagePlanner
    from pkmpipe.online.training import load_moves

    model_dir = run_dir / MODEL
    if not (model_dir / PROPOSAL_DIR).is_dir():
        return Skipped(
            read_manifest(model_dir)
            .get("extra", {})
            .get("proposal", {})
            .get("skipped", f"{model_dir / PROPOSAL_DIR} is missing (run `{TRAIN_CMD} --force`)")
        )
    planner = MultiStagePlanner.load(model_dir, config)
    moves = load_moves(run_dir, config.machine)
    test = moves.subset("test")
    if test.n == 0:
        return Skipped("the testing split has no converged move")
    stepwise = {
        f"NeFuMOP step-wise ({name})": (_measured(variants[name].planner), name)
        for name in VARIANTS
    }
    ev = evaluate_online(
        planner,
        test.starts,
        test.goals,
        "the data set's testing split",
        moves.subset("train"),
        stepwise,
        n_single=min(20, test.n),
        repeats=3,
    )
    figures["fig15_online.png"] = (
        plot_online(ev, config),
        "Multi-stage online planner (SPEC §10) on the testing pairs: paths of the learned plans "
        "against the ALD optima, and the cost ratio to the optimum per move and planner.",
    )
    return ev


# --- robustness --------------------------------------------------------------------------------


def _robustness(
    run_dir: Path,
    config: Config,
    variants: Mapping[str, _Variant],
    figures: dict[str, tuple[Any, str]],
) -> RobustnessResult | Skipped:
    """SPEC §11: the converged testing moves executed by every controller on the plants of the
    sweep (:mod:`pkmpipe.execution.robustness`). The nominal plans are the online planner's
    (``DIR/model/proposal``) if the model has one, else the data set's ALD optima."""
    from pkmpipe.evaluation.figures import plot_robustness
    from pkmpipe.execution.robustness import robustness_sweep, sweep_plants
    from pkmpipe.execution.run import Nominal
    from pkmpipe.online.planner import PROPOSAL_DIR, MultiStagePlanner
    from pkmpipe.online.training import load_moves

    ev = config.evaluate
    if not (ev.robustness_m_ee or ev.robustness_friction):
        return Skipped(
            "no plant to sweep (evaluate.robustness_m_ee and "
            "evaluate.robustness_friction are empty)"
        )
    test = load_moves(run_dir, config.machine).subset("test")
    if test.n == 0:
        return Skipped("no converged testing move")
    if (run_dir / MODEL / PROPOSAL_DIR).is_dir():
        nominal = Nominal.of(
            MultiStagePlanner.load(run_dir / MODEL, config), test.starts, test.goals
        )
        source = "the online planner's plan (DIR/model/proposal; ALD where it fails)"
    else:
        nominal = Nominal(test.h, test.v, ("ald",) * test.n, ("converged",) * test.n, test.cost)
        source = "the data set's ALD optimum (no online planner in DIR/model)"
    cases = sweep_plants(config.machine, ev.robustness_m_ee, ev.robustness_friction)
    result = robustness_sweep(
        test.starts,
        test.goals,
        config,
        cases,
        nominal,
        source,
        stepwise=variants[PAPER_VARIANT].planner,
    )
    figures["fig16_robustness.png"] = (
        plot_robustness(result),
        "Execution on perturbed plants (testing moves): final position error against the "
        "plant's EE-mass error and friction factor, per controller.",
    )
    return result


# --- speed -------------------------------------------------------------------------------------


def _speed(
    config: Config,
    refs: ReferenceCases,
    variants: Mapping[str, _Variant],
    paper: tuple[PlanResult, float] | None,
    dataset: DatasetSummary,
    models: Mapping[str, ModelSummary],
) -> Speed:
    from pkmpipe.evaluation.rollout import plan_online

    ald_wall = paper[1] if paper is not None else math.nan
    ald_cpu = paper[0].cpu_seconds if paper is not None else math.nan
    start, goal = np.asarray([refs.start]), np.asarray([refs.goal])
    rest = np.zeros(config.machine.n_dof)
    per: dict[str, QuerySpeed] = {}
    for name in VARIANTS:
        p = variants[name].planner
        x = np.concatenate([start[0], rest] + ([goal[0]] if name == "state+goal" else []))

        def query(p: OnlinePlanner = p, x: np.ndarray = x) -> object:
            return p.predict(x, extrapolate="ignore")

        def online(p: OnlinePlanner = p, name: str = name) -> object:
            return plan_online(_measured(p), start, goal, config, inputs=name)

        q = mx.time_call(query)
        traj = mx.time_call(online, min_seconds=0.2, repeats=3)
        trained = models[name].training_seconds
        per[name] = QuerySpeed(
            q, traj, ald_wall / q, ald_wall / traj, trained, trained / mx.PAPER["training_seconds"]
        )
    return Speed(ald_wall, ald_cpu, dataset.solve_seconds_median, mx.PAPER["training_seconds"], per)


# --- anchors -------------------------------------------------------------------------------------


def _anchors(
    config: Config, refs: ReferenceCases, ald: _AldSections, learning: _Learning
) -> tuple[Anchor, ...]:
    """SPEC §8: each of the paper's figures beside ours (on another machine, its own cases)."""
    N = config.problem.N
    units = unit_text(config.machine.task_units)
    pc, ps, te = ald.paper_case.outcome, ald.passages, ald.time_energy
    model = learning.models[PAPER_VARIANT]
    rms = learning.rms[PAPER_VARIANT]
    nan = math.nan

    def solved(c: Outcome, key: str) -> Any:
        return getattr(c, key) if isinstance(c, Solve) else nan

    def found(v: float | None) -> float:
        return nan if v is None else v

    return (
        Anchor(
            f"ALD solve, {refs.name}, N = {N}: CPU s", "111–122 (N = 20)", solved(pc, "cpu_seconds")
        ),
        Anchor(
            "ALD iterations: outer; inner per outer",
            "7–10; 4–5",
            [solved(pc, "n_outer"), solved(pc, "inner_per_outer")],
        ),
        Anchor(
            "ALD precision: equalities; inequalities",
            "1e-3 … 1e-4",
            [solved(pc, "eq_precision"), solved(pc, "ineq_precision")],
        ),
        Anchor(
            f"imposed passages: worst passage error ({units})", "7e-4", found(ps.max_passage_error)
        ),
        Anchor(
            "imposed passages: outer (dual); inner (primal) per outer",
            "9; 7",
            [solved(ps.outcome, "n_outer"), solved(ps.outcome, "inner_per_outer")],
        ),
        Anchor(
            "time-energy vs energy-only: % faster",
            "21 (independent IPOPT: 16.8)",
            found(te.percent_faster),
        ),
        Anchor(
            "NeFuMOP training: s; epochs; rows",
            "283; 40; 4000",
            [model.training_seconds, model.n_epochs, model.training_rows],
        ),
        Anchor(
            "RMS (normalized): training; testing",
            "0.0154; 0.0019",
            [rms["train"].normalized["all"], rms["test"].normalized["all"]],
        ),
        Anchor(
            "RMS, 5% perturbed inputs: testing; checking",
            "0.0024; 0.0026",
            [rms["test_perturbed"].normalized["all"], rms["check_perturbed"].normalized["all"]],
        ),
    )


# --- writing -------------------------------------------------------------------------------------


def _write(
    out: Path,
    metrics: Mapping[str, Any],
    report: EvaluationReport,
    figures: Mapping[str, tuple[Any, str]],
) -> list[str]:
    """The figures, ``metrics.json`` (``metrics``) and ``report.md`` (rendered from
    ``report``, which is ``metrics`` read back); stale figures of an earlier build removed."""
    from pkmpipe.evaluation.figures import figure_png

    old: list[str] = []
    try:
        old = list(read_manifest(out).get("outputs", {}))
    except ArtifactError:
        pass
    files = []
    for name, (fig, _) in figures.items():
        atomic_write_bytes(out / name, figure_png(fig))
        files.append(name)
    atomic_write_text(out / METRICS_JSON, json.dumps(metrics, indent=2, allow_nan=False) + "\n")
    atomic_write_text(out / REPORT_MD, render_markdown(report))
    files += [METRICS_JSON, REPORT_MD]
    for name in old:  # figures of an earlier build that this one does not make
        if name not in files:
            (out / name).unlink(missing_ok=True)
    return files
