"""Figures: each function takes result objects and returns a matplotlib ``Figure`` (units on axes).

Names and units come from the configuration's machine (task coordinates, actuators); paths are
drawn in the plane of the first two task coordinates.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import matplotlib
import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from pkmpipe.config import Config, WorkspaceConfig
from pkmpipe.machine.base import Machine
from pkmpipe.machine.stewart import Stewart
from pkmpipe.result import PlanResult, Trajectory

if TYPE_CHECKING:
    from pkmpipe.execution.robustness import RobustnessResult
    from pkmpipe.online.planner import MovePlan as MovePlanLike


def figure_png(fig: Figure, dpi: int = 110) -> bytes:
    """The PNG bytes of ``fig`` (written by the caller, atomically)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()


def _energy_rate(tr: Trajectory, config: Config) -> tuple[np.ndarray, np.ndarray]:
    """Cumulative normalized electric energy (interval quadrature) at the samples, ``(N+1,)``."""
    tmax = np.asarray(config.limits.tau_max)
    e0 = ((tr.tau_start / tmax) ** 2).sum(-1)
    e1 = ((tr.tau_end / tmax) ** 2).sum(-1)
    return tr.t, np.concatenate([[0.0], np.cumsum(0.5 * tr.h * (e0 + e1))])


def _steps(tr: Trajectory) -> tuple[np.ndarray, np.ndarray]:
    """Piecewise-constant force plots: times ``(2N,)``, forces ``(2N, n_act)`` at both ends."""
    t = tr.t
    tt = np.stack([t[:-1], t[1:]], -1).reshape(-1)
    tau = np.stack([tr.tau_start, tr.tau_end], 1).reshape(tt.size, -1)
    return tt, tau


def _task(config: Config, i: int) -> str:
    """``x (m)``: task coordinate ``i`` with its unit."""
    m = config.machine
    return f"{m.task_names[i]} ({m.task_units[i]})"


def _actuator(config: Config, i: int) -> str:
    """``tau1 (N)``: actuator ``i`` with its unit."""
    m = config.machine
    return f"{m.actuator_names[i]} ({m.actuator_units[i]})"


def _force_axis(config: Config) -> str:
    units = sorted(set(config.machine.actuator_units))
    return f"actuator force ({', '.join(units)})"


def _box(ax: Any, config: Config) -> None:
    """The workspace box in the plane of the first two task coordinates (dotted)."""
    ws = config.workspace
    (x0, y0), (x1, y1) = ws.lower[:2], ws.upper[:2]
    ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ls=":"))


def plot_plan(
    result: PlanResult,
    config: Config,
    title: str = "",
    others: Sequence[tuple[str, PlanResult]] = (),
) -> Figure:
    """Paper Fig. 6–7 panels: the first two task coordinates over time, periods, the first two
    actuators' forces against their limits (all actuators beyond), cumulative energy; the
    initial guess (dashed) beside the optimum; ``others`` adds labelled results."""
    runs: list[tuple[str, Trajectory, str]] = [
        ("initial guess", result.initial, "--"),
        ("ALD optimum", result.trajectory, "-"),
    ]
    runs += [(label, r.trajectory, ":") for label, r in others]
    return _plan_panels(
        runs, (("ALD", result.trajectory), ("initial", result.initial)), config, title
    )


def plot_move(move: MovePlanLike, config: Config, title: str = "") -> Figure:
    """The Fig. 6–7 panels of one online plan: the learned plan (dashed) and, when ALD refined
    it, the refined plan (solid)."""
    learned = move.learned_trajectory if move.stage == "refined" else move.trajectory
    runs: list[tuple[str, Trajectory, str]] = []
    if learned is not None:
        runs.append((f"learned ({move.model})", learned, "--"))
    if move.stage != "learned":
        runs.append(("ALD refined" if move.stage == "refined" else "ALD", move.trajectory, "-"))
    main = runs[-1][1]
    other = runs[0][1] if len(runs) > 1 else main
    return _plan_panels(
        runs,
        ((runs[-1][0], main), (runs[0][0], other)),
        config,
        title or f"online plan: {move.stage}, {move.status.value}",
    )


