"""CPU per agent process of the distributed runtime at 500 Hz (real time), 4 robots by default.

Runs ``dvmc launch --robots N --mode realtime --max-time T`` (the world and N agent processes
on this machine, Zenoh on loopback) and prints, per agent, from the agents' own reports in the
run's ``summary.json``: CPU time / wall time of its control loop (``time.process_time``: every
thread of the process, Zenoh's included), control cycles, overruns (cycles whose compute took
longer than dt = 2 ms), deadlines missed by more than one cycle, and the cycle compute time
p50 / p99 / max. The same for the world. ``--mode lockstep`` measures the lockstep run instead
(there the processes run as fast as they can, so CPU % is not a 500 Hz figure; the achieved
real-time factor is printed).

``--view`` runs the same launch twice, without and then with ``--view`` (the world shows itself
live in the browser through its own viewer process, ``dvmc.sim.live``), and prints both tables
and the live view's frames shown and display rate: does the live view slow the control loop?

Run: ``python benchmarks/bench_runtime_cpu.py [--robots 4] [--seconds 10] [--mode realtime]
[--view]``.
The run is bounded by ``--timeout`` wall seconds; every process is stopped at the end.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robots", type=int, default=4)
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated time [s]")
    ap.add_argument("--mode", default="realtime", choices=("realtime", "lockstep"))
    ap.add_argument("--scenario", default="A")
    ap.add_argument("--timeout", type=float, default=300.0, help="bound of the run [s]")
    ap.add_argument("--view", action="store_true",
                    help="run it without and with the live 3D view and compare")
    args = ap.parse_args()

    for view in ((False, True) if args.view else (False,)):
        s, wall = one_launch(args, view)
        report(args, s, wall, view)


def one_launch(args: argparse.Namespace, view: bool) -> tuple[dict, float]:
    """One bounded ``dvmc launch``; returns its summary and the wall time with start-up. With
    ``view`` the launcher serves the replay after the run until SIGINT: it gets one then."""
    with tempfile.TemporaryDirectory(prefix="dvmc-bench-cpu-") as tmp:
        out = Path(tmp) / "run"
        cmd = [sys.executable, "-m", "dvmc.cli", "launch", "--robots", str(args.robots),
               "--scenario", args.scenario, "--mode", args.mode, "--max-time",
               str(args.seconds), "--out", str(out), "--timeout", str(args.timeout)]
        if view:
            cmd += ["--view", "--view-port", "0"]
        t0 = time.monotonic()
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                start_new_session=True, text=True)
        lines: list[str] = []
        try:
            assert proc.stdout is not None
            deadline = t0 + args.timeout + 60
            for line in proc.stdout:
                lines.append(line)
                if line.startswith("replay of"):  # the run is over; the replay is served
                    wall = time.monotonic() - t0
                    proc.send_signal(signal.SIGINT)
                if time.monotonic() > deadline:
                    break
            proc.wait(timeout=60)
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=10)
        if not view:
            wall = time.monotonic() - t0
        if proc.returncode != 0:
            print("".join(lines))
            raise SystemExit(f"dvmc launch failed with {proc.returncode}")
        return json.loads((out / "summary.json").read_text()), wall


def report(args: argparse.Namespace, s: dict, wall: float, view: bool) -> None:
    rt = s["runtime"]
    print(f"dvmc launch{' --view' if view else ''}: {args.robots} robots, {rt['mode']}, "
          f"{s['sim_time_s']:.1f} sim s in "
          f"{s['wall_time_s']:.1f} s of world loop (real-time factor {s['realtime_factor']:.2f}; "
          f"{wall:.1f} s with start-up), {os.cpu_count()} CPUs")
    head = (f"  {'process':<9} {'CPU %':>7} {'cycles':>7} {'overruns':>8} {'missed':>6} "
            f"{'p50 ms':>7} {'p99 ms':>7} {'max ms':>7}")
    print(head)

    def row(name: str, a: dict) -> None:
        print(f"  {name:<9} {a.get('cpu_percent', float('nan')):>7.1f} {a.get('cycles', 0):>7d} "
              f"{a.get('overruns', 0):>8d} {a.get('missed_deadlines', 0):>6d} "
              f"{a.get('cycle_ms_p50', float('nan')):>7.3f} "
              f"{a.get('cycle_ms_p99', float('nan')):>7.3f} "
              f"{a.get('cycle_ms_max', float('nan')):>7.3f}")

    cpus = []
    for name, a in sorted(rt["agents"].items()):
        row(name, a)
        if a.get("cpu_percent") is not None:
            cpus.append(a["cpu_percent"])
    row("world", rt["world"])
    if cpus:
        cpus.sort()
        print(f"  agents: CPU per agent median {cpus[len(cpus) // 2]:.1f} %, max {cpus[-1]:.1f} % "
              f"of one core")
    lv = rt.get("live_view")
    if lv is not None:
        print(f"  live view: {lv['frames_shown']} frames shown at {lv['display_hz']} Hz "
              f"(asked {lv['rate_hz']} Hz)")

if __name__ == "__main__":
    main()
