"""The run directory's layout: each stage's folder, the files it writes, the command that writes
them (named in every message that asks for a rerun). One home for these names (SPEC §9)."""

from __future__ import annotations

#: Stage folders under ``--run-dir``.
DATASET, CLUSTERS, MODEL, REPORT = "dataset", "clusters", "model", "report"
#: ``DIR/dataset``.
SAMPLES, TRAJECTORIES, TIMINGS = "samples.parquet", "trajectories.parquet", "timings.parquet"
#: ``DIR/clusters``.
CLUSTERS_NPZ, CLUSTERS_JSON = "clusters.npz", "clusters.json"
#: ``DIR/model`` (the planner's files) and its training record.
PLANNER_FILES = ("params.npz", "model.json")
HISTORY_JSON, METRICS_JSON = "history.json", "metrics.json"
#: ``DIR/report``.
REPORT_MD = "report.md"
#: The commands that write each stage.
GENERATE_CMD, CLUSTER_CMD, TRAIN_CMD, EVALUATE_CMD = (
    "pkm generate",
    "pkm cluster",
    "pkm train",
    "pkm evaluate",
)