def _plan_panels(
    runs: Sequence[tuple[str, Trajectory, str]],
    force_runs: tuple[tuple[str, Trajectory], tuple[str, Trajectory]],
    config: Config,
    title: str,
) -> Figure:
    """The first two task coordinates over time, periods and cumulative energy of ``runs``
    (label, trajectory, line style); forces of the two ``force_runs`` (solid, then dashed grey)
    against their limits."""
    fig = Figure(figsize=(11, 7.5), layout="constrained")
    axs = fig.subplots(2, 3)
    for label, tr, ls in runs:
        axs[0, 0].plot(tr.t, tr.X[:, 0], ls, marker=".", label=label)
        axs[0, 1].plot(tr.t, tr.X[:, 1], ls, marker=".", label=label)
        axs[0, 2].step(tr.t[:-1], tr.h, ls, where="post", label=label)
        t, E = _energy_rate(tr, config)
        axs[1, 2].plot(t, E, ls, label=label)
    (main_label, main), (other_label, other) = force_runs
    tt, tau = _steps(main)
    lim = config.limits
    machine = config.machine
    tti, taui = _steps(other)
    n_act = machine.n_act
    for i in range(n_act):
        ax = axs[1, min(i, 1)]
        c = f"C{i}"
        name = machine.actuator_names[i]
        ax.plot(tt, tau[:, i], "-", color=c, label=f"{name} ({main_label})")
        ax.plot(tti, taui[:, i], "--", color="gray", label=f"{name} ({other_label})")
        ax.axhline(lim.tau_max[i], color=c if n_act > 2 else "k", lw=0.8, ls=":")
        ax.axhline(
            lim.tau_min[i],
            color=c if n_act > 2 else "k",
            lw=0.8,
            ls=":",
            label="limits" if i < 2 else None,
        )
        if i < 2 and n_act <= 2:
            ax.set(xlabel="t (s)", ylabel=_actuator(config, i), title=f"actuator {i + 1} force")
        else:
            ax.set(xlabel="t (s)", ylabel=_force_axis(config), title="actuator forces")
        ax.legend(fontsize=7)
    for j in range(min(machine.n_dof, 2)):
        axs[0, j].set(xlabel="t (s)", ylabel=_task(config, j), title=machine.task_names[j])
    axs[0, 2].set(xlabel="t (s)", ylabel="h (s)", title="sampling periods")
    axs[0, 2].axhline(lim.h_max, color="k", lw=0.8, ls=":")
    axs[1, 2].set(xlabel="t (s)", ylabel="∫ e(tau) dt (s)", title="cumulative electric energy")
    for ax in (axs[0, 0], axs[0, 1], axs[0, 2], axs[1, 2]):
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    return fig


def plot_path(results: Sequence[tuple[str, PlanResult]], config: Config, title: str = "") -> Figure:
    """Paths in the workspace (first two task coordinates)."""
    fig = Figure(figsize=(6, 4.5), layout="constrained")
    ax = fig.subplots()
    _box(ax, config)
    for label, r in results:
        X = r.trajectory.X
        ax.plot(X[:, 0], X[:, 1], ".-", label=label)
    ax.set(xlabel=_task(config, 0), ylabel=_task(config, 1), title=title or "path", aspect="equal")
    ax.legend(fontsize=7)
    return fig


# --- evaluation report figures ------------------------------------------------------------------


def _force_steps(tr: Trajectory, i: int) -> tuple[np.ndarray, np.ndarray]:
    tt, tau = _steps(tr)
    return tt, tau[:, i]


