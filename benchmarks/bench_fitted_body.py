"""The fitted body model on and off: contacts, mesh audit, task outcome over a seed set.

Every trial runs a kinematic scenario of ``dvmc run`` once per configuration (sequentially, in
this process):

* ``points`` — today's avoidance between the 12 body points, with the safety figures judged on
  the fitted capsules (``BodyParams(figures="fitted")``: the trajectories are today's);
* ``fitted`` — the avoidance on the fitted capsules too (``BodyParams.fitted()``);
* ``fit<s>`` — the same with the gap springs' σ scaled by ``s`` (``BodyParams.fitted(s)``),
  ``fit<s>h1`` with the hand springs' unscaled, ``fit<s>h1s1`` the safety spring's too
  (``--configs`` picks them; default ``points fitted``);
* ``--cycle`` — the controller's cost per step with either avoidance.

and audits each run on the meshes (:func:`dvmc.body.audit.audit_of_series`). Per trial it
prints one JSON line (``--jsonl`` appends them to a file); at the end one table per
configuration: fitted-model contacts (today's 12-point-capsule contacts in brackets), mesh
contacts, the smallest mesh gap robot–robot / robot–hand, completion time (median, worst;
``inc``: some trial incomplete), blocks placed, deadlocks.

    PYTHONPATH=src .venv/bin/python benchmarks/bench_fitted_body.py --robots 4 --n 10
    PYTHONPATH=src .venv/bin/python benchmarks/bench_fitted_body.py --robots 4 --humans 2 \\
        --scenario checkerboard --n 5
    PYTHONPATH=src .venv/bin/python benchmarks/bench_fitted_body.py --robots 3 --n 5 \\
        --configs points fit0.3 --jsonl runs.jsonl
    PYTHONPATH=src .venv/bin/python benchmarks/bench_fitted_body.py --table runs.jsonl
    PYTHONPATH=src .venv/bin/python benchmarks/bench_fitted_body.py --cycle

Seeds are drawn at random (printed) unless ``--seeds`` lists them.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from dvmc.body.audit import audit_of_series
from dvmc.body.points import BodyParams
from dvmc.sim.scenario import scenario_from_options
from dvmc.sim.world import World, safety_of_series

CONFIGS = {"points": BodyParams(figures="fitted"), "fitted": BodyParams.fitted(),
           **{f"fit{x:g}": BodyParams.fitted(x) for x in (0.2, 0.3, 0.4, 0.5, 0.7)},
           **{f"fit{x:g}h1": BodyParams.fitted(x, 1.0) for x in (0.2, 0.3)},
           **{f"fit{x:g}h1s1": BodyParams.fitted(x, 1.0, 1.0) for x in (0.2, 0.3)}}


def trial(robots: int, humans: int, scenario: str, seed: int, max_time: float,
          config: str) -> dict:
    sc = scenario_from_options(None, robots=robots, scenario=scenario, seed=seed,
                               humans=humans, max_time_s=max_time)
    w0 = time.perf_counter()
    res = World(sc, body=CONFIGS[config]).run()
    wall = time.perf_counter() - w0
    s = res.safety
    series = dict(res.series)
    today = safety_of_series({k: v for k, v in series.items()
                              if not k.startswith("body_capsule")}, res.s_p_m, res.t_end)
    a = audit_of_series(series).to_dict()
    return {
        "robots": robots, "humans": humans, "scenario": scenario, "seed": seed,
        "config": config, "completion_s": res.completion_time_s,
        "blocks_placed": res.blocks_placed, "blocks": len(sc.task_blocks),
        "deadlocked": res.deadlocked, "contacts": s.contact_counts,
        "contacts_today": today.contact_counts,
        "d_min_rr_body_m": s.d_min_rr_body_m, "d_min_rh_body_m": s.d_min_rh_body_m,
        "mesh_contacts": a["mesh_contacts"], "d_min_rr_mesh_m": a["d_min_rr_mesh_m"],
        "d_min_rh_mesh_m": a["d_min_rh_mesh_m"], "d_min_table_mesh_m": a["d_min_table_mesh_m"],
        "wall_s": round(wall, 2),
    }


def cycle_cost(n: int = 5000) -> str:
    """Median cost [us] of one ``VMController.step`` with the avoidance on the 12 points and on
    the fitted capsules (three other robots' points, without and with two hands), and the floor:
    the step's fixed part (``computeJointJacobians`` + ``aba``) and the whole step with no
    other robot or hand."""
    import pinocchio as pin

    from dvmc.controller import Observation, VMController
    from dvmc.robot import Q_HOME, UR5Model

    rng = np.random.default_rng(0)
    model = UR5Model()
    others = [UR5Model((0.9 * np.cos(a), 0.9 * np.sin(a), 0.0), a + np.pi)
              for a in (0.5, -0.5, np.pi)]
    Q = np.concatenate([m.body_points(m.create_data(), Q_HOME + rng.normal(0, 0.2, 6))
                        for m in others])
    hands = np.array([0.45, 0.1, 0.15]) + rng.normal(0, 0.05, (2, 21, 3))

    def med(fn) -> float:
        fn()
        out = np.empty(n)
        for i in range(n):
            t0 = time.perf_counter_ns()
            fn()
            out[i] = time.perf_counter_ns() - t0
        return float(np.median(out)) / 1e3

    rows = []
    M, d, q, v, tau = model.model, model.create_data(), Q_HOME.copy(), np.zeros(6), np.zeros(6)
    floor = med(lambda: (pin.computeJointJacobians(M, d, q), pin.aba(M, d, q, v, tau)))
    from dvmc import kernels as K

    def pinocchio_step(ctrl, obs, t, dt):
        """The 12-point step as it was built from Pinocchio's calls before the compiled step
        (``computeJointJacobians``, the placements to numpy, the mechanism kernel, ``aba``,
        the integration kernel; the old default)."""
        vr = ctrl.virtual
        J = pin.computeJointJacobians(M, vr.data, vr.q)
        o = vr.data.oMi.tolist()
        poses = (o[1].homogeneous, o[2].homogeneous, o[3].homogeneous, o[4].homogeneous,
                 o[5].homogeneous, o[6].homogeneous)
        tau = np.empty(6)
        out, rho, mask, nearest = ctrl._run_kernel(poses, J, ctrl._kernel_args(obs), t, tau)
        a = pin.aba(M, vr.data, vr.q, vr.v, tau)
        q_new, v_new = np.empty(6), np.empty(6)
        K.integrate_kernel(vr.q, vr.v, a, dt, vr.stop_lo, vr.stop_hi, vr.speed_max, q_new, v_new)
        return q_new, v_new, out, rho, mask, nearest

    obs_all = (("alone", Observation(q_measured=Q_HOME)),
               ("3 robots", Observation(q_measured=Q_HOME, robot_points=Q)),
               ("3 robots + 2 hands",
                Observation(q_measured=Q_HOME, robot_points=Q, hands=hands)))
    old = {}
    ctrl_old = VMController(model, Q_HOME, body=BodyParams.points())
    ctrl_old.set_target(np.array([0.45, 0.1, 0.1]), 0.0)
    for label, obs in obs_all:
        old[label] = us = med(lambda obs=obs: pinocchio_step(ctrl_old, obs, 0.1, 0.002))
        rows.append(f"  {'points, Pinocchio-built step':<28} {label:<19} {us:7.1f} us   "
                    f"x{us / floor:5.2f} floor")
    for name, body in (("points", BodyParams.points()), ("fitted (default)", BodyParams())):
        ctrl = VMController(model, Q_HOME, body=body)
        ctrl.set_target(np.array([0.45, 0.1, 0.1]), 0.0)
        for label, obs in obs_all:
            us = med(lambda obs=obs, ctrl=ctrl: ctrl.step(obs, 0.1, 0.002))
            rows.append(f"  {name:<28} {label:<19} {us:7.1f} us   x{us / floor:5.2f} floor   "
                        f"x{us / old[label]:5.2f} the Pinocchio-built 12-point step")
    # the kernels alone (3 robots + 2 hands) against numba's call overhead for each signature
    from numba import njit

    @njit(K.mechanism_kernel.nopython_signatures[0], cache=False)
    def noop_points(a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11, a12, a13, a14, a15, a16,
                    a17, a18, a19, a20, a21, a22, a23, a24):
        return 0.0, 0, 0.0

    @njit(K.fitted_mechanism_kernel.nopython_signatures[0], cache=False)
    def noop_fitted(a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11, a12, a13, a14, a15, a16,
                    a17, a18, a19, a20, a21, a22, a23, a24, a25, a26, a27, a28, a29):
        return 0.0, 0, 0.0

    obs = Observation(q_measured=Q_HOME, robot_points=Q, hands=hands)
    for name, body in (("points", BodyParams.points()), ("fitted", BodyParams())):
        ctrl = VMController(model, Q_HOME, body=body)
        vr = ctrl.virtual
        J = pin.computeJointJacobians(M, vr.data, vr.q)
        H = tuple(x.homogeneous for x in vr.data.oMi.tolist()[1:])
        out, tau = np.empty((K.OUT_ROWS, 3)), np.empty(6)
        inputs = ctrl._kernel_args(obs)
        if name == "points":
            args = (*H, J, vr.q, vr.v, *inputs, ctrl._geo, ctrl._sp, ctrl._goal_vec, 0.1, out,
                    tau)
            kern, noop = K.mechanism_kernel, noop_points
        else:
            cout = np.empty((2 * len(ctrl._cgeo), 3))
            args = (model.base_placement, *H, J, vr.q, vr.v, *inputs, ctrl._geo, ctrl._sp_fit,
                    ctrl._goal_vec, 0.1, ctrl._cgeo, ctrl._ctab, ctrl._csp, out, cout, tau)
            kern, noop = K.fitted_mechanism_kernel, noop_fitted
        k_us = med(lambda kern=kern, args=args: kern(*args))
        n_us = med(lambda noop=noop, args=args: noop(*args))
        rows.append(f"  {name:<7} kernel alone (3 robots + 2 hands) {k_us:6.2f} us   numba "
                    f"call overhead {n_us:5.2f} us   x{k_us / n_us:5.2f} overhead")
    return ("one controller step, median (floor: computeJointJacobians + aba = "
            f"{floor:.1f} us)\n" + "\n".join(rows))


def _num(x) -> float:
    return math.inf if x is None else float(x)


def table(rows: list[dict]) -> str:
    keys = sorted({(r["robots"], r["humans"], r["scenario"]) for r in rows})
    out = [f"{'set':<16} {'config':<10} {'n':>3} {'fit.cont':>9} {'(today)':>8} "
           f"{'mesh.cont':>9} {'runs w/ mesh':>12} {'min rr mesh':>11} {'min rh mesh':>11} "
           f"{'t med':>6} {'t worst':>7} {'blocks':>9} {'dead':>4}"]
    for k in keys:
        for cfg in CONFIGS:
            rs = [r for r in rows if (r["robots"], r["humans"], r["scenario"]) == k
                  and r["config"] == cfg]
            if not rs:
                continue
            fit = sum(sum(r["contacts"].values()) for r in rs)
            tod = sum(sum(r["contacts_today"].values()) for r in rs)
            mesh = sum(sum(r["mesh_contacts"].values()) for r in rs)
            runs_mesh = sum(1 for r in rs if sum(r["mesh_contacts"].values()))
            rr = min(_num(r["d_min_rr_mesh_m"]) for r in rs)
            rh = min(_num(r["d_min_rh_mesh_m"]) for r in rs)
            ts = [r["completion_s"] for r in rs]
            done = [t for t in ts if t is not None]
            med = f"{np.median(done):.1f}" if done else "-"
            worst = "inc" if len(done) < len(ts) else f"{max(done):.1f}"
            placed = sum(r["blocks_placed"] for r in rs)
            total = sum(r["blocks"] for r in rs)
            dead = sum(1 for r in rs if r["deadlocked"])
            name = f"{k[0]}R {k[1]}H {k[2]}"
            out.append(f"{name:<16} {cfg:<10} {len(rs):>3} {fit:>9} {f'({tod})':>8} {mesh:>9} "
                       f"{runs_mesh:>12} {1e3 * rr:>9.1f}mm {1e3 * rh:>9.1f}mm {med:>6} "
                       f"{worst:>7} {f'{placed}/{total}':>9} {dead:>4}")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", type=int, default=4)
    ap.add_argument("--humans", type=int, default=0)
    ap.add_argument("--scenario", default="A")
    ap.add_argument("--n", type=int, default=10, help="number of random seeds")
    ap.add_argument("--seeds", type=int, nargs="*", default=None)
    ap.add_argument("--max-time", type=float, default=120.0)
    ap.add_argument("--configs", nargs="*", default=["points", "fitted"], choices=list(CONFIGS))
    ap.add_argument("--jsonl", default=None, help="append each trial's line to this file")
    ap.add_argument("--table", default=None, help="only print the table of this JSONL file")
    ap.add_argument("--cycle", action="store_true", help="only the controller's cost per cycle")
    a = ap.parse_args()
    if a.cycle:
        print(cycle_cost())
        return
    if a.table:
        rows = [json.loads(x) for x in Path(a.table).read_text().splitlines() if x.strip()]
        print(table(rows))
        return
    seeds = a.seeds if a.seeds else [int(s) for s in
                                     np.random.default_rng().integers(0, 10_000, a.n)]
    print("seeds:", " ".join(map(str, seeds)), flush=True)
    rows = []
    for seed in seeds:
        for cfg in a.configs:
            r = trial(a.robots, a.humans, a.scenario, seed, a.max_time, cfg)
            rows.append(r)
            line = json.dumps(r)
            print(line, flush=True)
            if a.jsonl:
                with open(a.jsonl, "a") as f:
                    f.write(line + "\n")
    print(table(rows))


if __name__ == "__main__":
    main()
