"""One simulated trial as a picklable function (for process pools)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from dvmc.sim import make_world, scenario_from_dict, summary_dict, write_outputs


def run_trial(task: dict[str, Any]) -> dict[str, Any]:
    """Run the scenario ``task["scenario"]`` (a scenario dict); return a flat result row.

    ``task["label"]`` (a dict) is copied into the row; ``task["out"]``, if given, receives the
    run's files; ``task["world"]`` chooses the world backend (default: the scenario's).
    """
    sc = scenario_from_dict(task["scenario"], source=task.get("source", "experiment"))
    res = make_world(sc, world=task.get("world")).run()
    s = summary_dict(res)
    if task.get("out"):
        write_outputs(res, Path(task["out"]))
    row: dict[str, Any] = dict(task.get("label", {}))
    for k in ("world", "seed", "robots", "scenario", "negotiation_enabled", "completion_time_s",
              "blocks_placed", "blocks_total", "deadlocked", "deadlock_reason", "collisions",
              "d_min_rr_m", "d_min_rh_m", "t_below_sp_s", "mean_sep_rr_m", "t_cross_s",
              "t_nm_s", "negotiations", "priority_counts", "double_takes", "sim_time_s",
              "wall_time_s", "profile", "human_rests", "d_min_rh_true_m", "d_min_rh_tracked_m"):
        if k in s:
            row[k] = s[k]
    return row
