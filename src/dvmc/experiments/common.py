"""Shared machinery of the experiments: parallel trials, tables, paper reference values."""

from __future__ import annotations

import csv
import json
import logging
import math
import os
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Options:
    """Command-line options shared by every experiment."""

    out: Path
    trials: int = 5
    seed: int = 0
    jobs: int = 0            # 0: all cores
    horizon_s: float | None = None   # cap on simulated time per trial (smoke runs)
    progress: bool = True
    profile: str = "paper"   # the paper's rules, or "dvmc" (dvmc.sim.scenario.PROFILES)

    def scenario(self, **data: Any) -> dict[str, Any]:
        """A scenario dict under this profile (a ``profile`` key in ``data`` wins)."""
        return {"profile": self.profile, **data}

    def heading(self, title: str) -> str:
        """The Markdown title of an experiment's table, naming the profile that produced it."""
        return f"# {title}\n\nProfile: `{self.profile}` (docs/paper-map.md).\n\n"

    @property
    def n_jobs(self) -> int:
        return self.jobs if self.jobs > 0 else (os.cpu_count() or 1)


def run_parallel(
    fn: Callable[[dict[str, Any]], dict[str, Any]],
    tasks: Sequence[dict[str, Any]],
    opts: Options,
    desc: str,
) -> list[dict[str, Any]]:
    """Run ``fn(task)`` for every task, in parallel across processes, with a progress bar.

    Results come back in the order of ``tasks`` (each is a flat dict: a CSV row).
    """
    from tqdm import tqdm

    results: list[dict[str, Any] | None] = [None] * len(tasks)
    bar = tqdm(total=len(tasks), desc=desc, unit="trial", disable=not opts.progress)
    if opts.n_jobs == 1 or len(tasks) == 1:
        for i, t in enumerate(tasks):
            results[i] = fn(t)
            bar.update()
    else:
        with ProcessPoolExecutor(max_workers=min(opts.n_jobs, len(tasks))) as ex:
            futs = {ex.submit(fn, t): i for i, t in enumerate(tasks)}
            for f in as_completed(futs):
                results[futs[f]] = f.result()
                bar.update()
    bar.close()
    return [r for r in results if r is not None]


def write_csv(rows: list[dict[str, Any]], path: Path) -> Path:
    keys: list[str] = []
    for r in rows:
        for k in r:
            if k not in keys:
                keys.append(k)
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: (json.dumps(v) if isinstance(v, dict | list) else v)
                        for k, v in r.items()})
    return path


def mean_std(values: Iterable[float | None]) -> tuple[float, float, int]:
    v = np.array([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if v.size == 0:
        return math.nan, math.nan, 0
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else 0.0, int(v.size)


def fmt_ms(m: float, s: float, n: int, scale: float = 1.0, digits: int = 1) -> str:
    if n == 0 or not math.isfinite(m):
        return "—"
    return f"{m * scale:.{digits}f} ± {s * scale:.{digits}f}"


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    for r in rows:
        lines.append("| " + " | ".join(str(x) for x in r) + " |")
    return "\n".join(lines) + "\n"


def write_text(path: Path, text: str) -> Path:
    path.write_text(text)
    return path
