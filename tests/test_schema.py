"""The data set's table schemas (SPEC §9) and the rows made from a planner result.

The result is built by hand (N = 3), and the joint columns are recomputed here from the SPEC
formulas (``y_i = y + sqrt(L² - a_i²)``, ``q̇ = [[p, 1], [q, 1]] Ẋ``), not with the package's
kinematics.
"""

from __future__ import annotations

import math

import numpy as np
import pyarrow as pa
import pytest

from pkmpipe.config import MachineConfig
from pkmpipe.dataset.schema import (
    SAMPLES_SCHEMA,
    TIMINGS_SCHEMA,
    TRAJECTORIES_SCHEMA,
    check_schema,
    samples_table,
    timings_table,
    trajectories_table,
    trajectory_row,
)
from pkmpipe.exceptions import DataError
from pkmpipe.machine.biglide import Biglide
from pkmpipe.result import PlanResult, Status, Trajectory

SAMPLE_COLUMNS = [
    "traj_id",
    "k",
    "split",
    "t",
    "x",
    "y",
    "xd",
    "yd",
    "ax",
    "ay",
    "tau1",
    "tau2",
    "tau1_end",
    "tau2_end",
    "h",
    "q1",
    "q2",
    "q1d",
    "q2d",
    "kappa",
]
TRAJECTORY_COLUMNS = [
    "traj_id",
    "split",
    "x0",
    "y0",
    "xT",
    "yT",
    "status",
    "cost",
    "cost_energy",
    "cost_kinetic",
    "cost_time",
    "tf",
    "max_violation",
    "n_outer",
    "n_inner",
]


def hand_result(status: Status = Status.CONVERGED) -> PlanResult:
    h = np.array([0.5, 0.25, 0.7])
    v = np.array([[0.1, -0.2], [0.0, 0.05], [-0.1, 0.15]])
    X = np.array([[-0.2, -1.1], [-0.15, -1.12], [-0.1, -1.2], [0.0, -1.3]])
    Xd = np.array([[0.0, 0.0], [0.05, -0.1], [0.05, -0.09], [0.0, 0.0]])
    tau_s = np.array([[10.0, -20.0], [3.0, 4.0], [-5.0, 6.0]])
    tau_e = tau_s + 0.5
    kappa = np.array([4.0, 4.1, 4.2, 4.3])
    tr = Trajectory(h=h, v=v, X=X, Xd=Xd, tau_start=tau_s, tau_end=tau_e, kappa=kappa)
    return PlanResult(
        status=status,
        trajectory=tr,
        initial=tr,
        cost=3.5,
        cost_energy=1.0,
        cost_kinetic=0.5,
        cost_time=2.0,
        max_violation=1e-9,
        violations={"force": 0.0},
        active={"period": 1, "velocity": 2},
        kkt_residual=1e-8,
        n_outer=7,
        n_inner=42,
        cpu_seconds=0.3,
    )


def test_schemas_are_the_spec_columns_and_types() -> None:
    assert SAMPLES_SCHEMA.names == SAMPLE_COLUMNS
    assert SAMPLES_SCHEMA.field("traj_id").type == pa.int32()
    assert SAMPLES_SCHEMA.field("k").type == pa.int16()
    assert SAMPLES_SCHEMA.field("split").type == pa.string()
    assert all(SAMPLES_SCHEMA.field(c).type == pa.float64() for c in SAMPLE_COLUMNS[3:])
    assert TRAJECTORIES_SCHEMA.names == TRAJECTORY_COLUMNS
    types = {f.name: f.type for f in TRAJECTORIES_SCHEMA}
    assert types["traj_id"] == pa.int32()
    assert types["split"] == types["status"] == pa.string()
    assert types["n_outer"] == types["n_inner"] == pa.int32()
    assert all(types[c] == pa.float64() for c in TRAJECTORY_COLUMNS[2:6] + TRAJECTORY_COLUMNS[7:13])
    assert TIMINGS_SCHEMA.names == ["traj_id", "solve_seconds"]


