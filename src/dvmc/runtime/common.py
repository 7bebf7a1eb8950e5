"""What the world and agent processes share: control topics, participant codes, options, the
start-up handshake and per-cycle timing statistics.

Control topics (all under the run's Zenoh namespace; each carries one message type of
:mod:`dvmc.messages`, so that the codec, its versioning and its refusal of malformed payloads
apply to them as to every other message; a receiver drops a message of another type):

=========================  =========================  ===================================
topic                      message                    meaning
=========================  =========================  ===================================
``clock``                  ``ClockTick(t_k, k)``      lockstep: cycle ``k`` starts; the
                                                      joint states of cycle ``k`` are
                                                      already on ``arm/state``
``runtime/hello/<who>``    ``Hello(t, name)``         a participant is up (before and
                                                      during the run)
``runtime/ready/<id>``     ``Ready(id)``              robot ``id`` has heard everyone
``runtime/roster``         ``Roster(t, robots)``      the world's live robots, for joiners
``runtime/join/<id>``      ``Join(id)``               robot ``id`` joins mid-task: replay
                                                      the claims
``runtime/replay/<id>``    ``Claim`` …,               the claim log (only the joiner hears
                           ``ReplayEnd(t, n)``        it), then the end marker: ``n`` sent
``runtime/stop``           ``Stop(t_end, reason)``    the run is over: write your report
                                                      and exit
``arm/fault/<id>``         ``ArmFault(id, t, fault)`` a real arm latched a fault: hold
=========================  =========================  ===================================

Participant names (the ``name`` of a hello, :data:`dvmc.messages.PARTICIPANT_NAME`): ``world``,
``robot/<r>``, the world-side session of human ``h`` ``human/<h>``, the observer session of
``dvmc launch`` ``launch`` (the world waits for it too when started by launch, so that launch
sees every clock tick: it injects the process faults at simulated times).

Handshake (why it is enough): in peer mode every session links directly to every other one
(gossip), and a session sends its subscription declarations over a new link before any data.
So once ``A`` has *received* a hello from ``B``, ``A`` knows every subscription ``B`` declared
before its hello subscription, and ``B`` knew ``A``'s hello subscription (else it would not have
routed the hello to ``A``) and therefore every subscription ``A`` declared before it. Every
process declares its hello subscription last, so "heard a hello from everyone" means every route
of the run exists in both directions: no claim of the first cycles is lost.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import socket
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dvmc.errors import ConfigError, check_positive
from dvmc.messages import (
    PARTICIPANT_NAME,
    ArmFault,
    ClockTick,
    Hello,
    Join,
    Ready,
    ReplayEnd,
    Roster,
    Stop,
)
from dvmc.transport.zenoh_transport import ZenohConfig, ZenohTransport

CLOCK = ClockTick.TOPIC
HELLO = Hello.TOPIC
READY = Ready.TOPIC
ROSTER = Roster.TOPIC
JOIN = Join.TOPIC
REPLAY = ReplayEnd.TOPIC
STOP = Stop.TOPIC
ARM_FAULT = ArmFault.TOPIC  # a real arm's bridge: a latched fault (dvmc.hardware.bridge)
#: topics the runtime publishes lossless (CongestionControl.BLOCK), besides the protocol's own
LOSSLESS_PREFIXES = ("claim", "negotiation", "runtime")
LOCKSTEP_LOSSLESS = (CLOCK, "arm")
#: every topic root the project uses (what the garbage test publishes on)
PROJECT_TOPIC_ROOTS = ("state/robot", "state/slow", "claim", "negotiation/bid",
                       "negotiation/release", "perception/hand", "perception/block", "arm/state",
                       "arm/target", CLOCK, HELLO, READY, ROSTER, JOIN, REPLAY, STOP, ARM_FAULT)
MODES = ("lockstep", "realtime")


def check_participant(name: str) -> str:
    """``name`` if it is a participant name (``world``, ``launch``, ``robot/<id>``,
    ``human/<id>``), else :class:`ConfigError`."""
    if not isinstance(name, str) or PARTICIPANT_NAME.fullmatch(name) is None:
        raise ConfigError("participant", name,
                          "must be 'world', 'launch', 'robot/<id>' or 'human/<id>'")
    return name


@dataclass(frozen=True)
class RuntimeOptions:
    """How the processes of one run behave (shared by ``dvmc world``, ``agent``, ``launch``).

    mode:
        ``"lockstep"`` (the world waits for every live agent's target each cycle; faster or
        slower than real time) or ``"realtime"`` (everyone runs on the wall clock at 1/dt).
    cycle_timeout_s:
        Lockstep: how long the world waits for a live agent's target of one cycle before it
        holds that arm for the cycle and goes on (wall clock).
    warmup_timeout_s:
        Lockstep: the same for the first ``warmup_cycles`` cycles (first calls are slow).
    miss_limit:
        Lockstep: an agent that missed this many cycles in a row is no longer waited for (its
        arm holds its last target) until a target arrives from it again.
    startup_timeout_s:
        Bound of the start-up handshake (wall clock).
    world_timeout_s:
        An agent that hears nothing from the world for this long (wall clock) after the start
        exits (writing its report).
    report_timeout_s:
        At the end the world waits at most this long for the agents' reports.
    hello_period_s:
        Period of the hellos / ready messages during the handshake (wall clock).
    """

    mode: str = "lockstep"
    cycle_timeout_s: float = 0.05
    warmup_timeout_s: float = 2.0
    warmup_cycles: int = 25
    miss_limit: int = 3
    startup_timeout_s: float = 60.0
    world_timeout_s: float = 5.0
    report_timeout_s: float = 10.0
    hello_period_s: float = 0.02

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ConfigError("mode", self.mode, f"must be one of {', '.join(MODES)}")
        for name in ("cycle_timeout_s", "warmup_timeout_s", "startup_timeout_s",
                     "world_timeout_s", "report_timeout_s", "hello_period_s"):
            check_positive(name, getattr(self, name))
        for name in ("warmup_cycles", "miss_limit"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ConfigError(name, v, "must be an integer >= 1")


def zenoh_config(
    *, run_id: str, listen: Sequence[str] | None = None, connect: Sequence[str] = (),
    router: str | None = None, mode: str = "peer", key_prefix: str = "dvmc",
    lockstep: bool = True, security: Any = None,
) -> ZenohConfig:
    """The runtime's Zenoh configuration: peer on loopback, multicast scouting off, explicit
    endpoints, the runtime's control topics lossless.

    In lockstep the clock and the arm streams are lossless too (a lost tick or target would
    cost a cycle timeout; the world waits for them anyway); in real time they use ``DROP``
    (the next sample supersedes a lost one, and a publisher never blocks).

    ``security`` (:class:`dvmc.transport.tls.Security`): TLS and access control; the default
    listen endpoint is then ``tls/127.0.0.1:0``.
    """
    kw: dict[str, Any] = {"security": security}
    if listen is not None:
        kw["listen"] = tuple(listen)
    elif security is not None:
        kw["listen"] = ("tls/127.0.0.1:0",)
    if mode == "client":
        kw["listen"] = ()
    return ZenohConfig(mode=mode, connect=tuple(connect), router=router, key_prefix=key_prefix,
                       run_id=run_id, multicast_scouting=False,
                       lossless_prefixes=LOSSLESS_PREFIXES + (LOCKSTEP_LOSSLESS if lockstep
                                                              else ()), **kw)


def resolve_listen_endpoint(endpoint: str) -> str:
    """``endpoint`` with a ``tcp/127.0.0.1:0`` (loopback, port 0) replaced by a port free now,
    so that it can be handed to other processes before the listener opens; else unchanged."""
    ZenohConfig(listen=(endpoint,))  # validates the endpoint
    m = re.fullmatch(r"(tcp|udp|tls)/(127\.\d+\.\d+\.\d+|localhost):0", endpoint)
    if m is None:
        return endpoint
    kind = socket.SOCK_DGRAM if m[1] == "udp" else socket.SOCK_STREAM
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1" if m[2] == "localhost" else m[2], 0))
        port = s.getsockname()[1]
    return f"{m[1]}/{m[2]}:{port}"


def wait_until_listening(endpoints: Sequence[str], timeout_s: float) -> bool:
    """Poll (bounded) until every ``tcp/<host>:<port>`` endpoint accepts a TCP connection.

    A Zenoh peer whose connect target is not up yet retries with a growing back-off (1 s, 2 s,
    4 s...), which would delay a whole run by seconds; probing first lets the session connect at
    once. Other endpoint kinds are not probed. Returns False on timeout.
    """
    deadline = time.monotonic() + timeout_s
    for ep in endpoints:
        m = re.fullmatch(r"(?:tcp|tls)/(\[[0-9A-Fa-f:.]+\]|[^\[\]:/]+):(\d+)", ep)
        if m is None:
            continue
        host, port = m[1].strip("[]"), int(m[2])
        while True:
            try:
                with socket.create_connection((host, port), timeout=0.2):
                    break
            except OSError:
                if time.monotonic() >= deadline:
                    return False
                time.sleep(0.02)
    return True


class Greeter:
    """Hellos of one session and the set of participants it has heard.

    ``open()`` declares the hello subscription: call it after every other subscription of the
    session (see the module docstring for why).
    """

    def __init__(self, transport: ZenohTransport, name: str) -> None:
        self.transport = transport
        self.name = check_participant(name)
        self.heard: dict[str, float] = {}   # participant -> wall time of its last hello
        self.rejected = 0                    # messages of another type on the hello topic
        self._sub: Any = None
        self._last_hello = -math.inf

    def open(self) -> Greeter:
        if self._sub is None:
            self._sub = self.transport.subscribe(HELLO)
        return self

    def hello(self, t: float = 0.0, *, period_s: float = 0.0) -> None:
        now = time.monotonic()
        if now - self._last_hello >= period_s:
            self._last_hello = now
            self.transport.publish(f"{HELLO}/{self.name}", Hello(max(t, 0.0), self.name))

    def poll(self) -> dict[str, float]:
        """Drain the hellos (another type on the topic is dropped and counted in
        ``rejected``); returns every participant heard, with the wall time of its last hello."""
        if self._sub is not None:
            now = time.monotonic()
            for m in self._sub.drain():
                if not isinstance(m, Hello):
                    self.rejected += 1
                elif m.name != self.name:
                    self.heard[m.name] = now
        return self.heard

    def close(self) -> None:
        """Stop listening to hellos (this session still greets when asked)."""
        if self._sub is not None:
            self._sub.close()
            self._sub = None

    def has_heard(self, names: Iterable[str]) -> bool:
        self.poll()
        return all(n in self.heard for n in names)


class CycleStats:
    """Per-cycle compute times of a loop, overruns (cycles longer than ``dt``), CPU time."""

    def __init__(self, dt: float) -> None:
        self.dt = dt
        self._times: list[float] = []
        self.overruns = 0
        self.missed_deadlines = 0
        self._cpu0 = time.process_time()
        self._wall0 = time.monotonic()
        self._cpu1: float | None = None
        self._wall1: float | None = None

    def start(self) -> None:
        """Start the CPU / wall accounting (the loop begins now)."""
        self._cpu0 = time.process_time()
        self._wall0 = time.monotonic()

    def add(self, seconds: float) -> None:
        self._times.append(seconds)
        if seconds > self.dt:
            self.overruns += 1

    def stop(self) -> None:
        self._cpu1 = time.process_time()
        self._wall1 = time.monotonic()

    @property
    def cycles(self) -> int:
        return len(self._times)

    def summary(self) -> dict[str, Any]:
        cpu1 = time.process_time() if self._cpu1 is None else self._cpu1
        wall1 = time.monotonic() if self._wall1 is None else self._wall1
        cpu, wall = cpu1 - self._cpu0, wall1 - self._wall0
        out: dict[str, Any] = {"cycles": self.cycles, "overruns": self.overruns,
                               "missed_deadlines": self.missed_deadlines,
                               "cpu_s": round(cpu, 4), "wall_s": round(wall, 4),
                               "cpu_percent": round(100.0 * cpu / wall, 2) if wall > 0 else None}
        if self._times:
            ms = np.asarray(self._times) * 1e3
            p50, p99 = np.percentile(ms, [50, 99])
            out.update(cycle_ms_p50=round(float(p50), 4), cycle_ms_p99=round(float(p99), 4),
                       cycle_ms_max=round(float(ms.max()), 4))
        return out


def poll_pause(idle_polls: int, spin: int = 20, sleep_s: float = 5e-5) -> None:
    """Pause between two empty polls: yield for the first ``spin`` ones, then sleep.

    Yielding keeps the reaction time of a waiting loop in the tens of µs; the sleeps afterwards
    leave the CPU to the other processes (the world and the agents share the cores).
    """
    if idle_polls < spin:
        os.sched_yield()
    else:
        time.sleep(sleep_s)


#: the world's wait for targets: the answers take at least an agent's compute time, so it
#: barely spins and sleeps in short steps (it leaves the cores to the agents)
WORLD_SPIN, WORLD_SLEEP = 5, 1e-5
#: an agent's wait for the next tick: it comes one world cycle after the target, so spin a while
AGENT_SPIN, AGENT_SLEEP = 100, 1e-5


def json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if dataclasses.is_dataclass(o) and not isinstance(o, type):
        return dataclasses.asdict(o)
    return str(o)


def write_json_atomic(path: Path, data: Any) -> None:
    """Write ``data`` as JSON to ``path`` via a temporary file and a rename (readers never see
    a partial file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data, indent=2, default=json_default) + "\n")
    os.replace(tmp, path)


