"""Per-cycle cost of one robot's control cycle (issue: core, section 5).

One cycle = the forces on the robot's 12 body points from 36 foreign points (three other robots)
plus the goal, attitude and table springs, and one virtual-robot step (Pinocchio ABA), i.e.
``VMController.step``. Prints median and p99 over many cycles.

    .venv/bin/python benchmarks/bench_control_cycle.py
"""

from __future__ import annotations

import time

import numpy as np

from dvmc.controller import ControllerParams, Observation, VMController
from dvmc.robot import Q_HOME, UR5Model


def main(n: int = 20000) -> None:
    rng = np.random.default_rng(0)
    model = UR5Model()
    ctrl = VMController(model, Q_HOME, ControllerParams())
    ctrl.set_target(np.array([0.45, 0.1, 0.1]), 0.0)
    foreign = rng.uniform([0.2, -0.3, 0.0], [0.7, 0.3, 0.5], size=(36, 3))
    samples = np.empty(n)
    t = 0.0
    dt = 0.002
    for i in range(n):
        obs = Observation(q_measured=ctrl.virtual.q, robot_points=foreign)
        t0 = time.perf_counter_ns()
        ctrl.step(obs, t, dt)
        samples[i] = time.perf_counter_ns() - t0
        t += dt
    us = samples[n // 10:] / 1e3
    print("one robot's control cycle (12 body points vs 36 foreign points, 1 virtual step)")
    print(f"  cycles: {len(us)}  median: {np.median(us):.1f} us  "
          f"p99: {np.percentile(us, 99):.1f} us  (500 Hz budget: 2000 us)")


if __name__ == "__main__":
    main()