def plot_time_energy(
    time_energy: PlanResult, energy_only: PlanResult, config: Config, paper_percent: float = 21.0
) -> Figure:
    """Paper Fig. 8: the time–energy optimum against the energy-only one (periods frozen at
    ``T_max / N``): periods, positions, forces, and travel times with the % saved."""
    fig = Figure(figsize=(11, 7.5), layout="constrained")
    axs = fig.subplots(2, 2)
    machine = config.machine
    runs = (
        ("time-energy", time_energy.trajectory, "-"),
        ("energy only", energy_only.trajectory, "--"),
    )
    for label, tr, ls in runs:
        axs[0, 0].step(np.arange(tr.h.size), tr.h, ls, where="post", marker=".", label=label)
        for i, name in enumerate(machine.task_names):
            axs[0, 1].plot(tr.t, tr.X[:, i], ls, color=f"C{i}", label=f"{name}, {label}")
        for i, name in enumerate(machine.actuator_names):
            tt, tau = _force_steps(tr, i)
            axs[1, 0].plot(tt, tau, ls, color=f"C{machine.n_dof + i}", label=f"{name}, {label}")
    lim = config.limits
    units = ", ".join(sorted(set(machine.task_units)))
    axs[0, 0].axhline(lim.h_max, color="k", lw=0.8, ls=":", label="h_max")
    axs[0, 0].set(xlabel="sample k", ylabel="h_k (s)", title="sampling periods")
    axs[0, 1].set(
        xlabel="t (s)",
        ylabel=f"pose ({units})",
        title=", ".join(f"{n}(t)" for n in machine.task_names),
    )
    axs[1, 0].set(xlabel="t (s)", ylabel=_force_axis(config), title="forces")
    t_te, t_eo = time_energy.travel_time, energy_only.travel_time
    pct = 100.0 * (t_eo - t_te) / t_eo if t_eo > 0 else float("nan")
    bars = axs[1, 1].bar(["time-energy", "energy only"], [t_te, t_eo], color=["C0", "C1"])
    axs[1, 1].bar_label(bars, fmt="%.3f s")
    axs[1, 1].set(
        ylabel="travel time (s)",
        title=f"time-energy is {pct:.1f}% faster (paper: {paper_percent:.0f}%)",
    )
    for ax in axs.flat[:3]:
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    fig.suptitle("Fig. 8 analogue: time-energy vs energy-only planning")
    return fig


def plot_passages(
    result: PlanResult,
    passages: Sequence[Sequence[float]],
    config: Config,
    paper_precision: float = 7e-4,
) -> Figure:
    """Paper Fig. 9: the paper case through imposed passages: path with the passage points,
    forces against their limits, and the precision achieved at each passage."""
    fig = Figure(figsize=(13, 4.5), layout="constrained")
    axs = fig.subplots(1, 3)
    tr = result.trajectory
    machine = config.machine
    P = np.asarray(passages, dtype=float).reshape(-1, machine.n_dof)
    axs[0].plot(tr.X[:, 0], tr.X[:, 1], ".-", label="ALD path")
    axs[0].plot(P[:, 0], P[:, 1], "x", ms=9, color="C3", label="imposed passages")
    axs[0].plot(tr.X[0, 0], tr.X[0, 1], "o", color="k", label="start")
    axs[0].plot(tr.X[-1, 0], tr.X[-1, 1], "s", color="k", label="goal")
    axs[0].set(xlabel=_task(config, 0), ylabel=_task(config, 1), title="path", aspect="equal")
    lim = config.limits
    for i, name in enumerate(machine.actuator_names):
        c = f"C{i}"
        tt, tau = _force_steps(tr, i)
        axs[1].plot(tt, tau, color=c, label=name)
        axs[1].axhline(lim.tau_max[i], color=c, lw=0.8, ls=":")
        axs[1].axhline(lim.tau_min[i], color=c, lw=0.8, ls=":")
    axs[1].set(xlabel="t (s)", ylabel=_force_axis(config), title="forces (dotted: limits)")
    err = np.asarray(result.passage_errors, dtype=float)
    if err.size:
        axs[2].bar([f"p{i + 1}" for i in range(err.size)], np.maximum(err, 1e-16), color="C2")
    axs[2].axhline(lim.tol_pass, color="k", ls=":", label=f"tol_pass = {lim.tol_pass:g} m")
    axs[2].axhline(paper_precision, color="C3", ls="--", label=f"paper {paper_precision:g} m")
    axs[2].set(yscale="log", ylabel="|X_k - p| (m)", title="passage precision")
    for ax in axs:
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    fig.suptitle(f"Fig. 9 analogue: imposed passages (ALD {result.status.value})")
    return fig


def plot_mass_sensitivity(results: Sequence[tuple[str, PlanResult]], config: Config) -> Figure:
    """Paper Fig. 10: the paper case for several EE masses: forces (the first two actuators),
    periods, path."""
    fig = Figure(figsize=(11, 7.5), layout="constrained")
    axs = fig.subplots(2, 2)
    styles = ("-", "--", ":", "-.")
    shown = min(config.machine.n_act, 2)
    for j, (label, r) in enumerate(results):
        tr, ls = r.trajectory, styles[j % len(styles)]
        for i in range(shown):
            tt, tau = _force_steps(tr, i)
            axs[0, i].plot(tt, tau, ls, label=label)
        axs[1, 0].step(np.arange(tr.h.size), tr.h, ls, where="post", marker=".", label=label)
        axs[1, 1].plot(tr.X[:, 0], tr.X[:, 1], ls, marker=".", label=label)
    lim = config.limits
    for i in range(shown):
        axs[0, i].axhline(lim.tau_max[i], color="k", lw=0.8, ls=":")
        axs[0, i].axhline(lim.tau_min[i], color="k", lw=0.8, ls=":")
        axs[0, i].set(xlabel="t (s)", ylabel=_actuator(config, i), title=f"actuator {i + 1} force")
    axs[1, 0].set(xlabel="sample k", ylabel="h_k (s)", title="sampling periods")
    axs[1, 1].set(xlabel=_task(config, 0), ylabel=_task(config, 1), title="path")
    for ax in axs.flat:
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    fig.suptitle("Fig. 10 analogue: sensitivity to the EE mass")
    return fig


