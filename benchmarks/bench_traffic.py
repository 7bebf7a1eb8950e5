"""Messages received per agent per second at N robots: the neighbour-list subscriptions of
:mod:`dvmc.interest` on the line layout's geometry, over the in-process bus or Zenoh.

Synthetic publishers, real subscriptions: robot ``2k+1`` / ``2k+2`` stand across station
``k`` of a line (grid centres 0.5 m apart along x, bases 0.5 m either side of the line, facing
it: the ``line`` layout of :mod:`dvmc.task.workcell`). Each robot's UR5 (Pinocchio) moves its
joints along smooth seeded sinusoids around the home pose (the pan sweeps ±0.6 rad, so the
arm reaches over its own grid and into its neighbours'), publishes its
:class:`~dvmc.messages.RobotState` every cycle on ``state/robot/<id>`` and every
``slow_period`` cycles on ``state/slow/<id>``, exactly as :class:`dvmc.agent.RobotAgent`
does; each robot drains a :class:`dvmc.interest.NeighbourFeed` (the agent's own class, same
candidate rule as ``build_agent``) and re-evaluates it every ``eval_period`` cycles. The
lockstep loop stands for the control cycles, so the figures are per *simulated* second,
counted after ``--warmup`` (at the start every candidate is near until its position is known).

For N ≤ 4 the robots stand at the paper's table (``--small-layout table``, dvmc's default
layout for up to four robots) or on a short line (``--small-layout line``). Prints, per N:
messages received per agent per second (mean, median and p99 over the agents),
the mean numbers of candidates and of near (full-rate) robots, and the ratio to the first N.
With ``--transport zenoh`` every robot has its own Zenoh session (one process, loopback,
peer mesh), so the counts are what Zenoh delivered; the loop waits ``--settle-ms`` after each
cycle's publications (deliveries are asynchronous), which makes it slow (use a short
``--seconds``).

Run: ``python benchmarks/bench_traffic.py [--robots 4,64] [--seconds 4] [--transport
inprocess|zenoh]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from dvmc.interest import (
    FULL_TOPIC,
    SLOW_TOPIC,
    InterestParams,
    NeighbourFeed,
    candidate_sets,
    reach_bound,
)
from dvmc.messages import RobotState, Status
from dvmc.robot import Q_HOME, UR5Model

DT = 0.002
PITCH_M = 0.5
BASE_OFFSET_M = 0.5


def table_places(n: int) -> dict[int, tuple[tuple[float, float, float], float]]:
    """The paper's table (Fig. 4): robots 1-2 across x, 3-4 across y, 0.5 m from the grid."""
    places = (((-1.0, 0.0), 0.0), ((1.0, 0.0), np.pi), ((0.0, -1.0), np.pi / 2),
              ((0.0, 1.0), -np.pi / 2))
    return {i + 1: ((BASE_OFFSET_M * d[0], BASE_OFFSET_M * d[1], 0.0), yaw)
            for i, (d, yaw) in enumerate(places[:n])}


def line_places(n: int) -> dict[int, tuple[tuple[float, float, float], float]]:
    """Bases and yaws of robots 1..n on the line layout (station k: robots 2k+1, 2k+2)."""
    s = (n + 1) // 2
    out = {}
    for rid in range(1, n + 1):
        k, side = divmod(rid - 1, 2)
        x = (k - (s - 1) / 2) * PITCH_M
        y = -BASE_OFFSET_M if side == 0 else BASE_OFFSET_M
        out[rid] = ((x, y, 0.0), np.pi / 2 if side == 0 else -np.pi / 2)
    return out


class Mover:
    """One synthetic robot: its UR5 model and a seeded smooth joint trajectory."""

    AMPL = np.array([0.6, 0.25, 0.35, 0.3, 0.3, 0.5])

    def __init__(self, base, yaw, rng: np.random.Generator) -> None:
        self.model = UR5Model(base, yaw)
        self.data = self.model.create_data()
        self.omega = rng.uniform(0.3, 0.9, 6)       # rad/s: arm speeds of a pick-and-place
        self.phase = rng.uniform(0, 2 * np.pi, 6)

    def points(self, t: float) -> np.ndarray:
        q = Q_HOME + self.AMPL * np.sin(self.omega * t + self.phase)
        return self.model.body_points(self.data, q)


