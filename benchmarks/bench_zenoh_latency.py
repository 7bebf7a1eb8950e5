"""Message latency of the Zenoh transport between two OS processes on loopback.

A ping-pong of :class:`~dvmc.messages.RobotState` messages (350-byte frames) on their real keys:
the parent ("ping", listening on a free ``127.0.0.1`` port) publishes ``state/robot/1`` with
``seq = i``; a child process started with ``multiprocessing`` (spawn; "pong", connected to the
parent's endpoint) drains it and publishes it back on ``state/robot/2``; the parent waits for
``seq = i`` before the next ping. Both sides poll :meth:`ZenohSubscription.drain` in a loop
that yields the CPU between empty drains (``--poll-us``), so the figures include encode,
decode, queueing and polling, not just the wire. One-way latency is estimated as RTT / 2.

Prints the median, p99 and max of the round trip and of the one-way estimate over ``--pings``
pings (after ``--warmup`` unmeasured ones), plus the number of pings lost (no pong within 1 s).
The whole run is bounded by ``--deadline`` seconds.

Run: ``python benchmarks/bench_zenoh_latency.py [--pings 2000] [--express]``.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import time

import numpy as np

from dvmc.messages import RobotState, Status, Stop
from dvmc.transport.zenoh_transport import ZenohConfig, ZenohTransport

PING, PONG, STOP = "state/robot/1", "state/robot/2", Stop.TOPIC
PING_TIMEOUT_S = 1.0


def _state(robot_id: int, seq: int, rng: np.random.Generator) -> RobotState:
    return RobotState(
        robot_id=robot_id, t=seq * 0.002, seq=seq, points=rng.standard_normal((12, 3)),
        tool=rng.standard_normal(3), status=Status.MOVING, holding=-1,
    )


def _pong(
    connect: tuple[str, ...], run_id: str, express: bool, deadline_s: float, poll_s: float
) -> None:
    """Child: echo every ping back as robot 2's state until told to stop or out of time."""
    end = time.monotonic() + deadline_s
    cfg = ZenohConfig(connect=connect, run_id=run_id, express=express)
    with ZenohTransport("pong", cfg) as t:
        if not t.wait_for_subscribers(PONG, timeout_s=10.0):
            raise SystemExit("pong: the ping side's subscription never arrived")
        stop = t.subscribe(STOP)
        pings = t.subscribe(PING)  # subscribed last: once ping sees it, pong is ready
        while time.monotonic() < end:
            got = pings.drain()
            for msg in got:
                t.publish(PONG, RobotState(2, msg.t, msg.seq, msg.points, msg.tool,
                                           msg.status, msg.holding, msg.prioritised))
            if not got:
                if stop.drain():
                    break
                time.sleep(poll_s)


def _percentiles(x: np.ndarray) -> str:
    p50, p99 = np.percentile(x, [50, 99])
    return f"p50 {p50:8.1f} us   p99 {p99:8.1f} us   max {x.max():8.1f} us"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--pings", type=int, default=2000)
    ap.add_argument("--warmup", type=int, default=200)
    ap.add_argument("--deadline", type=float, default=60.0, help="bound of the whole run [s]")
    ap.add_argument("--express", action="store_true", help="publish with zenoh express=True")
    ap.add_argument("--poll-us", type=float, default=0.0,
                    help="sleep between two empty drains [us]; 0 = time.sleep(0), a yield")
    args = ap.parse_args()
    poll_s = args.poll_us * 1e-6

    rng = np.random.default_rng(0)
    run_id = f"bench{os.getpid()}"
    end = time.monotonic() + args.deadline
    cfg = ZenohConfig(run_id=run_id, express=args.express)
    ctx = mp.get_context("spawn")
    with ZenohTransport("ping", cfg) as t:
        pongs = t.subscribe(PONG)
        child = ctx.Process(
            target=_pong, args=(t.listen_endpoints, run_id, args.express, args.deadline, poll_s),
            daemon=True,
        )
        child.start()
        try:
            if not t.wait_for_subscribers(PING, timeout_s=min(30.0, args.deadline)):
                raise SystemExit("ping: the pong process never subscribed")
            msgs = [_state(1, i, rng) for i in range(64)]
            total = args.warmup + args.pings
            rtt_ns = np.full(args.pings, np.nan)
            lost = 0
            clock = time.perf_counter_ns
            for i in range(total):
                if time.monotonic() > end:
                    print(f"deadline reached after {i} pings")
                    break
                m = msgs[i % 64]
                ping = RobotState(1, m.t, i, m.points, m.tool, m.status, m.holding)
                t0 = clock()
                t.publish(PING, ping)
                give_up = t0 + int(PING_TIMEOUT_S * 1e9)
                got = False
                while not got:
                    for msg in pongs.drain():
                        got = got or msg.seq == i
                    if not got:
                        if clock() > give_up:
                            break
                        time.sleep(poll_s)
                t1 = clock()
                if not got:
                    lost += 1
                elif i >= args.warmup:
                    rtt_ns[i - args.warmup] = t1 - t0
            t.publish(STOP, Stop(0.0, "done"))
        finally:
            child.join(timeout=5.0)
            if child.is_alive():
                child.terminate()
                child.join(timeout=5.0)
    rtt_us = rtt_ns[np.isfinite(rtt_ns)] / 1e3
    print(f"zenoh {zenoh_version()} loopback, 2 processes, RobotState 350 B, "
          f"express={args.express}, poll sleep {args.poll_us:g} us, "
          f"{rtt_us.size} pings measured, {lost} lost")
    if rtt_us.size:
        print(f"  round trip : {_percentiles(rtt_us)}")
        print(f"  one-way    : {_percentiles(rtt_us / 2)}   (RTT / 2)")


def zenoh_version() -> str:
    from importlib.metadata import version

    return version("eclipse-zenoh")


if __name__ == "__main__":
    main()
