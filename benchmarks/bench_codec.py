"""Speed of the wire codec and of the in-process bus.

Prints the median and p99 of, per operation:

- encode + decode of one RobotState (the message every robot sends every 2 ms cycle);
- one publish + one drain on an :class:`~dvmc.transport.InProcessBus` with 4 robots, each
  subscribed to every robot's state (one control cycle = 4 publishes + 4 drains; the figure is
  per publish+drain pair, i.e. a cycle divided by 4), plain and with ``encode_roundtrip``.

Run: ``python benchmarks/bench_codec.py [--reps N]``.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np

from dvmc.messages import RobotState, Status
from dvmc.transport import InProcessBus, decode, encode


def _robot_state(rng: np.random.Generator, robot_id: int, seq: int) -> RobotState:
    return RobotState(
        robot_id=robot_id, t=seq * 0.002, seq=seq, points=rng.standard_normal((12, 3)),
        tool=rng.standard_normal(3), status=Status.MOVING, holding=-1,
    )


def _time(fn: Callable[[], object], reps: int, per_call: int = 1) -> np.ndarray:
    """Nanoseconds per operation of ``reps`` timed calls (each call does ``per_call`` ops)."""
    for _ in range(min(reps, 1000)):  # warm-up
        fn()
    samples = np.empty(reps, dtype=np.int64)
    clock = time.perf_counter_ns
    for i in range(reps):
        t0 = clock()
        fn()
        samples[i] = clock() - t0
    return samples / per_call


def _bus_cycle(bus: InProcessBus, n_robots: int, rng: np.random.Generator) -> Callable[[], None]:
    eps = [bus.endpoint(f"robot/{i}") for i in range(n_robots)]
    subs = [ep.subscribe("state/robot") for ep in eps]
    topics = [f"state/robot/{i}" for i in range(n_robots)]
    msgs = [_robot_state(rng, i, 0) for i in range(n_robots)]

    def cycle() -> None:
        for ep, topic, msg in zip(eps, topics, msgs, strict=True):
            ep.publish(topic, msg)
        for sub in subs:
            sub.drain()

    return cycle


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=50_000)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    n_robots = 4

    msg = _robot_state(rng, 1, 7)
    frame = encode(msg)
    rows = [
        ("RobotState encode", _time(lambda: encode(msg), args.reps)),
        ("RobotState decode", _time(lambda: decode(frame), args.reps)),
        ("RobotState encode+decode", _time(lambda: decode(encode(msg)), args.reps)),
        ("bus publish+drain (4 robots)",
         _time(_bus_cycle(InProcessBus(), n_robots, rng), args.reps, per_call=n_robots)),
        ("bus publish+drain, encode_roundtrip",
         _time(_bus_cycle(InProcessBus(encode_roundtrip=True), n_robots, rng), args.reps // 4,
               per_call=n_robots)),
    ]
    print(f"RobotState frame: {len(frame)} bytes; reps: {args.reps}")
    print(f"{'operation':<40} {'median [us]':>12} {'p99 [us]':>10}")
    print("-" * 64)
    for name, ns in rows:
        print(f"{name:<40} {np.median(ns) / 1e3:>12.2f} {np.percentile(ns, 99) / 1e3:>10.2f}")


if __name__ == "__main__":
    main()
