"""The combinatorial enumeration of Section V-C: how often straight block-to-cell paths cross.

n robots each take a distinct random block to a distinct random cell; the probability that at
least two of the n straight paths intersect (xy plane). Exhaustive for n = 2, 3; Monte Carlo for
n = 4. Paper (its own layout): 28.4 % for two robots, 61.2 % for three.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dvmc.experiments.common import Options, markdown_table, write_csv, write_text
from dvmc.metrics import intersection_probability
from dvmc.task import Layout

PAPER = {2: 0.284, 3: 0.612}


def run(opts: Options) -> dict[str, Any]:
    opts.out.mkdir(parents=True, exist_ok=True)
    lay = Layout.paper_default()
    rng = np.random.default_rng(opts.seed)
    rows, table = [], []
    for n in (2, 3, 4):
        r = intersection_probability(lay.blocks, lay.cell_centers(), n, rng=rng,
                                     exhaustive_limit=20_000_000)
        rows.append({"robots": n, "probability": r.probability, "method": r.method,
                     "stderr": r.stderr, "paper": PAPER.get(n)})
        paper = f"{100 * PAPER[n]:.1f} %" if n in PAPER else "higher (not given)"
        err = f" ± {100 * r.stderr:.2f}" if r.stderr else ""
        table.append([n, f"{100 * r.probability:.1f} %{err}", r.method, paper])
    write_csv(rows, opts.out / "intersections.csv")
    md = (opts.heading("Probability that straight transfer paths intersect (Sec. V-C)")
          + "Our layout: 16 blocks on a ring 0.19 m from the grid centre, 4 per side; 4×4 grid of "
          "6 cm cells. The paper's layout (its Fig. 1) is not given numerically, so the values "
          "differ; the growth with team size is the point.\n\n"
          + markdown_table(["robots", "ours", "method", "paper"], table))
    write_text(opts.out / "intersections.md", md)
    return {str(r["robots"]): r["probability"] for r in rows}