def test_samples_table_by_hand(machine: MachineConfig) -> None:
    res = hand_result()
    table = samples_table(res, 12, "test", machine)
    assert table.schema.equals(SAMPLES_SCHEMA)
    assert table.num_rows == 3
    d = table.to_pydict()
    assert d["traj_id"] == [12, 12, 12]
    assert d["k"] == [0, 1, 2]
    assert d["split"] == ["test"] * 3
    np.testing.assert_array_equal(d["t"], [0.0, 0.5, 0.75])  # time at the start of period k
    tr = res.trajectory
    np.testing.assert_array_equal(d["x"], tr.X[:3, 0])
    np.testing.assert_array_equal(d["yd"], tr.Xd[:3, 1])
    np.testing.assert_array_equal(d["ax"], tr.v[:, 0])
    np.testing.assert_array_equal(d["ay"], tr.v[:, 1])
    np.testing.assert_array_equal(d["tau1"], tr.tau_start[:, 0])
    np.testing.assert_array_equal(d["tau2_end"], tr.tau_end[:, 1])
    np.testing.assert_array_equal(d["h"], tr.h)
    np.testing.assert_array_equal(d["kappa"], tr.kappa[:3])
    L, R, r = machine.L, machine.R, machine.r
    for k in range(3):
        x, y = tr.X[k]
        a1, a2 = x + r - R, x - r + R
        s1, s2 = math.sqrt(L**2 - a1**2), math.sqrt(L**2 - a2**2)
        assert d["q1"][k] == pytest.approx(y + s1, abs=1e-14)
        assert d["q2"][k] == pytest.approx(y + s2, abs=1e-14)
        p, q = -a1 / s1, -a2 / s2
        xd, yd = tr.Xd[k]
        assert d["q1d"][k] == pytest.approx(p * xd + yd, abs=1e-14)
        assert d["q2d"][k] == pytest.approx(q * xd + yd, abs=1e-14)


def test_samples_table_of_a_failed_solve_is_nan_rows(machine: MachineConfig) -> None:
    table = samples_table(None, 3, "train", machine, N=4)
    assert table.schema.equals(SAMPLES_SCHEMA)
    assert table.column("k").to_pylist() == [0, 1, 2, 3]
    assert all(np.isnan(table.column(c).to_numpy()).all() for c in SAMPLE_COLUMNS[3:])
    with pytest.raises(ValueError, match="needs N"):
        samples_table(None, 3, "train", machine)


def test_trajectory_rows_and_table() -> None:
    row = trajectory_row(
        hand_result(Status.MAX_ITER), 5, "check", (-0.2, -1.1), np.array([0.0, -1.3]), Biglide()
    )
    assert list(row) == TRAJECTORY_COLUMNS
    assert row["status"] == "max_iter"
    assert row["tf"] == pytest.approx(1.45)
    assert (row["n_outer"], row["n_inner"]) == (7, 42)
    err = trajectory_row(None, 6, "train", (0.0, -1.0), (0.5, -1.5), Biglide())
    assert err["status"] == "error"
    assert math.isnan(err["cost"])
    assert math.isnan(err["tf"])
    assert (err["n_outer"], err["n_inner"]) == (0, 0)
    table = trajectories_table([row, err], Biglide())
    assert table.schema.equals(TRAJECTORIES_SCHEMA)
    assert table.column("status").to_pylist() == ["max_iter", "error"]
    timings = timings_table([5, 6], [0.25, 1.5])
    assert timings.schema.equals(TIMINGS_SCHEMA)


def test_check_schema_names_the_difference(machine: MachineConfig) -> None:
    table = samples_table(hand_result(), 0, "train", machine)
    check_schema(table, SAMPLES_SCHEMA, "samples")
    with pytest.raises(DataError, match=r"samples: columns .* differ from the expected"):
        check_schema(table.drop_columns(["kappa"]), SAMPLES_SCHEMA, "samples")
