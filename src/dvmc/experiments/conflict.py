"""The paper's conflict experiment (Section V-C, Fig. 5 and 6).

Two robots facing each other carry one block each along straight-line paths that cross over the
grid (``dvmc/configs/conflict.toml``). Without negotiation the goal and avoidance forces balance
near the crossing, the stall persists and the two-block task is not done after 150 s; with
negotiation a stall is detected (ρ > 4 N), one robot is prioritised and both finish.
"""

from __future__ import annotations

import json
from dataclasses import replace
from importlib import resources
from typing import Any

import numpy as np

from dvmc.events import EventKind, Origin
from dvmc.experiments.common import Options, markdown_table, write_text
from dvmc.sim import make_world, write_outputs
from dvmc.sim.scenario import scenario_from_options


def conflict_scenario(profile: str | None = None):
    """``dvmc/configs/conflict.toml``, under ``profile`` if given (else the file's)."""
    path = resources.files("dvmc").joinpath("configs/conflict.toml")
    with resources.as_file(path) as p:
        return scenario_from_options(p, profile=profile)


def run(opts: Options) -> dict[str, Any]:
    from dvmc import plots

    opts.out.mkdir(parents=True, exist_ok=True)
    base = conflict_scenario(opts.profile)
    if opts.horizon_s:
        base = replace(base, run=replace(base.run, max_time_s=opts.horizon_s,
                                         no_progress_timeout_s=opts.horizon_s))
    rows = []
    summary: dict[str, Any] = {}
    for neg in (False, True):
        sc = replace(base, negotiation=neg, seed=opts.seed)
        res = make_world(sc, world=opts.world).run()
        d = opts.out / ("with_negotiation" if neg else "without_negotiation")
        write_outputs(res, d)
        s = json.loads((d / "summary.json").read_text())
        rho = res.series["rho"]
        stall_t = None
        above = np.all(rho > sc.negotiation_params.rho_threshold, axis=1)
        if above.any():
            stall_t = float(res.series["t"][int(np.argmax(above))])
        neg_events = [e for e in res.events if e.is_(EventKind.NEGOTIATION, Origin.AGENT)]
        first = neg_events[0].info if neg_events else None
        rows.append([
            "on" if neg else "off", s["blocks_placed"], s["completion_time_s"] or "not done",
            f"{res.t_end:.1f}", "—" if stall_t is None else f"{stall_t:.2f}",
            "—" if first is None else f"{first['t']:.2f} (robot {first['winner']})",
            s["collisions"],
        ])
        summary["with" if neg else "without"] = s
        plots.plot_timeline(d)
        plots.plot_stall(d)
        t_forces = res.t_end - 0.1 if not neg else (first["t"] if first else res.t_end / 2)
        plots.plot_forces_at(d, t_forces)
        plots.plot_top_view(d)
    md = (opts.heading("Conflict resolution (paper Fig. 5/6)")
          + "Two robots carry blocks along crossing straight-line paths. Paper: without "
          "negotiation the motion stalls after ~25 s and the task is not done after 150 s; with "
          "negotiation the stall is detected and resolved (robot 1 prioritised at ~10 s).\n\n"
          + markdown_table(["negotiation", "blocks placed", "completion [s]", "run length [s]",
                            "both robots ρ > 4 N from [s]", "first priority at [s]",
                            "collisions"], rows))
    write_text(opts.out / "conflict.md", md)
    return summary