def _gaussians(x: np.ndarray, lo: float, hi: float, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``exp(-((x_n - a_j) / b_j)^2)`` for ``x`` (physical) normalized into the training box."""
    xn = (x - lo) / (hi - lo)
    return np.asarray(np.exp(-(((xn[:, None] - a[None, :]) / b[None, :]) ** 2)))


def plot_memberships(
    input_bounds: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    input_names: Sequence[str],
    units: Sequence[str],
    initial: tuple[np.ndarray, np.ndarray] | None = None,
    title: str = "",
) -> Figure:
    """Paper Fig. 11: the Gaussian membership functions of every rule, per input, over the
    training range (physical units); ``initial`` (``a0, b0``: the clustering's) dashed."""
    d = len(input_names)
    cols = min(d, 3)
    rows = -(-d // cols)
    fig = Figure(figsize=(4.2 * cols, 3.3 * rows), layout="constrained")
    axs = np.atleast_1d(fig.subplots(rows, cols)).ravel()
    colors = matplotlib.colormaps["tab20"]
    for i in range(d):
        lo, hi = float(input_bounds[0, i]), float(input_bounds[1, i])
        pad = 0.1 * (hi - lo)
        x = np.linspace(lo - pad, hi + pad, 300)
        ax = axs[i]
        for j, mu in enumerate(_gaussians(x, lo, hi, a[:, i], b[:, i]).T):
            ax.plot(x, mu, color=colors(j % 20), label=f"rule {j + 1}" if i == 0 else None)
        if initial is not None:
            for j, mu in enumerate(_gaussians(x, lo, hi, initial[0][:, i], initial[1][:, i]).T):
                ax.plot(x, mu, "--", color=colors(j % 20), lw=0.8, alpha=0.6)
        ax.axvspan(lo, hi, color="0.9", zorder=-1)
        ax.set(xlabel=f"{input_names[i]} ({units[i]})", ylabel="membership", ylim=(0, 1.05))
        ax.grid(alpha=0.3)
    for ax in axs[d:]:
        ax.set_visible(False)
    if a.shape[0] <= 20:
        axs[0].legend(fontsize=7, ncols=2 if a.shape[0] > 10 else 1)
    note = " (dashed: after clustering; shaded: training range)" if initial is not None else ""
    fig.suptitle((title or "Fig. 11 analogue: membership functions after training") + note)
    return fig


def plot_training_history(
    histories: Sequence[tuple[str, np.ndarray, int]],
    anchors: Sequence[tuple[str, float]] = (),
) -> Figure:
    """Paper Fig. 12: training (solid) and checking (dashed) RMS per epoch (normalized units);
    ``histories``: ``(label, history (n, 3) [train, check, damping], best_epoch)``."""
    fig = Figure(figsize=(7, 4.5), layout="constrained")
    ax = fig.subplots()
    for j, (label, hist, best) in enumerate(histories):
        ep = np.arange(1, hist.shape[0] + 1)
        c = f"C{j}"
        ax.plot(ep, hist[:, 0], "-", color=c, marker=".", label=f"training RMS, {label}")
        if np.isfinite(hist[:, 1]).any():
            ax.plot(ep, hist[:, 1], "--", color=c, marker=".", label=f"checking RMS, {label}")
        if 1 <= best <= hist.shape[0]:
            ax.axvline(best, color=c, lw=0.8, ls=":")
    for k, (label, value) in enumerate(anchors):
        ax.axhline(value, color="k", lw=0.8, ls=(0, (1 + k, 2)), label=label)
    ax.set(
        xlabel="epoch",
        ylabel="RMS error (normalized)",
        yscale="log",
        title="Fig. 12 analogue: RMS per epoch (dotted verticals: kept epoch)",
    )
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3, which="both")
    return fig


def plot_circle(
    result: PlanResult, predictions: Sequence[tuple[str, np.ndarray]], config: Config
) -> Figure:
    """Paper Fig. 13: the circle planned by ALD, and a learned planner's forces and periods
    along the same states (``predictions``: ``(label, (N, 3) tau1, tau2, h)``); the biglide's
    case (SPEC §4)."""
    fig = Figure(figsize=(11, 7.5), layout="constrained")
    axs = fig.subplots(2, 2)
    tr = result.trajectory
    k = np.arange(tr.h.size)
    axs[0, 0].plot(tr.X[:, 0], tr.X[:, 1], ".-", label=f"ALD ({result.status.value})")
    th = np.linspace(0.0, 2.0 * np.pi, 200)
    from pkmpipe.ocp.problem import CIRCLE_CENTER, CIRCLE_RADIUS

    axs[0, 0].plot(
        CIRCLE_CENTER[0] + CIRCLE_RADIUS * np.cos(th),
        CIRCLE_CENTER[1] + CIRCLE_RADIUS * np.sin(th),
        ":",
        color="k",
        lw=0.8,
        label="circle",
    )
    axs[0, 0].set(xlabel="x (m)", ylabel="y (m)", title="EE path", aspect="equal")
    panels = ((axs[0, 1], 0, "tau1 (N)"), (axs[1, 0], 1, "tau2 (N)"), (axs[1, 1], 2, "h_k (s)"))
    ald = np.column_stack([tr.tau_start, tr.h])
    for ax, i, ylabel in panels:
        ax.plot(k, ald[:, i], "o-", color="k", label="ALD")
        for j, (label, pred) in enumerate(predictions):
            ax.plot(k, pred[:, i], "x--", color=f"C{j + 1}", label=label)
        ax.set(xlabel="sample k", ylabel=ylabel)
    axs[0, 1].set_title("force 1 at the start of each period")
    axs[1, 0].set_title("force 2 at the start of each period")
    axs[1, 1].set_title("sampling periods")
    for ax in axs.flat:
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    fig.suptitle("Fig. 13 analogue: circle by ALD, NeFuMOP along the same states")
    return fig


def plot_closed_loop(
    references: Sequence[np.ndarray],
    rollouts: Sequence[tuple[str, Sequence[np.ndarray], Sequence[float]]],
    config: Config,
    n_paths: int = 6,
    labels: Sequence[str] | None = None,
) -> Figure:
    """Online planning in closed loop against the ALD optimum.

    ``references``: ALD paths ``(N+1, d)`` of the testing pairs; ``rollouts``: per
    planner variant ``(label, paths (N+1, d), final position errors)``, in the same order.
    Left: the first ``n_paths`` pairs (ALD solid, variants dashed/dotted); right: final
    position error per pair and variant (log scale), pairs named by ``labels``.
    """
    fig = Figure(figsize=(12, 5), layout="constrained")
    axs = fig.subplots(1, 2)
    ws = config.workspace
    _box(axs[0], config)
    styles = ("--", ":", "-.")
    for i, ref in enumerate(references[:n_paths]):
        c = f"C{i % 10}"
        axs[0].plot(ref[:, 0], ref[:, 1], "-", color=c, lw=1.5, label="ALD" if i == 0 else None)
        axs[0].plot(ref[0, 0], ref[0, 1], "o", color=c, ms=4)
        axs[0].plot(ref[-1, 0], ref[-1, 1], "s", color=c, ms=5)
        for j, (label, paths, _) in enumerate(rollouts):
            P = paths[i]
            axs[0].plot(
                P[:, 0], P[:, 1], styles[j % 3], color=c, lw=1.0, label=label if i == 0 else None
            )
    pad = 0.15 * max(ws.upper[0] - ws.lower[0], ws.upper[1] - ws.lower[1])
    axs[0].set(
        xlabel=_task(config, 0),
        ylabel=_task(config, 1),
        aspect="equal",
        xlim=(ws.lower[0] - pad, ws.upper[0] + pad),
        ylim=(ws.lower[1] - pad, ws.upper[1] + pad),
        title="testing pairs: ALD (solid) vs closed loop (circle start, square goal)",
    )
    width = 0.8 / max(len(rollouts), 1)
    n = len(references)
    finite = [np.asarray(e, dtype=float) for _, _, e in rollouts]
    top = max([float(np.nanmax(e)) for e in finite if np.isfinite(e).any()] or [1.0]) * 2.0
    for j, (label, _, _) in enumerate(rollouts):
        e = finite[j]
        x = np.arange(n) + j * width
        axs[1].bar(
            x,
            np.where(np.isfinite(e), np.maximum(e, 1e-12), np.nan),
            width,
            label=label,
            color=f"C{j}",
        )
        bad = ~np.isfinite(e)
        if bad.any():
            axs[1].plot(
                x[bad],
                np.full(int(bad.sum()), top),
                "x",
                color=f"C{j}",
                ms=8,
                label=f"{label}: diverged (left the reachable region)",
            )
    axs[1].set_xticks(
        np.arange(n) + 0.4 - width / 2,
        list(labels) if labels is not None else [str(i) for i in range(n)],
        rotation=90,
        fontsize=7,
    )
    units = ", ".join(sorted(set(config.machine.task_units)))
    axs[1].set(
        xlabel="testing pair (traj_id)",
        ylabel=f"|X_N - X_T| ({units})",
        yscale="log",
        title="final position error of the closed loop",
    )
    axs[0].legend(fontsize=7)
    axs[1].legend(fontsize=7, loc="lower left")
    for ax in axs:
        ax.grid(alpha=0.3)
    return fig


def plot_robustness(result: RobustnessResult, target: float = 1e-4) -> Figure:
    """Final position error against the plant's parameter error, per controller.

    Left: the payload-mass sweep (relative error of the machine's ``payload_key``, %); right: the friction sweep (factor
    on ``F_v`` and ``F_c``). Markers: median over the moves; thin line above: the worst move.
    Rows with force noise are drawn hollow. The dotted line is ``target`` (m).
    """
    fig = Figure(figsize=(12, 4.5), layout="constrained")
    axs = fig.subplots(1, 2, sharey=True)
    panels = (
        ("payload", "payload mass error (plant - model) / model (%)", 100.0),
        ("friction", "friction factor on F_v and F_c", 1.0),
    )
    markers = {"replan": "o", "open_loop": "s", "stepwise": "^"}
    for ax, (param, xlabel, scale) in zip(axs, panels, strict=True):
        for j, name in enumerate(result.controllers):
            for noisy in (False, True):
                rows = [
                    r
                    for r in result.rows
                    if (r.parameter == "friction") == (param == "friction")
                    and name in r.summaries
                    and (r.force_noise > 0.0) == noisy
                ]
                if not rows:
                    continue
                x = np.array(
                    [scale * r.relative_error if param == "payload" else r.value for r in rows]
                )
                med = np.array([r.summaries[name].final_position_error["median"] for r in rows])
                top = np.array([r.summaries[name].final_position_error["max"] for r in rows])
                order = np.argsort(x)
                c = f"C{j}"
                ax.plot(
                    x[order],
                    np.maximum(med[order], 1e-12),
                    markers.get(name, "o") + "-",
                    color=c,
                    mfc="none" if noisy else c,
                    label=name + (" (force noise)" if noisy else ""),
                )
                ax.vlines(x, np.maximum(med, 1e-12), np.maximum(top, 1e-12), color=c, lw=0.8)
        ax.axhline(target, color="k", ls=":", lw=0.8, label=f"target {target:g} m")
        ax.set(xlabel=xlabel, yscale="log", title=f"{param} sweep")
        if param == "friction":
            ax.set_xscale("log", base=2)
        ax.grid(alpha=0.3)
    axs[0].set_ylabel("final position error |X_N - X_T| (m, floored at 1e-12)")
    axs[0].legend(fontsize=7)
    fig.suptitle(f"Execution on perturbed plants ({result.n_moves} moves; median, bar to max)")
    return fig


def plot_kappa_map(
    machine: Machine,
    workspace: WorkspaceConfig,
    kappa_max: float,
    paths: Sequence[tuple[str, np.ndarray]] = (),
    n: int = 301,
) -> Figure:
    """The condition number over the workspace box with the ``kappa_max`` contour.

    Colour: ``log10 kappa`` in the machine's assembly mode; hatched grey: the pocket of the
    other assembly mode (signed ``1/kappa < 0``) and poses out of reach; solid black: the
    ``kappa = kappa_max`` contour (the admissible region's border); dashed: the type-2
    singularity (signed ``1/kappa = 0``). ``paths``: ``(label, (k, 2) poses in m)``, each
    drawn with its start (circle) and goal (square).
    """
    from pkmpipe.machine.workspace import box_grid

    ws = workspace
    pad = 0.05 * max(ws.x_max - ws.x_min, ws.y_max - ws.y_min)
    P = box_grid((ws.x_min - pad, ws.y_min - pad), (ws.x_max + pad, ws.y_max + pad), n)
    reach = machine.reach_margin(P) >= 0.0
    s = np.full(reach.shape, np.nan)
    with np.errstate(divide="ignore", invalid="ignore"):
        s[reach] = machine.inverse_condition_number(P[reach])
    good = np.isfinite(s) & (s > 0.0)
    log_kappa = np.where(good, -np.log10(np.where(good, s, 1.0)), np.nan)
    fig = Figure(figsize=(7.5, 6), layout="constrained")
    ax = fig.subplots()
    X, Y = P[..., 0], P[..., 1]
    vmax = max(2.0, float(np.log10(kappa_max)) + 0.5)
    mesh = ax.pcolormesh(X, Y, log_kappa, shading="auto", cmap="viridis", vmin=0.0, vmax=vmax)
    fig.colorbar(mesh, ax=ax, label="log10 kappa (chosen assembly mode)")
    ax.contourf(X, Y, (~good).astype(float), levels=[0.5, 1.5], colors="0.6", hatches=["//"])
    levels = np.where(np.isfinite(s), s, -1.0)
    ax.contour(X, Y, levels, levels=[0.0], colors="k", linestyles="--", linewidths=0.8)
    ax.contour(X, Y, levels, levels=[1.0 / kappa_max], colors="k", linewidths=1.5)
    box = (ws.x_min, ws.y_min), ws.x_max - ws.x_min, ws.y_max - ws.y_min
    ax.add_patch(Rectangle(*box, fill=False, ec="w", lw=1.5, ls=":"))
    base = getattr(machine, "base_points", None)
    if base is not None:
        ax.plot(base[:, 0], base[:, 1], "k^", ms=7, label="base joints")
    for j, (label, path) in enumerate(paths):
        c = f"C{(j + 1) % 10}"
        ax.plot(path[:, 0], path[:, 1], ".-", color=c, lw=1.2, label=label)
        ax.plot(*path[0], "o", color=c, ms=6)
        ax.plot(*path[-1], "s", color=c, ms=6)
    ax.plot([], [], "k-", label=f"kappa = kappa_max = {kappa_max:g}")
    ax.plot([], [], "k--", lw=0.8, label="type-2 singularity")
    ax.set(
        xlabel="x (m)",
        ylabel="y (m)",
        aspect="equal",
        title=f"{machine.kind}: condition number over the workspace box (dotted)",
    )
    fig.legend(fontsize=7, loc="outside lower center", ncols=3)
    return fig


# --- Gough–Stewart platform (SPEC §12): plain arrays, so any stage can feed them -------------------


def plot_stewart_path(
    machine: Stewart, t: np.ndarray, X: np.ndarray, n_poses: int = 4, title: str = ""
) -> Figure:
    """The platform in 3-D: the whole machine (base, legs and platform at ``n_poses`` samples,
    first and last included) with the centre path; the centre path close up with the platform's
    x axis (solid) and normal (dashed) at those samples; the Euler angles over time.

    ``t`` (N+1,) in s, ``X`` (N+1, 6) in m and rad.
    """
    t, X = np.asarray(t, dtype=float), np.asarray(X, dtype=float)
    fig = Figure(figsize=(16, 5), layout="constrained")
    whole = fig.add_subplot(1, 3, 1, projection="3d")
    close = fig.add_subplot(1, 3, 2, projection="3d")
    b = machine.base_points
    ring = np.r_[np.arange(len(b)), 0]
    picks = np.unique(np.linspace(0, len(X) - 1, max(n_poses, 2)).round().astype(int))
    span = np.ptp(X[:, :3], 0)
    arrow = 0.25 * max(float(span.max()), 1e-3)
    whole.plot(b[ring, 0], b[ring, 1], b[ring, 2], "-", color="k", lw=1.2, label="base")
    for ax in (whole, close):
        ax.plot(X[:, 0], X[:, 1], X[:, 2], ".-", color="k", lw=1.5, ms=4, label="centre path")
    for j, k in enumerate(picks):
        c = f"C{j % 10}"
        P = machine.platform_joints(X[k])
        whole.plot(
            P[ring, 0], P[ring, 1], P[ring, 2], "-", color=c, lw=1.2, label=f"t = {t[k]:.2f} s"
        )
        for i in range(len(b)):
            whole.plot(*np.stack([b[i], P[i]], 1), "-", color=c, lw=0.6, alpha=0.7)
        close.plot(*X[k, :3], "o", color=c, ms=5, label=f"t = {t[k]:.2f} s")
        R = machine.rotation(X[k, 3:])
        for axis, ls in ((0, "-"), (2, "--")):
            close.plot(*np.stack([X[k, :3], X[k, :3] + arrow * R[:, axis]], 1), ls, color=c)
    pts = np.concatenate([b, machine.platform_joints(X[picks]).reshape(-1, 3)])
    whole.set_box_aspect(tuple(np.ptp(pts, 0) + 1e-9))
    whole.set(xlabel="x (m)", ylabel="y (m)", zlabel="z (m)", title=title or "platform and legs")
    whole.legend(fontsize=7, loc="upper left")
    close.set_box_aspect(tuple(np.maximum(span, 0.2 * float(span.max())) + 1e-9))
    close.legend(fontsize=7, loc="upper left")
    close.set(xlabel="x (m)", ylabel="y (m)", zlabel="z (m)", title="centre path (close up)")
    ax2 = fig.add_subplot(1, 3, 3)
    for i, name in enumerate(machine.task_names[machine.angular]):
        ax2.plot(t, np.degrees(X[:, 3 + i]), ".-", label=name)
    ax2.set(xlabel="t (s)", ylabel="Euler angle (deg)", title="orientation (Z-Y-X Euler angles)")
    ax2.grid(alpha=0.3)
    ax2.legend(fontsize=7)
    return fig


def plot_leg_forces(
    t: np.ndarray,
    tau: np.ndarray,
    tau_min: Sequence[float],
    tau_max: Sequence[float],
    tau_end: np.ndarray | None = None,
    title: str = "",
) -> Figure:
    """Leg forces over time against their limits, one panel per leg.

    ``t`` (N+1,) sample times in s; ``tau`` (N, n_act) the force at the start of every period
    (N); ``tau_end`` (N, n_act) at its end, if given (then each period is drawn as a segment from
    one to the other, else as a step); ``tau_min``/``tau_max`` (n_act,) in N.
    """
    t, tau = np.asarray(t, dtype=float), np.asarray(tau, dtype=float)
    n_act = tau.shape[1]
    cols = min(n_act, 3)
    rows = -(-n_act // cols)
    fig = Figure(figsize=(4 * cols, 2.8 * rows), layout="constrained")
    axs = np.atleast_1d(fig.subplots(rows, cols, sharex=True)).ravel()
    end = tau if tau_end is None else np.asarray(tau_end, dtype=float)
    tt = np.stack([t[:-1], t[1:]], -1).reshape(-1)
    for i in range(n_act):
        ax = axs[i]
        ax.plot(tt, np.stack([tau[:, i], end[:, i]], -1).reshape(-1), "-", color=f"C{i}")
        ax.axhline(tau_max[i], color="k", lw=0.8, ls=":", label="limits")
        ax.axhline(tau_min[i], color="k", lw=0.8, ls=":")
        ax.set(xlabel="t (s)", ylabel=f"tau{i + 1} (N)", title=f"leg {i + 1}")
        ax.grid(alpha=0.3)
    for ax in axs[n_act:]:
        ax.set_visible(False)
    axs[0].legend(fontsize=7)
    if title:
        fig.suptitle(title)
    return fig


def plot_periods(
    h: np.ndarray, h_min: float | None = None, h_max: float | None = None, title: str = ""
) -> Figure:
    """Sampling periods ``h`` (N,) in s against the period index and their bounds."""
    h = np.asarray(h, dtype=float)
    fig = Figure(figsize=(6, 3.5), layout="constrained")
    ax = fig.subplots()
    k = np.arange(len(h) + 1)
    ax.stairs(h, k, color="C0", label="h_k")
    for v in (h_min, h_max):
        if v is not None:
            ax.axhline(v, color="k", lw=0.8, ls=":")
    ax.set(
        xlabel="period k", ylabel="h (s)", title=title or f"sampling periods (sum {h.sum():.3f} s)"
    )
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    return fig
