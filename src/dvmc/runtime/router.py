"""``dvmc router``: a Zenoh router — Zenoh's own router mode — standing for one host.

A run spread over several machines has one router per host: the processes of that host (its
robot agents; on one host also the world) connect to it in client mode, and the routers
connect to each other, so traffic between hosts goes router to router and a process needs to
know only its own host's router. ``dvmc launch --routers K`` does the same on one machine: K
routers on separate loopback ports, router ``g`` connecting to routers ``0 … g−1`` (a full
mesh), each with its group of agents (see :func:`robot_groups`).

A router is a session of the ``eclipse-zenoh`` package opened with ``mode = "router"`` (the
same routing code as ``zenohd``, which no PyPI package ships): it listens on ``listen``,
connects to ``connect``, with multicast scouting off (routers find each other only through
the given endpoints) and no admin space or plugins. It routes every key; the run isolation is
the run id in the keys, as everywhere.

The process runs until SIGTERM / SIGINT, or (``--exit-with-parent``) until the process that
started it is gone; it then closes the session and exits 0. A listen endpoint that cannot be
bound is a one-line error (exit 2).
"""

from __future__ import annotations

import json
import logging
import signal
import time
from collections.abc import Sequence
from typing import Any

from dvmc.errors import ConfigError
from dvmc.runtime.common import ParentWatch
from dvmc.transport.zenoh_transport import ZenohConfig

log = logging.getLogger(__name__)


def router_config(listen: Sequence[str], connect: Sequence[str] = ()) -> Any:
    """The ``zenoh.Config`` of a router listening on ``listen`` and connecting to ``connect``
    (multicast scouting off)."""
    import zenoh

    if not listen:
        raise ConfigError("--listen", list(listen), "a router needs a listen endpoint")
    for flag, eps in (("--listen", listen), ("--connect", connect)):
        for ep in eps:
            try:
                ZenohConfig(listen=(ep,))  # validates the endpoint
            except ConfigError as exc:
                raise ConfigError(flag, ep, exc.reason) from None
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps("router"))
    cfg.insert_json5("listen/endpoints", json.dumps(list(listen)))
    cfg.insert_json5("connect/endpoints", json.dumps(list(connect)))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    return cfg


def robot_groups(robot_ids: Sequence[int], k: int) -> list[list[int]]:
    """``robot_ids`` (in order) split into ``k`` contiguous groups of sizes differing by at most
    one: on a line layout each router (host) serves one stretch of the line, so most
    neighbours share a router and only the boundaries' traffic crosses between routers."""
    if k < 1:
        raise ConfigError("--routers", k, "must be >= 1")
    ids = list(robot_ids)
    if k > len(ids):
        raise ConfigError("--routers", k, f"is more than the robots ({len(ids)}): every "
                          "router needs at least one agent")
    q, r = divmod(len(ids), k)
    out, i = [], 0
    for g in range(k):
        n = q + (1 if g < r else 0)
        out.append(ids[i:i + n])
        i += n
    return out


def run_router(listen: Sequence[str], connect: Sequence[str] = (), *,
               exit_with_parent: bool = False) -> int:
    """Run a router until a signal (or the parent's end); returns the exit code."""
    import zenoh

    cfg = router_config(listen, connect)
    stop: list[str] = []

    def _on_signal(signum: int, _frame: Any) -> None:
        stop.append(signal.Signals(signum).name)

    old = {s: signal.signal(s, _on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        try:
            session = zenoh.open(cfg)
        except zenoh.ZError as exc:
            raise ConfigError("--listen", list(listen), f"cannot open the router: {exc}") from exc
        log.info("router %s: listening on %s, connecting to %s", session.zid(), list(listen),
                 list(connect))
        print(f"router {session.zid()} listening on {' '.join(listen)}", flush=True)
        watch = ParentWatch(exit_with_parent)
        try:
            while not stop and not watch.parent_gone():
                time.sleep(0.05)
        finally:
            session.close()
        log.info("router: stopped (%s)", stop[0] if stop else "parent gone")
        return 0
    finally:
        for s, h in old.items():
            signal.signal(s, h)