def agent_report_path(out_dir: Path, robot_id: int, pid: int) -> Path:
    """Where the agent process ``pid`` of robot ``robot_id`` writes its report (one file per
    process: a restarted robot has one per life)."""
    return Path(out_dir) / "runtime" / f"robot_{robot_id}-{pid}.json"


def load_agent_reports(out_dir: Path, robot_id: int, run_id: str) -> list[dict]:
    """Every report of robot ``robot_id`` in this run, oldest process first (unreadable or
    other runs' files are skipped)."""
    out = []
    for p in (Path(out_dir) / "runtime").glob(f"robot_{robot_id}-*.json"):
        try:
            data = json.loads(p.read_text())
        except (OSError, ValueError):
            continue
        if isinstance(data, dict) and data.get("run_id") == run_id:
            out.append(data)
    return sorted(out, key=lambda d: d.get("started", 0.0))


@dataclass
class ParentWatch:
    """Exit when the process that started us is gone (``--exit-with-parent``)."""

    enabled: bool = False
    ppid: int = field(default_factory=os.getppid)
    _next: float = 0.0

    def parent_gone(self) -> bool:
        if not self.enabled:
            return False
        now = time.monotonic()
        if now < self._next:
            return False
        self._next = now + 0.5
        return os.getppid() != self.ppid
