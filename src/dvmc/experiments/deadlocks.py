"""Many randomised trials: how often robots deadlock with and without negotiation (Sec. V-B).

For n = 2, 3, 4 robots in Scenario A, ``trials`` seeded runs each way. A trial *deadlocks* when the
task is not finished within the time cap (no block placed for ``no_progress_timeout_s``, or the
simulated-time cap). Each trial jitters the block layout by up to ±1 cm (seeded) and draws its own
placement-order tie-breaks. Paper: conflicts arise in up to 61.2 % of task pairings; with
negotiation no deadlock was left unresolved.
"""

from __future__ import annotations

from typing import Any

from dvmc.experiments.common import (
    Options,
    markdown_table,
    run_parallel,
    write_csv,
    write_text,
)
from dvmc.experiments.trials import run_trial

TEAM_SIZES = (2, 3, 4)


def tasks(opts: Options, team_sizes=TEAM_SIZES) -> list[dict[str, Any]]:
    out = []
    for n in team_sizes:
        for neg in (False, True):
            for k in range(opts.trials):
                run: dict[str, Any] = {"no_progress_timeout_s": 30.0, "max_time_s": 300.0}
                if opts.horizon_s:
                    run["max_time_s"] = opts.horizon_s
                    run["no_progress_timeout_s"] = min(30.0, opts.horizon_s)
                out.append({
                    "scenario": {"robots": n, "scenario": "A", "seed": opts.seed + k,
                                 "negotiation": neg, "run": run,
                                 "layout": {"jitter_m": 0.01}},
                    "label": {"robots": n, "negotiation": neg, "trial": k},
                })
    return out


def run(opts: Options) -> dict[str, Any]:
    opts.out.mkdir(parents=True, exist_ok=True)
    rows = run_parallel(run_trial, tasks(opts), opts, "deadlock trials")
    write_csv(rows, opts.out / "trials.csv")
    table = []
    summary: dict[str, Any] = {}
    for n in sorted({r["robots"] for r in rows}):
        line = [n]
        for neg in (False, True):
            sel = [r for r in rows if r["robots"] == n and r["negotiation"] == neg]
            dead = sum(bool(r["deadlocked"]) for r in sel)
            frac = dead / len(sel) if sel else float("nan")
            line.append(f"{dead}/{len(sel)} ({100 * frac:.0f} %)")
            summary[f"{n}_robots_{'with' if neg else 'without'}_negotiation"] = frac
        collisions = sum(int(r["collisions"]) for r in rows if r["robots"] == n)
        line.append(collisions)
        table.append(line)
    md = ("# Deadlocks with and without negotiation (Scenario A)\n\n"
          f"{opts.trials} seeded trials per cell; a trial deadlocks when the 16 blocks are not all "
          "placed (no placement for 30 s, or the time cap).\n"
          "Paper (Sec. V-B): conflicts in up to 61.2 % of task pairings without resolution; "
          "no unresolved deadlock with negotiation.\n\n"
          + markdown_table(["robots", "deadlocked without negotiation",
                            "deadlocked with negotiation", "collisions (all trials)"], table))
    write_text(opts.out / "deadlocks.md", md)
    return summary
