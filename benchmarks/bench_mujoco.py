"""Speed of the two-robot MuJoCo workcell, without video (issue 13 §3: ≥ 10× real time on one
core).

Runs the two-robot task in the MuJoCo world (Scenario A, "Medium" parameters, 500 Hz control,
one ``mj_step`` of 2 ms per cycle, every robot an agent on the in-process bus) for a fixed
simulated horizon, several times, and prints the median and p99 of the **CPU time per 2 ms
cycle** (this thread's CPU time: every agent's control step, the actuator references, ``mj_step``,
and on every 5th cycle the physical sampling: contacts, blocks, gripper readings), the real-time
factor that CPU time gives (2 ms / mean cycle) and the whole run's simulated time over its
process CPU time (logging included). CPU time, not wall time, because this machine is shared:
the wall-clock factor is printed too and is lower when other tenants load the cores.

    .venv/bin/python benchmarks/bench_mujoco.py [--robots 2] [--horizon 20] [--repeats 3]
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from dvmc.sim import default_scenario, make_world


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--robots", type=int, default=2)
    ap.add_argument("--horizon", type=float, default=20.0, help="simulated seconds per repeat")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()

    def scenario(seed: int, horizon: float):
        sc = default_scenario(robots=args.robots, seed=seed, max_time_s=horizon)
        return dataclasses.replace(sc, world="mujoco")

    make_world(scenario(99, 0.5)).run()  # warm-up: compiled kernels, MuJoCo model build
    cycle_us, cpu_factors, wall_factors = [], [], []
    for k in range(args.repeats):
        world = make_world(scenario(k, args.horizon))
        per: list[int] = []
        pending = [0]
        step, sample = world.step, world._sample_physics

        def timed_step(step=step, per=per, pending=pending) -> None:
            c0 = time.thread_time_ns()
            step()
            per.append(time.thread_time_ns() - c0 + pending[0])
            pending[0] = 0

        def timed_sample(dt_check, sample=sample, per=per) -> None:
            c0 = time.thread_time_ns()
            sample(dt_check)
            per[-1] += time.thread_time_ns() - c0  # belongs to the cycle just stepped

        world.step = timed_step
        world._sample_physics = timed_sample
        w0, c0 = time.perf_counter(), time.process_time()
        res = world.run()
        cpu, wall = time.process_time() - c0, time.perf_counter() - w0
        cpu_factors.append(res.t_end / cpu)
        wall_factors.append(res.t_end / wall)
        cycle_us.extend(np.asarray(per) / 1e3)
    c = np.asarray(cycle_us)
    dt_us = 2000.0
    print(f"MuJoCo workcell, {args.robots} robots, scenario A, 500 Hz, no video, "
          f"{args.repeats} x {args.horizon:g} simulated s")
    print(f"  CPU time per 2 ms cycle (agents + actuators + mj_step + sampling): "
          f"median {np.median(c):.0f} us  p99 {np.percentile(c, 99):.0f} us  "
          f"mean {c.mean():.0f} us -> {dt_us / c.mean():.1f}x real time on one core")
    print(f"  whole run, simulated s / process CPU s: median {np.median(cpu_factors):.1f}x "
          f"(min {min(cpu_factors):.1f}x); wall clock: median {np.median(wall_factors):.1f}x")


if __name__ == "__main__":
    main()