def run(n: int, seconds: float, transport: str, seed: int, params: InterestParams,
        settle_s: float, layout: str = "line", warmup_s: float = 0.5) -> dict:
    places = table_places(n) if layout == "table" else line_places(n)
    rng = np.random.default_rng(seed)
    movers = {i: Mover(b, y, rng) for i, (b, y) in places.items()}
    reach = reach_bound(movers[1].model)
    cand = candidate_sets({i: b for i, (b, _) in places.items()},
                          dict.fromkeys(places, reach), params.margin_m)
    sessions = []
    if transport == "inprocess":
        from dvmc.transport import InProcessBus

        bus = InProcessBus()
        eps = {i: bus.endpoint(f"robot/{i}") for i in places}
    else:
        from dvmc.transport.zenoh_transport import ZenohConfig, ZenohTransport

        run_id = f"bench-{seed}-{n}-{time.monotonic_ns()}"
        first = ZenohTransport("robot/1", ZenohConfig(run_id=run_id))
        eps = {1: first}
        for i in list(places)[1:]:
            eps[i] = ZenohTransport(f"robot/{i}", ZenohConfig(
                run_id=run_id, connect=first.listen_endpoints))
        sessions = list(eps.values())
    feeds = {i: NeighbourFeed(eps[i], i, cand[i], params, DT) for i in places}
    if transport == "zenoh":
        for i in eps:  # every declared route is up before the first cycle
            for j in cand[i]:
                eps[j].wait_for_subscribers(f"{FULL_TOPIC}/{j}", 10.0)
    known: dict[int, dict[int, np.ndarray]] = {i: {} for i in places}
    received = dict.fromkeys(places, 0)
    warm = int(round(warmup_s / DT))
    cycles = warm + int(round(seconds / DT))
    cost: list[float] = []
    try:
        for k in range(cycles):
            t = k * DT
            pts = {i: m.points(t) for i, m in movers.items()}
            for i, p in pts.items():
                st = RobotState.unchecked(i, t, k, p, p[11], Status.MOVING, -1, False)
                eps[i].publish(f"{FULL_TOPIC}/{i}", st)
                if k % params.slow_period == 0:
                    eps[i].publish(f"{SLOW_TOPIC}/{i}", st)
            if settle_s:
                time.sleep(settle_s)
            for i, feed in feeds.items():
                t0 = time.perf_counter()
                got, _ = feed.drain_states()
                if k >= warm:
                    received[i] += len(got)
                kn = known[i]
                for m in got:
                    kn[m.robot_id] = m.points
                if k % params.eval_period == 0:
                    feed.update(pts[i], kn)
                cost.append(time.perf_counter() - t0)
        if transport == "zenoh":  # what is still on its way belongs to the measured cycles
            time.sleep(0.2)
            for i, feed in feeds.items():
                received[i] += len(feed.drain_states()[0])
    finally:
        for s in sessions:
            s.close()
    rates = np.array([received[i] / seconds for i in places])
    us = np.asarray(cost) * 1e6
    return {
        "n": n, "mean": float(rates.mean()), "median": float(np.median(rates)),
        "p99": float(np.percentile(rates, 99)),
        "candidates": float(np.mean([len(cand[i]) for i in places])),
        "near": float(np.mean([len(f.near) for f in feeds.values()])),
        "feed_us_p50": float(np.median(us)), "feed_us_p99": float(np.percentile(us, 99)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robots", default="4,64", help="comma-separated team sizes")
    ap.add_argument("--seconds", type=float, default=4.0, help="simulated seconds per size")
    ap.add_argument("--warmup", type=float, default=0.5,
                    help="simulated seconds before counting (at the start everyone is near)")
    ap.add_argument("--transport", default="inprocess", choices=("inprocess", "zenoh"))
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--slow-period", type=int, default=InterestParams().slow_period,
                    help="cycles between two slow-tier states")
    ap.add_argument("--small-layout", default="table", choices=("table", "line"),
                    help="layout for N <= 4 (dvmc's default: the paper's table)")
    ap.add_argument("--settle-ms", type=float, default=None,
                    help="wait after each cycle's publications (zenoh default 1 ms)")
    args = ap.parse_args()
    # the agents' own parameters (the margins build_interest derives from the paper's springs)
    from dataclasses import replace

    from dvmc.sim.scenario import scenario_from_dict
    from dvmc.sim.world import build_interest

    params = replace(build_interest(scenario_from_dict({"robots": 2}), 1)["interest"],
                     slow_period=args.slow_period)
    settle = (args.settle_ms if args.settle_ms is not None
              else (1.0 if args.transport == "zenoh" else 0.0)) / 1e3
    ns = [int(x) for x in args.robots.split(",")]
    print(f"transport {args.transport}, {args.seconds:g} simulated s per size, margin "
          f"{params.margin_m} m, near distance {params.near_distance(DT):.3f} m, slow tier "
          f"every {params.slow_period} cycles")
    print(f"{'N':>4} {'layout':>6} {'msgs/agent/s mean':>18} {'median':>8} {'p99':>8} {'cand':>6} "
          f"{'near':>6} {'ratio':>6} {'feed µs p50/p99':>16}")
    first = None
    for n in ns:
        layout = args.small_layout if n <= 4 else "line"
        r = run(n, args.seconds, args.transport, args.seed, params, settle, layout,
                args.warmup)
        first = first or r["mean"]
        print(f"{n:>4} {layout:>6} {r['mean']:>18.1f} {r['median']:>8.1f} {r['p99']:>8.1f} "
              f"{r['candidates']:>6.1f} {r['near']:>6.2f} {r['mean'] / first:>6.2f} "
              f"{r['feed_us_p50']:>7.1f}/{r['feed_us_p99']:<8.1f}", flush=True)


if __name__ == "__main__":
    main()
