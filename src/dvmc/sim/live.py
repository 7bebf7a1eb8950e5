"""Live view of a running world: snapshots at a display rate, piped to the viewer process.

The control loop is not touched: a :class:`WorldTap` thread wakes ``rate_hz`` times per
second (wall clock), copies the little the picture needs (joints, body points, goals, state, ρ,
group forces, blocks, hand keypoints: a few kB) and hands it to a sink. The sink of
:class:`LiveViewerProcess` pickles it into the stdin of ``python -m dvmc.viewer live``, a
process of its own that draws it with viser (:func:`dvmc.viewer.serve_live`); a slow viewer
blocks only the tap thread, so frames are dropped, never queued, and the loop never waits.

Messages (dicts): one ``{"kind": "header", ...}`` (robot ids, first joints and body points,
force groups, block count, hands, S_p, table height), then ``{"kind": "frame", ...}`` (the
fields of :class:`dvmc.viewer.Frame`), then ``{"kind": "end", "run_dir": ...}``.

The snapshot reads the world's arrays while the loop may be writing them: a picture can mix two
consecutive control cycles (2 ms apart), which no one can see; nothing is ever written back.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import pickle
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from dvmc.errors import ConfigError, DvmcError
from dvmc.kernels import GROUPS

log = logging.getLogger(__name__)

#: default display rate of the live view [Hz]
DISPLAY_RATE_HZ = 30.0


class WorldTap:
    """Calls ``sink(snapshot)`` ``rate_hz`` times per wall-clock second from its own thread
    while the world runs; :attr:`frames` counts the snapshots handed over."""

    def __init__(self, world: Any, sink: Callable[[dict[str, Any]], None],
                 rate_hz: float = DISPLAY_RATE_HZ) -> None:
        if not (isinstance(rate_hz, int | float) and math.isfinite(rate_hz) and
                0 < rate_hz <= 240):
            raise ConfigError("--view-rate", rate_hz, "must be in (0, 240] Hz")
        self.world = world
        self.sink = sink
        self.period = 1.0 / float(rate_hz)
        self.frames = 0
        self.snapshot_s = 0.0  # wall time spent copying (this thread, holding the GIL)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="dvmc-live-tap", daemon=True)
        self.error: BaseException | None = None

    def header(self) -> dict[str, Any]:
        w = self.world
        ids = list(w.drivers)
        return {
            "kind": "header", "robot_ids": ids,
            "q": np.stack([w.arms[i].q.copy() for i in ids]),
            "points": np.stack([w._phys_points[i].copy() for i in ids]),
            "force_groups": list(GROUPS), "n_blocks": int(w.layout.n_blocks),
            "n_hands": len(w.humans), "s_p": float(w.s_p),
            "table_z": float(w.layout.grid.center[2]),
            "block_size": float(w.layout.block_size),
        }

    def snapshot(self) -> dict[str, Any]:
        """The world now, as a frame message."""
        w = self.world
        ids = list(w.drivers)
        nan3 = np.full(3, np.nan)
        views = [w.drivers[i].view() for i in ids]
        state = []
        for v in views:
            state.append("prioritised" if v["prioritised"] else
                         "yielding" if v["yielding"] else str(v["status"]))
        hands = [np.asarray(h.keypoints, dtype=float).copy() if h.visible
                 else np.full((21, 3), np.nan) for h in w.humans.values()]
        return {
            "kind": "frame", "t": float(w.t),
            "q": np.stack([w.arms[i].q.copy() for i in ids]),
            "points": np.stack([w._phys_points[i].copy() for i in ids]),
            "goal": np.stack([nan3 if v["goal"] is None else np.asarray(v["goal"], float)
                              for v in views]),
            "target": np.stack([nan3 if v["target"] is None else np.asarray(v["target"], float)
                                for v in views]),
            "state": state,
            "rho": np.array([float(v["rho"]) for v in views]),
            "forces": np.stack([np.asarray(v["forces"], float) for v in views]),
            "blocks": w.block_pos.copy(),
            "placed": int(w.n_placed),
            "hands": np.stack(hands) if hands else np.zeros((0, 21, 3)),
        }

    def start(self, header: bool = True) -> WorldTap:
        """Send the header (unless already sent) and start the thread."""
        if header:
            self.sink(self.header())
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=10.0)

    def _loop(self) -> None:
        next_t = time.perf_counter()
        while not self._stop.is_set():
            next_t += self.period
            try:
                t0 = time.perf_counter()
                snap = self.snapshot()
                self.snapshot_s += time.perf_counter() - t0
                self.sink(snap)
                self.frames += 1
            except (BrokenPipeError, OSError) as exc:  # the viewer went away: stop watching
                self.error = exc
                log.warning("live view stopped: %s", exc)
                return
            delay = next_t - time.perf_counter()
            if delay < 0:  # late (a slow viewer): skip the missed frames, do not catch up
                next_t = time.perf_counter()
                delay = 0.0
            self._stop.wait(delay)


class LiveViewerProcess:
    """``python -m dvmc.viewer live`` as a child process fed through its stdin.

    ``port`` 0 picks a free port; a port in use is a :class:`~dvmc.errors.ConfigError` naming
    ``--view-port``. With ``replay_after`` the viewer serves the replay of the run folder named
    by :meth:`end` once the run is over, until :meth:`close`.
    """

    def __init__(self, port: int = 8080, *, host: str = "127.0.0.1",
                 replay_after: bool = True, ready_timeout_s: float = 120.0) -> None:
        if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
            raise ConfigError("--view-port", port, "must be an integer in 0..65535")
        argv = [sys.executable, "-m", "dvmc.viewer", "live", "--port", str(port),
                "--host", host, "--hold"]
        if replay_after:
            argv.append("--replay-after")
        self.host = host
        self.requested_port = port
        self.proc = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.DEVNULL)
        self._lock = threading.Lock()
        self.port: int | None = None
        self.ready_timeout_s = ready_timeout_s
        self.stats: dict[str, Any] = {}

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}/"

    def send(self, msg: dict[str, Any]) -> None:
        """Pickle ``msg`` into the viewer's stdin (blocks while the viewer is busy)."""
        stdin = self.proc.stdin
        assert stdin is not None
        with self._lock:
            pickle.dump(msg, stdin, protocol=pickle.HIGHEST_PROTOCOL)
            stdin.flush()
            if msg.get("kind") == "header":
                self._await("ready")

    def _await(self, event: str) -> dict[str, Any]:
        """Read the viewer's stdout up to the JSON line of ``event`` (or its error)."""
        out = self.proc.stdout
        assert out is not None
        deadline = time.monotonic() + self.ready_timeout_s
        while time.monotonic() < deadline:
            line = out.readline()
            if not line:
                code = self.proc.wait(timeout=10)
                raise DvmcError(f"the live viewer exited (status {code}) before '{event}'")
            try:
                msg = json.loads(line)
            except json.JSONDecodeError:
                continue
            if msg.get("event") == "error":
                self.close()
                raise ConfigError("--view-port", self.requested_port,
                                  f"cannot be served: {msg.get('message')}")
            if msg.get("event") == event:
                if "port" in msg:
                    self.port = int(msg["port"])
                return msg
        raise DvmcError(f"the live viewer did not report '{event}' in {self.ready_timeout_s} s")

    def end(self, run_dir: str | Path | None) -> dict[str, Any]:
        """Tell the viewer the run is over (and where its outputs are); returns its counts
        (``frames_shown``, ``wall_s``, ``display_hz``)."""
        msg = {"kind": "end", "run_dir": None if run_dir is None else str(run_dir)}
        try:
            with self._lock:
                stdin = self.proc.stdin
                assert stdin is not None
                pickle.dump(msg, stdin, protocol=pickle.HIGHEST_PROTOCOL)
                stdin.flush()
            self.stats = self._await("end")
            if run_dir is not None and "--replay-after" in self.proc.args:
                self._await("replay")
        except (BrokenPipeError, OSError) as exc:
            raise DvmcError(f"the live viewer went away: {exc}") from exc
        return self.stats

    def close(self) -> None:
        """Close the pipe; the viewer stops. Waits for it (then kills it after 10 s)."""
        if self.proc.stdin is not None:
            with contextlib.suppress(OSError):
                self.proc.stdin.close()
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=10)
        if self.proc.stdout is not None:
            self.proc.stdout.close()


__all__ = ["DISPLAY_RATE_HZ", "LiveViewerProcess", "WorldTap"]
