"""``dvmc agent --robot ID``: one robot's controller as its own process, over Zenoh.

The controller is :class:`dvmc.agent.RobotAgent`, built by :func:`dvmc.sim.world.build_agent`
exactly as the in-process world builds it; only its transport is a Zenoh session (wrapped by
:class:`~dvmc.runtime.faults.FaultyTransport` when faults are injected). The process feeds it
its arm's measured joints (``arm/state/<id>``) and sends back its joint target
(``arm/target/<id>``):

Lockstep (default)
    On each ``ClockTick(t_k, k)`` the agent drains, steps once with the joint state of cycle
    ``k`` (already received: the world publishes it before the tick on the same link) and
    publishes ``JointTarget(t_k)``. If several ticks are pending (the agent fell behind) only
    the newest is answered; the skipped ones are counted.
Real time (``--mode realtime``)
    The agent runs its own loop at 1/dt on the wall clock with the latest joint state, its
    time being the state's time plus the wall time since it arrived. Cycles whose compute took
    longer than ``dt`` are counted as overruns, deadlines missed by more than a cycle as
    ``missed_deadlines`` (the loop then resynchronises instead of bursting).

Every control topic carries one message type (:mod:`dvmc.runtime.common`); a message of another
type is dropped and counted in ``rejected_messages``. A real arm's bridge reports a latched
fault with :class:`ArmFault` on ``arm/fault/<id>``: the agent then holds.

The agent exits on :class:`Stop` (``runtime/stop``, normal end), when it has heard nothing from
the world for ``world_timeout_s`` (wall clock), on SIGTERM/SIGINT, or (``--exit-with-parent``)
when its parent is gone; in every case it writes its report ``<out>/runtime/robot_<id>-<pid>.json``
(cycle statistics, CPU time, dropped messages, its events) for the world to merge. It also flushes
that report every 2500 cycles, so that the world still has most of the events of an agent that is
killed (``"final": false`` in the file, ``report: "partial"`` in the summary).

Joining mid-task: an agent that starts while the run is going on (it sees clock ticks before it
was ready) greets the live participants (from the world's :class:`Roster`), asks the world to
replay the claim history (:class:`Join` on ``runtime/join/<id>``; the claims then arrive on
``runtime/replay/<id>``, closed by a :class:`ReplayEnd`) and feeds it to its claim book before
its first cycle, so
it never claims a block already placed. If it is a restart of a robot that held claims, it
releases them first (it does not know what its previous life was doing). Its virtual robot
starts at the arm's measured joints (not at the home pose), and its cycle counter at the world's
step, so its state sequence numbers continue those of a previous life (the other robots drop
states whose sequence number is not newer than the last one they have).
"""

from __future__ import annotations

import contextlib
import logging
import os
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from dvmc import seeds
from dvmc.events import EventKind
from dvmc.messages import (
    ArmFault,
    Claim,
    ClaimAction,
    ClockTick,
    Join,
    JointState,
    JointTarget,
    Ready,
    ReplayEnd,
    Roster,
    Stop,
)
from dvmc.proc import SignalLatch
from dvmc.runtime.common import (
    AGENT_SLEEP,
    AGENT_SPIN,
    ARM_FAULT,
    CLOCK,
    JOIN,
    READY,
    REPLAY,
    ROSTER,
    STOP,
    CycleStats,
    Greeter,
    ParentWatch,
    RuntimeOptions,
    agent_report_path,
    poll_pause,
    wait_until_listening,
    write_json_atomic,
)
from dvmc.runtime.faults import FaultConfig, FaultyTransport
from dvmc.sim import Scenario
from dvmc.sim.world import build_agent
from dvmc.transport.zenoh_transport import ZenohConfig, ZenohTransport

log = logging.getLogger(__name__)

HELLO_EVERY = 25        # cycles between two hellos during the run (for joiners)
FLUSH_EVERY = 2500      # cycles between two flushes of the report (5 s at 500 Hz)
IDLE_CHECK_EVERY = 64   # empty polls between two checks of stop / silence / signals
FAULT_CHECK_EVERY = 5   # real-time cycles between two checks of the arm's fault notices


