"""The ``dvmc`` command.

    dvmc run [SCENARIO.toml] [--robots N] [--scenario A|B|checkerboard] [--seed S] [--out DIR]
             [--no-negotiation] [--preset slow|medium|fast] [--max-time S] [--profile dvmc|paper]
    dvmc demo [--out DIR]             the two-robot task, its figures and its report page
    dvmc experiment NAME [...]        a paper experiment (see ``dvmc experiment --help``)
    dvmc report DIR                   one HTML page with every table and figure of DIR

Exit status: 0 on success (also for a run that deadlocked: that is a result), 2 for bad input
(the message names the field), 1 for an unexpected failure.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import Any

from dvmc.errors import DvmcError

log = logging.getLogger("dvmc")


def _progress_bar(total_s: float, desc: str, world=None):
    """A bar in simulated time up to the run's cap, with the blocks placed so far."""
    from tqdm import tqdm

    bar = tqdm(total=round(total_s), desc=desc, unit="sim s", leave=False,
               bar_format="{l_bar}{bar}| {n:.0f}/{total_fmt} sim s (cap) "
                          "[{elapsed}] {postfix}")

    def update(t: float) -> None:
        bar.n = min(round(t), bar.total)
        if world is not None:
            bar.set_postfix_str(f"{int((world.block_cell >= 0).sum())}/"
                                f"{world.layout.n_blocks} blocks", refresh=False)
        bar.refresh()

    return bar, update


def _scenario_from_args(args: argparse.Namespace):
    from dvmc.sim.scenario import scenario_from_options

    return scenario_from_options(
        args.scenario_file, robots=args.robots, scenario=args.scenario, seed=args.seed,
        preset=args.preset, negotiation=not args.no_negotiation, humans=args.humans,
        max_time_s=args.max_time, profile=args.profile, freeze=getattr(args, "freeze", ()),
    )


def summary_table(summary: dict[str, Any]) -> str:
    keys = ("completion_time_s", "blocks_placed", "deadlocked", "deadlock_reason", "collisions",
            "contacts", "d_min_rr_m", "d_min_rr_body_m", "d_min_rh_m", "d_min_rh_body_m",
            "t_below_sp_s", "priority_counts", "negotiations",
            "sim_time_s", "wall_time_s", "realtime_factor")
    rows = [(k, summary[k]) for k in keys if k in summary]
    w = max(len(k) for k, _ in rows)
    return "\n".join(f"  {k:<{w}}  {v}" for k, v in rows)


def _simulate(sc, desc: str, out: Path):
    """Run ``sc`` with a progress bar in simulated time; write its outputs into ``out``.
    Returns the run result and its summary dict."""
    from dvmc.sim import World, summary_dict, write_outputs

    world = World(sc)
    bar, update = _progress_bar(sc.run.max_time_s, desc, world)
    try:
        res = world.run(progress=update)
    finally:
        bar.close()
    write_outputs(res, out)
    return res, summary_dict(res)


def cmd_run(args: argparse.Namespace) -> int:

    sc = _scenario_from_args(args)
    out = Path(args.out)
    res, summary = _simulate(sc, f"{sc.n_robots} robot(s), scenario {sc.scenario}", out)
    if args.figures:
        _figures(out)
    print(f"run finished: {res.blocks_placed}/{sc.layout.n_blocks} blocks placed"
          f"{' (DEADLOCKED: ' + res.deadlock_reason + ')' if res.deadlocked else ''}")
    print(summary_table(summary))
    print(f"outputs written to {out}/")
    return 0


def _figures(run_dir: Path) -> list[Path]:
    try:
        from dvmc import plots
    except ImportError:  # pragma: no cover
        return []
    return list(plots.make_run_figures(run_dir))


def cmd_demo(args: argparse.Namespace) -> int:
    """The main job: two robots place all 16 blocks; figures, animation and a report page."""
    from dvmc.sim import default_scenario

    sc = default_scenario(robots=2, scenario="A", seed=args.seed)
    out = Path(args.out)
    print(f"dvmc demo: {sc.n_robots} UR5s place {sc.layout.n_blocks} blocks (scenario A, "
          f"'{sc.preset}' parameters of the paper's Table II, seed {sc.seed})")
    res, summary = _simulate(sc, "simulating", out)
    print(summary_table(summary))
    try:
        from dvmc import plots, report
    except ImportError:
        print(f"outputs written to {out}/")
        return 0
    _figures(out)
    plots.animate_top_view(out)
    page = report.build_report(out)
    print(f"outputs written to {out}/  —  open {page}")
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from dvmc import report

    page = report.build_report(Path(args.dir), make_figures=True)
    print(f"report written to {page}")
    return 0


def cmd_experiment(args: argparse.Namespace) -> int:
    from dvmc import experiments

    return experiments.main(args)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="dvmc",
        description="Distributed virtual model control of robots and humans sharing one "
                    "workspace (Zhang et al.): simulate, reproduce the paper, run distributed.")
    p.add_argument("-v", "--verbose", action="store_true", help="log at INFO level")
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("run", help="simulate the block-placement task")
    r.add_argument("scenario_file", nargs="?", help="scenario TOML (see dvmc.sim.scenario)")
    r.add_argument("--robots", type=int, default=2, help="number of UR5s, 1-4 (default 2)")
    r.add_argument("--scenario", default="A", choices=("A", "B", "checkerboard"))
    r.add_argument("--seed", type=int, default=None)
    r.add_argument("--preset", default="medium", help="slow | medium | fast | scalability")
    r.add_argument("--humans", type=int, default=0, help="number of simulated humans")
    r.add_argument("--no-negotiation", action="store_true", help="turn stall negotiation off")
    r.add_argument("--max-time", type=float, default=None, help="simulated-time cap [s]")
    r.add_argument("--freeze", action="append", default=[], metavar="ID@T",
                   help="freeze robot ID at simulated time T [s]: its arm holds, its agent "
                        "stops (repeatable; adds to the file's [[freeze]] tables)")
    r.add_argument("--profile", default=None, choices=("dvmc", "paper"),
                   help="dvmc's defaults or the paper's rules where they differ (default: the "
                        "scenario file's, else dvmc; see docs/paper-map.md)")
    r.add_argument("--out", default="results/run", help="output folder")
    r.add_argument("--no-figures", dest="figures", action="store_false")
    r.set_defaults(func=cmd_run)

    d = sub.add_parser("demo", help="two robots place all 16 blocks; figures and report page")
    d.add_argument("--out", default="results/demo")
    d.add_argument("--seed", type=int, default=0)
    d.set_defaults(func=cmd_demo)

    rep = sub.add_parser("report", help="assemble one HTML page from a results folder")
    rep.add_argument("dir")
    rep.set_defaults(func=cmd_report)

    from dvmc.runtime.cli import add_runtime_commands

    add_runtime_commands(sub)  # dvmc agent / world / launch (multi-process runtime, Zenoh)

    try:
        from dvmc import experiments
    except ImportError:  # pragma: no cover
        experiments = None
    if experiments is not None:
        e = sub.add_parser("experiment", help="reproduce an experiment of the paper")
        experiments.add_arguments(e)
        e.set_defaults(func=cmd_experiment)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except DvmcError as exc:
        print(f"dvmc: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # pragma: no cover
        print("dvmc: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())


__all__ = ["build_parser", "main", "summary_table"]
