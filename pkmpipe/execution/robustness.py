"""Robustness to the plant (SPEC §11): every controller on a sweep of plants, and its rendering.

:func:`robustness_sweep` executes the same moves with every controller on plants whose EE mass
(150 … 250 kg against the model's 200 by default) or joint friction (``F_v`` and ``F_c`` × 0.5
and × 2) differ from the model, optionally with actuator-force noise, and returns a
:class:`RobustnessResult`: per plant and controller a
:class:`~pkmpipe.execution.run.ControllerSummary`. The result is data; :meth:`~RobustnessResult.to_dict`
(JSON) and :meth:`~RobustnessResult.from_dict` carry it through ``metrics.json``,
:meth:`~RobustnessResult.markdown` and :meth:`~RobustnessResult.targets` render it, and
:func:`pkmpipe.evaluation.figures.plot_robustness` draws it.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from pkmpipe.config import Config
from pkmpipe.execution.baselines import optimum_costs
from pkmpipe.execution.plant import Plant, scaled_friction
from pkmpipe.execution.run import CONTROLLERS, ControllerSummary, Nominal, execute_moves
from pkmpipe.machine.base import Machine

if TYPE_CHECKING:
    from pkmpipe.fuzzy.planner import OnlinePlanner

#: The sweep of the issue: EE masses (kg) and friction factors.
SWEEP_M_EE = (150.0, 175.0, 200.0, 225.0, 250.0)
SWEEP_FRICTION = (0.5, 2.0)
#: Targets of the re-planning controller (issue 11).
TARGET_SATURATED_SHARE = 0.05
TARGET_COST_RATIO = 1.02
TARGET_NOISY_SHARE = 0.99
TARGET_PLAN_SECONDS = 1e-3


@dataclass(frozen=True)
class PlantCase:
    """One plant of the sweep: ``parameter`` (the machine's ``payload_key``, e.g. ``m_ee``, or
    ``friction``) at ``value`` (kg, or the factor on the friction coefficients), its relative error against the model, the noise."""

    parameter: str
    value: float
    relative_error: float
    force_noise: float
    machine: Machine

    @property
    def label(self) -> str:
        what = (
            f"{self.parameter} = {self.value:g} kg"
            if self.parameter != "friction"
            else f"friction × {self.value:g}"
        )
        return what + (f", {100 * self.force_noise:g}% force noise" if self.force_noise else "")


def sweep_plants(
    model: Machine,
    masses: Sequence[float] = SWEEP_M_EE,
    friction: Sequence[float] = SWEEP_FRICTION,
    force_noise: Sequence[float] = (0.0,),
) -> list[PlantCase]:
    """The plants of the sweep, for every force-noise level: every mass (the model's
    friction), then every friction factor (the model's mass)."""
    cases = []
    for noise in force_noise:
        key = model.payload_key
        m0 = float(getattr(model, key))
        cases += [
            PlantCase(
                key,
                float(m),
                (float(m) - m0) / m0,
                noise,
                dataclasses.replace(model, **{key: float(m)}),  # type: ignore[type-var]
            )
            for m in masses
        ]
        cases += [
            PlantCase("friction", float(f), float(f) - 1.0, noise, scaled_friction(model, float(f)))
            for f in friction
        ]
    return cases


@dataclass(frozen=True)
class RobustnessRow:
    """One plant and every controller's summary on it."""

    parameter: str
    value: float
    relative_error: float
    force_noise: float
    label: str
    summaries: dict[str, ControllerSummary]

    def to_dict(self) -> dict[str, Any]:
        return {
            "parameter": self.parameter,
            "value": self.value,
            "relative_error": self.relative_error,
            "force_noise": self.force_noise,
            "label": self.label,
            "controllers": {k: s.to_dict() for k, s in self.summaries.items()},
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> RobustnessRow:
        return cls(
            d["parameter"],
            float(d["value"]),
            float(d["relative_error"]),
            float(d["force_noise"]),
            d["label"],
            {k: ControllerSummary.from_dict(s) for k, s in d["controllers"].items()},
        )


@dataclass(frozen=True)
class RobustnessResult:
    """The sweep: one row per plant, on ``n_moves`` moves, with the run's settings."""

    rows: tuple[RobustnessRow, ...]
    n_moves: int
    kp: float
    kd: float
    nominal_source: str
    stepwise_inputs: str | None
    plan_seconds: dict[str, float] | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "n_moves": self.n_moves,
            "kp": self.kp,
            "kd": self.kd,
            "nominal_source": self.nominal_source,
            "stepwise_inputs": self.stepwise_inputs,
            "plan_seconds": self.plan_seconds,
            "rows": [r.to_dict() for r in self.rows],
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> RobustnessResult:
        return cls(
            tuple(RobustnessRow.from_dict(r) for r in d["rows"]),
            int(d["n_moves"]),
            float(d["kp"]),
            float(d["kd"]),
            d["nominal_source"],
            d.get("stepwise_inputs"),
            d.get("plan_seconds"),
        )

    @property
    def controllers(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(k for r in self.rows for k in r.summaries))

    def targets(self) -> list[dict[str, Any]]:
        """The issue's targets for the re-planning controller, measured; ``met`` per target
        (``None`` where this sweep does not measure it)."""
        quiet = [r for r in self.rows if r.force_noise == 0.0 and "replan" in r.summaries]
        noisy = [r for r in self.rows if r.force_noise > 0.0 and "replan" in r.summaries]
        out: list[dict[str, Any]] = []

        def add(what: str, measured: str, met: bool | None) -> None:
            out.append({"target": what, "measured": measured, "met": met})

        if quiet:
            share = min(r.summaries["replan"].share_within for r in quiet)
            add(
                "within 0.1 mm and 1 mm/s on 100% of moves, every plant",
                f"worst plant: {100 * share:.1f}%",
                share == 1.0,
            )
            sat = max(r.summaries["replan"].saturated_share for r in quiet)
            add(
                f"saturated periods <= {100 * TARGET_SATURATED_SHARE:g}%",
                f"worst plant: {100 * sat:.2f}%",
                sat <= TARGET_SATURATED_SHARE,
            )
            ratio = max(r.summaries["replan"].cost_ratio["median"] for r in quiet)
            add(
                f"cost within {100 * (TARGET_COST_RATIO - 1):g}% of the true-plant optimum "
                "(median)",
                f"worst plant: {ratio:.4f}",
                None if math.isnan(ratio) else ratio <= TARGET_COST_RATIO,
            )
        for r in noisy:
            s = r.summaries["replan"]
            add(
                f"{r.label}: within 1 mm and 5 mm/s on >= {100 * TARGET_NOISY_SHARE:g}%",
                f"{s.n_within}/{s.n_moves}",
                s.share_within >= TARGET_NOISY_SHARE,
            )
        if self.plan_seconds:
            med = self.plan_seconds["median"]
            add(
                f"re-planning <= {TARGET_PLAN_SECONDS * 1e3:g} ms per sample (median, one move)",
                f"median {med * 1e3:.3f} ms, max {self.plan_seconds['max'] * 1e3:.3f} ms",
                med <= TARGET_PLAN_SECONDS,
            )
        return out

    def markdown(self) -> list[str]:
        """The section's Markdown lines: the sweep table, then the targets."""
        L = [
            f"Every controller executes the same {self.n_moves} "
            f"move{'' if self.n_moves == 1 else 's'} on each plant, with the "
            f"same noise. The nominal plan: {self.nominal_source}. Re-planning: at every sample "
            "the remaining periods are projected onto the goal at rest from the measured state "
            f"(exact minimum-norm correction of v), then the model's decoupling law with PD "
            f"feedback (kp = {self.kp:g} 1/s², kd = {self.kd:g} 1/s) on the re-planned "
            "reference, saturated at the force limits. Open loop: the nominal forces replayed. "
            f"Step-wise: the paper's NeFuMOP ({self.stepwise_inputs or 'n/a'} inputs) at every "
            "sample, through the same law. Errors are of the true final state; sat. is the share "
            "of periods whose commanded force passed a limit; the cost ratio is to the ALD "
            "optimum computed with the plant's true parameters, both integrated along their "
            "motion.",
            "",
        ]
        header = [
            "plant",
            "controller",
            "within",
            "final error med / max (m)",
            "final speed med / max (m/s)",
            "worst force / limit",
            "sat.",
            "cost ratio med / max",
        ]
        lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
        for r in self.rows:
            for name, s in r.summaries.items():
                fe, fs, cr = s.final_position_error, s.final_speed, s.cost_ratio
                within = f"{s.n_within}/{s.n_moves}" + (
                    f" ({s.n_diverged} diverged)" if s.n_diverged else ""
                )
                lines.append(
                    "| "
                    + " | ".join(
                        [
                            r.label,
                            name,
                            within,
                            f"{_e(fe['median'])} / {_e(fe['max'])}",
                            f"{_e(fs['median'])} / {_e(fs['max'])}",
                            _f(s.worst_saturation["max"], ".3f"),
                            f"{_f(100 * s.saturated_share, '.1f')}%",
                            f"{_f(cr['median'], '.4f')} / {_f(cr['max'], '.4f')}",
                        ]
                    )
                    + " |"
                )
        L += [*lines, ""]
        targets = self.targets()
        if targets:
            L += ["Targets of the re-planning controller:", ""]
            L += ["| target | measured | met |", "|---|---|---|"]
            L += [
                f"| {t['target']} | {t['measured']} | "
                f"{'–' if t['met'] is None else ('yes' if t['met'] else '**no**')} |"
                for t in targets
            ]
            L.append("")
        return L


def _f(v: float, spec: str) -> str:
    return "–" if v is None or not math.isfinite(v) else format(v, spec)


def _e(v: float) -> str:
    return _f(v, ".1e")


def robustness_sweep(
    starts: np.ndarray,
    goals: np.ndarray,
    config: Config,
    cases: Sequence[PlantCase],
    nominal: Nominal,
    nominal_source: str,
    stepwise: OnlinePlanner | None = None,
    controllers: Sequence[str] = CONTROLLERS,
    progress: Callable[[str], None] | None = None,
) -> RobustnessResult:
    """Execute the moves ``(starts, goals)`` ``(B, n)`` (m) from the plans ``nominal`` with every
    controller on every plant of ``cases`` (``stepwise`` needed for the step-wise controller;
    without it, that controller is left out)."""
    names = [c for c in controllers if c != "stepwise" or stepwise is not None]
    rows = []
    inputs = None
    optima: dict[Machine, tuple[np.ndarray, tuple[str, ...]]] = {}
    for case in cases:
        if progress is not None:
            progress(case.label)
        cfg = config.replace(
            execute=dataclasses.replace(config.execute, force_noise=case.force_noise)
        )
        if case.machine not in optima:  # the optimum does not depend on the noise
            optima[case.machine] = optimum_costs(starts, goals, cfg, Plant.of(cfg, case.machine))
        rep = execute_moves(
            starts,
            goals,
            cfg,
            case.machine,
            nominal=nominal,
            stepwise=stepwise,
            controllers=names,
            optimum=optima[case.machine],
        )
        inputs = rep.stepwise_inputs
        rows.append(
            RobustnessRow(
                case.parameter,
                case.value,
                case.relative_error,
                case.force_noise,
                case.label,
                dict(rep.summaries),
            )
        )
    return RobustnessResult(
        tuple(rows),
        int(starts.shape[0]),
        config.execute.kp,
        config.execute.kd,
        nominal_source,
        inputs,
    )