class _Exit(Exception):
    def __init__(self, reason: str, code: int = 0) -> None:
        super().__init__(reason)
        self.reason = reason
        self.code = code


class AgentProcess:
    """One robot agent over Zenoh (see the module docstring). ``run()`` returns an exit code."""

    def __init__(
        self, scenario: Scenario, robot_id: int, zenoh_cfg: ZenohConfig, *,
        options: RuntimeOptions | None = None, faults: FaultConfig | None = None,
        out_dir: str | Path = "results/world", exit_with_parent: bool = False,
        late: Iterable[int] = (),
    ) -> None:
        self.scenario = scenario
        self.late = set(late)
        self.id = robot_id
        self.name = f"robot/{robot_id}"
        self.zcfg = zenoh_cfg
        self.opts = options or RuntimeOptions()
        self.faults = faults or FaultConfig(seed=scenario.seed)
        self.out = Path(out_dir)
        self.watch = ParentWatch(exit_with_parent)
        self.dt = scenario.run.dt
        self.stats = CycleStats(self.dt)
        self._latch = SignalLatch()
        self.transport: ZenohTransport | None = None
        self.ft: Any = None
        self.agent: Any = None
        self.joined = False
        self.skipped_ticks = 0
        self.stale_states = 0
        self.rejected = 0
        self.replayed = 0
        self.released_on_join = 0
        self.first_t: float | None = None
        self.last_t: float | None = None
        self._last_heard = time.monotonic()
        self._tick: ClockTick | None = None   # newest tick seen
        self._first_step: int | None = None   # step of the first tick seen
        self._t_release = -np.inf             # a joiner's releases were stamped at this time
        self._js: JointState | None = None
        self._js_wall = 0.0
        self._started = time.time()
        self.held: str | None = None   # a real arm's latched fault: no more cycles
        self._greeter: Greeter | None = None

    # ------------------------------------------------------------------ helpers
    def _check_exit(self) -> None:
        if self._latch.name is not None:
            raise _Exit(f"signal {self._latch.name}")
        if self.watch.parent_gone():
            raise _Exit("the launching process is gone", 1)
        for m in self._stop.drain():
            if isinstance(m, Stop):
                raise _Exit("stop")
            self.rejected += 1

    def _drain_ticks(self) -> ClockTick | None:
        newest = None
        for m in self._clock.drain():
            if not isinstance(m, ClockTick):
                self.rejected += 1
                continue
            if self._first_step is None:
                self._first_step = m.step
            if newest is None or m.step > newest.step:
                newest = m
        if newest is not None:
            self._last_heard = time.monotonic()
            if self._tick is None or newest.step > self._tick.step:
                self._tick = newest
        return newest

    def _drain_states(self, now: float) -> None:
        for m in self._states.drain():
            if not isinstance(m, JointState) or m.robot_id != self.id:
                self.rejected += 1
                continue
            if self._js is None or m.t > self._js.t:
                self._js, self._js_wall = m, now
                self._last_heard = now

    def _others(self) -> set[str]:
        names = {"world"} | {h.agent_id for h in self.scenario.humans if h.kind == "task"}
        return names | {s.agent_id for s in self.scenario.robots
                        if s.id != self.id and s.id not in self.late}

    # ------------------------------------------------------------------ start-up
    def _handshake(self) -> None:
        """Greet until the world starts; join mid-task if it started without us."""
        g = self._greeter
        others = self._others()
        ready = False
        deadline = time.monotonic() + self.opts.startup_timeout_s
        while True:
            self._check_exit()
            g.hello(period_s=self.opts.hello_period_s)
            tick = self._drain_ticks()  # the world ticks in both modes
            if tick is not None:
                # heard from the very first cycle: a normal start (the world waited for us, or
                # we would have missed no claim); else the run went on without us: join
                if self._first_step == 0:
                    return
                self._join(tick)
                return
            if not ready and g.has_heard(others):
                ready = True
                log.info("%s: heard every participant; ready", self.name)
            if ready:
                self.transport.publish(f"{READY}/{self.id}", Ready(self.id))
            if time.monotonic() >= deadline:
                raise _Exit(f"start-up handshake timed out after {self.opts.startup_timeout_s} s"
                            f" (heard {sorted(g.heard)} of {sorted(others)})", 1)
            time.sleep(self.opts.hello_period_s / 4)

    def _join(self, tick: ClockTick) -> None:
        """The run is going on: greet the live participants, get the claim history."""
        self.joined = True
        tr, g = self.transport, self._greeter
        log.info("%s: the run is already at t=%.3f s: joining", self.name, tick.t)
        deadline = time.monotonic() + self.opts.startup_timeout_s
        live: set[str] | None = None
        while True:
            self._check_exit()
            g.hello(period_s=self.opts.hello_period_s)
            live = self._drain_roster(live)
            self._drain_ticks()
            if live is not None:
                need = live | {"world"} | {h.agent_id for h in self.scenario.humans
                                           if h.kind == "task"}
                if g.has_heard(need):
                    break
            if time.monotonic() >= deadline:
                raise _Exit("joining: the live participants never answered", 1)
            time.sleep(0.002)
        tr.publish(f"{JOIN}/{self.id}", Join(self.id))
        done = False
        while not done:
            self._check_exit()
            done = self._drain_replay()
            self._drain_ticks()
            if time.monotonic() >= deadline:
                raise _Exit("joining: the world never replayed the claims", 1)
            if not done:
                time.sleep(0.002)
        self._replay.close()
        book = self.agent.book
        # a restart: release whatever a previous life of this robot still holds
        t_rel = self._tick.t if self._tick is not None else tick.t
        self._t_release = t_rel  # the first cycle comes after it (new claims must be later)
        for kind, item in book.held_by(self.name):
            rel = Claim(self.name, t_rel, kind, item, ClaimAction.RELEASE)
            book.ingest(rel)
            tr.publish(Claim.TOPIC, rel)
            self.released_on_join += 1
        log.info("%s: joined: %d claims replayed, %d of a previous life released", self.name,
                 self.replayed, self.released_on_join)

    def _drain_roster(self, live: set[str] | None) -> set[str] | None:
        """The other live robots by the newest :class:`Roster` (``live`` if none came)."""
        for m in self._roster.drain():
            if isinstance(m, Roster):
                live = {f"robot/{i}" for i in m.robots if i != self.id}
            else:
                self.rejected += 1
        return live

    def _drain_replay(self) -> bool:
        """Feed the replayed claims to the claim book; True at the :class:`ReplayEnd` (every
        replayed claim came before it, on the same link). Other types are dropped."""
        for m in self._replay.drain():
            if isinstance(m, Claim):
                self.agent.book.ingest(m)  # the agent's own claim subscription never sees these
                self.replayed += 1
            elif isinstance(m, ReplayEnd):
                if m.count != self.replayed:
                    log.warning("%s: %d replayed claims arrived, the world sent %d", self.name,
                                self.replayed, m.count)
                return True
            else:
                self.rejected += 1
        return False

    # ------------------------------------------------------------------ loops
    def _step(self, t: float, q: np.ndarray) -> None:
        t0 = time.perf_counter()
        if self.first_t is None:
            self.first_t = t
            if self.joined:
                # the arm is wherever it was held (a restart: where the previous life left
                # it): start the virtual robot there, at rest, heading for its rest target,
                # instead of pulling the arm back to the home pose in one jump
                self.agent.ctrl.virtual.reset(q)
                self.agent.ctrl.restart_goal(t)
        if isinstance(self.ft, FaultyTransport):
            self.ft.advance(t)
        q_d = self.agent.step(t, q)
        self.transport.publish(f"{JointTarget.TOPIC}/{self.id}", JointTarget(self.id, t, q_d))
        self.stats.add(time.perf_counter() - t0)
        self.last_t = t

    def _check_arm_fault(self, js: JointState | None) -> None:
        """A real arm's bridge latched a fault (``arm/fault/<id>``): hold from now on.

        The agent stops stepping (its arm is not moving: the bridge no longer commands it), so
        it publishes one last state with status ``frozen`` (:meth:`RobotAgent.report_frozen`)
        and then nothing: the other robots keep its last published points, treat it as frozen
        at once (avoided, not negotiated with) and release its claims at their next check.
        """
        for m in self._arm_fault.drain():
            if not isinstance(m, ArmFault) or m.robot_id != self.id:
                self.rejected += 1
                continue
            self.held = f"arm fault (code {m.code}) at t={m.t:.3f} s"
            log.warning("%s: %s (%s): holding (no more control cycles)", self.name,
                        self.held, m.fault.value)
            if self.agent is not None:
                self.agent.log_event(m.t, EventKind.ARM_FAULT, {"code": m.code})
                # tell the others at once (a last state "frozen"), not only by silence
                self.agent.report_frozen(m.t)
            return

    def _service(self, t: float) -> None:
        self._greeter.hello(t)
        self._greeter.poll()
        self._roster.drain()

    def _lockstep(self) -> None:
        last = -1
        if self.joined and self._tick is not None:
            last = self._tick.step  # the release was stamped at this tick: start after it
        idle = 0
        while True:
            self._drain_ticks()
            tick = self._tick
            if tick is not None and tick.step > last:
                now = time.monotonic()
                self._drain_states(now)
                js = self._js
                if js is None:
                    last = tick.step
                    continue
                if js.t < tick.t - 1e-9:
                    self.stale_states += 1
                if last >= 0:
                    self.skipped_ticks += tick.step - last - 1
                self.agent.cycle = tick.step
                self._step(tick.t, js.q)
                last = tick.step
                idle = 0
                if tick.step % HELLO_EVERY == 0:
                    self._service(tick.t)
                    self._check_exit()
                if self.stats.cycles % FLUSH_EVERY == 0:
                    self._report("running", final=False)
                continue
            if self._latch.name is not None:
                self._check_exit()
            if idle % IDLE_CHECK_EVERY == 0:
                self._check_exit()
                if time.monotonic() - self._last_heard > self.opts.world_timeout_s:
                    raise _Exit(f"no tick from the world for {self.opts.world_timeout_s:g} s", 1)
            poll_pause(idle, AGENT_SPIN, AGENT_SLEEP)
            idle += 1

    def _realtime(self) -> None:
        dt = self.dt
        next_t = time.monotonic()
        last_t = self._t_release
        n = loops = 0
        while True:
            loops += 1
            now = time.monotonic()
            if now < next_t:
                time.sleep(next_t - now)
                now = time.monotonic()
            if now - next_t > dt:
                self.stats.missed_deadlines += int((now - next_t) / dt)
                next_t = now
            next_t += dt
            self._drain_states(now)
            self._drain_ticks()
            js = self._js
            if self.held is None and loops % FAULT_CHECK_EVERY == 0:
                self._check_arm_fault(js)
            if js is not None and self.held is None:
                t = js.t + (now - self._js_wall)
                if t <= last_t:
                    t = last_t + 1e-6
                if n == 0:
                    self.agent.cycle = int(round(t / dt))  # continue a previous life's seq
                self._step(t, js.q)
                last_t = t
                n += 1
                if n % FLUSH_EVERY == 0:
                    self._report("running", final=False)
            if loops % HELLO_EVERY == 0:
                self._service(max(last_t, 0.0))
                self._check_exit()
                if time.monotonic() - self._last_heard > self.opts.world_timeout_s:
                    raise _Exit(f"no state from the world for {self.opts.world_timeout_s:g} s",
                                1)
            elif self._latch.name is not None:
                self._check_exit()

    # ------------------------------------------------------------------ run
    def run(self) -> int:
        reason, code = "", 0
        with self._latch:
            try:
                self._open()
                self._handshake()
                if not self._replay.closed:
                    self._replay.close()  # only a joiner needs it (closed after its replay)
                self.stats.start()
                self._last_heard = time.monotonic()
                if self.opts.mode == "lockstep":
                    self._lockstep()
                else:
                    self._realtime()
            except _Exit as exc:
                reason, code = exc.reason, exc.code
            except Exception as exc:  # a bug or a transport failure: still report, then exit 1
                log.exception("%s: crashed", self.name)
                reason, code = f"crashed: {type(exc).__name__}: {exc}", 1
            finally:
                self.stats.stop()
        level = logging.INFO if code == 0 else logging.WARNING
        log.log(level, "%s: exiting: %s", self.name, reason)
        try:
            self._report(reason)
        finally:
            if self.transport is not None:
                with contextlib.suppress(Exception):
                    self.transport.close()
        return code

    def _open(self) -> None:
        if not wait_until_listening(self.zcfg.connect_endpoints, self.opts.startup_timeout_s):
            raise _Exit(f"nothing listens on {list(self.zcfg.connect_endpoints)}", 1)
        tr = ZenohTransport(self.name, self.zcfg)
        self.transport = tr
        self.ft = tr
        if self.faults.active:
            self.ft = FaultyTransport(tr, self.faults,
                                      np.random.default_rng([self.faults.seed, self.id,
                                                             seeds.AGENT_FAULTS]))
        self.agent = build_agent(self.scenario, self.id, self.ft)
        self._states = tr.subscribe(f"{JointState.TOPIC}/{self.id}")
        self._clock = tr.subscribe(CLOCK)
        self._stop = tr.subscribe(STOP)
        self._roster = tr.subscribe(ROSTER, queue_maxlen=4)
        self._arm_fault = tr.subscribe(f"{ARM_FAULT}/{self.id}", queue_maxlen=4)
        self._replay = tr.subscribe(f"{REPLAY}/{self.id}")
        self._greeter = Greeter(tr, self.name).open()  # subscribed last (see common)

    def _report(self, reason: str, *, final: bool = True) -> None:
        """Write the report (``final=False``: a flush while running, so that the world still
        has this agent's events and statistics if it is killed)."""
        a = self.agent
        info: dict[str, Any] = {}
        events: list = []
        if a is not None:
            info = {"dropped_messages": a.dropped_messages, "finished": a.finished,
                    "hand_observations": {str(h): n for h, n in
                                          sorted(a.hand_observations.items())},
                    "traffic": a.traffic()}
            if a.negotiator is not None:
                info.update(a.negotiator.summary())
            events = [e.entry() for e in a.events]
        stats = self.stats.summary()
        tr = self.transport
        if tr is not None:
            s = tr.stats
            stats.update(published=s.published, received=s.received,
                         dropped_malformed=s.dropped_malformed,
                         received_by_topic=tr.received_by_topic)
        if isinstance(self.ft, FaultyTransport):
            stats.update(self.ft.stats())
        stats.update(mode=self.opts.mode, exit_reason=reason, joined_mid_task=self.joined,
                     skipped_ticks=self.skipped_ticks, stale_joint_states=self.stale_states,
                     rejected_messages=self.rejected + (self._greeter.rejected
                                                        if self._greeter is not None else 0),
                     claims_replayed=self.replayed,
                     claims_released_on_join=self.released_on_join,
                     first_t=self.first_t, last_t=self.last_t, held=self.held)
        write_json_atomic(agent_report_path(self.out, self.id, os.getpid()), {
            "run_id": self.zcfg.run_id, "robot_id": self.id, "pid": os.getpid(),
            "started": self._started, "final": final, "info": info, "stats": stats,
            "events": events,
        })


def run_agent(scenario: Scenario, robot_id: int, zenoh_cfg: ZenohConfig, **kw: Any) -> int:
    """Run robot ``robot_id``'s agent process to the end; returns its exit code."""
    return AgentProcess(scenario, robot_id, zenoh_cfg, **kw).run()
