"""Where one control cycle's time goes (the README's "where the time goes" figures).

Part 1 times the pieces of ``VMController.step`` one by one, in isolation (median and p99 over
many calls): Pinocchio's ``computeJointJacobians``, reading the six joint placements, the compiled
mechanism kernel, numba's call overhead for a kernel of the same signature doing nothing,
Pinocchio's ``aba``, and the whole controller step.

Part 2 runs the two-robot workcell (scenario A, 20 simulated s) and times, inside the running
loop, every ``VMController.step``, every ``RobotAgent.step`` and every world cycle, so the
agent's own bookkeeping (agent step minus controller step) and the world's share (cycle minus
both agents) can be read off.

    .venv/bin/python benchmarks/bench_cycle_breakdown.py
"""

from __future__ import annotations

import time

import numpy as np
import pinocchio as pin
from numba import njit

from dvmc import kernels as K
from dvmc.agent import RobotAgent
from dvmc.controller import Observation, VMController
from dvmc.robot import NQ, Q_HOME, UR5Model
from dvmc.sim import World, default_scenario


def _stats(samples_ns) -> str:
    us = np.asarray(samples_ns) / 1e3
    return f"median {np.median(us):6.2f} us   p99 {np.percentile(us, 99):6.2f} us"


def _time(fn, n: int = 20000) -> list[int]:
    fn()
    out = []
    for _ in range(n):
        t0 = time.perf_counter_ns()
        fn()
        out.append(time.perf_counter_ns() - t0)
    return out


@njit(K.mechanism_kernel.nopython_signatures[0], cache=False)  # the kernel's very signature
def _noop(H1, H2, H3, H4, H5, H6, J, q, v, q_meas, Q, hands, hand_vel, goal_active, robot_mode,
          tool_table_z, use_damper, use_twin, geo, sp, goal, t, out, tau_out):
    return 0.0, 0, 0.0


def part1() -> None:
    rng = np.random.default_rng(0)
    model = UR5Model()
    ctrl = VMController(model, Q_HOME)
    ctrl.set_target(np.array([0.45, 0.1, 0.1]), 0.0)
    foreign = rng.uniform([0.2, -0.3, 0.0], [0.7, 0.3, 0.5], size=(12, 3))
    obs = Observation(q_measured=Q_HOME.copy(), robot_points=foreign)
    M, data = model.model, ctrl.virtual.data
    q, v = ctrl.virtual.q, ctrl.virtual.v
    J = pin.computeJointJacobians(M, data, q)
    o = data.oMi.tolist()
    H = tuple(x.homogeneous for x in o[1:])
    out, tau = np.empty((K.OUT_ROWS, 3)), np.empty(NQ)
    args = (*H, J, q, v, *ctrl._kernel_args(obs), ctrl._geo, ctrl._sp, ctrl._goal_vec, 0.1,
            out, tau)
    print("part 1: the pieces of one controller step (one robot vs 12 foreign points)")
    rows = [
        ("pin.computeJointJacobians", lambda: pin.computeJointJacobians(M, data, q)),
        ("six joint placements to numpy", lambda: [x.homogeneous for x in data.oMi.tolist()[1:]]),
        ("mechanism kernel (whole call)", lambda: K.mechanism_kernel(*args)),
        ("  numba call overhead (no-op)", lambda: _noop(*args)),
        ("pin.aba", lambda: pin.aba(M, data, q, v, tau)),
        ("VMController.step (all of it)", lambda: ctrl.step(obs, 0.1, 0.002)),
    ]
    for name, fn in rows:
        print(f"  {name:32s} {_stats(_time(fn))}")


def part2() -> None:
    world = World(default_scenario(robots=2, seed=0, max_time_s=20.0))
    ctrl_ns: list[int] = []
    agent_ns: list[int] = []
    cycle_ns: list[int] = []
    c_step, a_step = VMController.step, RobotAgent.step

    def timed_ctrl(self, *a):
        t0 = time.perf_counter_ns()
        r = c_step(self, *a)
        ctrl_ns.append(time.perf_counter_ns() - t0)
        return r

    def timed_agent(self, *a):
        t0 = time.perf_counter_ns()
        r = a_step(self, *a)
        agent_ns.append(time.perf_counter_ns() - t0)
        return r

    VMController.step, RobotAgent.step = timed_ctrl, timed_agent
    try:
        last = [time.perf_counter_ns()]
        step = world.step

        def timed_world_step():
            step()
            now = time.perf_counter_ns()
            cycle_ns.append(now - last[0])  # the whole loop iteration before this step, too
            last[0] = now

        world.step = timed_world_step
        world.run()
    finally:
        VMController.step, RobotAgent.step = c_step, a_step
    c, a, w = (np.asarray(x) / 1e3 for x in (ctrl_ns, agent_ns, cycle_ns[1:]))
    n_agents = len(world.drivers)
    print(f"part 2: inside the running two-robot workcell ({len(w)} cycles; means, us)")
    print(f"  controller step, per robot      {c.mean():7.2f}")
    print(f"  agent step, per robot           {a.mean():7.2f}   (its own bookkeeping: "
          f"{a.mean() - c.mean():.2f})")
    print(f"  whole world cycle               {w.mean():7.2f}   (world's share: "
          f"{w.mean() - n_agents * a.mean():.2f}; real-time factor {2000.0 / w.mean():.1f}x)")


if __name__ == "__main__":
    part1()
    part2()
