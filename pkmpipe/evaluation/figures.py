"""Figures: each function takes result objects and returns a matplotlib ``Figure`` (units on axes)."""

from __future__ import annotations

import io
from collections.abc import Sequence

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from pkmpipe.config import Config
from pkmpipe.result import PlanResult, Trajectory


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


def _steps(tr: Trajectory) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Piecewise-constant force plots: times ``(2N,)``, forces ``(2N, 2)`` at both period ends."""
    t = tr.t
    tt = np.stack([t[:-1], t[1:]], -1).reshape(-1)
    tau = np.stack([tr.tau_start, tr.tau_end], 1).reshape(-1, 2)
    return tt, tau, t


def plot_plan(
    result: PlanResult,
    config: Config,
    title: str = "",
    others: Sequence[tuple[str, PlanResult]] = (),
) -> Figure:
    """Paper Fig. 6–7 panels: x(t), y(t), periods, forces against their limits, cumulative
    energy; the initial guess (dashed) beside the optimum; ``others`` adds labelled results."""
    fig = Figure(figsize=(11, 7.5), layout="constrained")
    axs = fig.subplots(2, 3)
    runs: list[tuple[str, Trajectory, str]] = [
        ("initial guess", result.initial, "--"),
        ("ALD optimum", result.trajectory, "-"),
    ]
    runs += [(label, r.trajectory, ":") for label, r in others]
    for label, tr, ls in runs:
        axs[0, 0].plot(tr.t, tr.X[:, 0], ls, marker=".", label=label)
        axs[0, 1].plot(tr.t, tr.X[:, 1], ls, marker=".", label=label)
        axs[0, 2].step(tr.t[:-1], tr.h, ls, where="post", label=label)
        t, E = _energy_rate(tr, config)
        axs[1, 2].plot(t, E, ls, label=label)
    tt, tau, _ = _steps(result.trajectory)
    lim = config.limits
    for i, (ax, c) in enumerate(zip(axs[1, :2], ("C0", "C1"), strict=True)):
        ax.plot(tt, tau[:, i], "-", color=c, label=f"tau{i + 1} (ALD)")
        tti, taui, _ = _steps(result.initial)
        ax.plot(tti, taui[:, i], "--", color="gray", label=f"tau{i + 1} (initial)")
        ax.axhline(lim.tau_max[i], color="k", lw=0.8, ls=":")
        ax.axhline(lim.tau_min[i], color="k", lw=0.8, ls=":", label="limits")
        ax.set(xlabel="t (s)", ylabel=f"tau{i + 1} (N)", title=f"actuator {i + 1} force")
        ax.legend(fontsize=7)
    axs[0, 0].set(xlabel="t (s)", ylabel="x (m)", title="EE x")
    axs[0, 1].set(xlabel="t (s)", ylabel="y (m)", title="EE y")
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
    """EE paths in the workspace (m), with passages where the problems have them."""
    fig = Figure(figsize=(6, 4.5), layout="constrained")
    ax = fig.subplots()
    ws = config.workspace
    ax.add_patch(
        Rectangle(
            (ws.x_min, ws.y_min), ws.x_max - ws.x_min, ws.y_max - ws.y_min, fill=False, ls=":"
        )
    )
    for label, r in results:
        X = r.trajectory.X
        ax.plot(X[:, 0], X[:, 1], ".-", label=label)
    ax.set(xlabel="x (m)", ylabel="y (m)", title=title or "EE path", aspect="equal")
    ax.legend(fontsize=7)
    return fig
