"""The per-cycle short paths give what the general paths give: the bus's publication without
its look-ups, the compiled kernels' entry points, the controller's check of observation arrays
once per change, the agent's periodic work by next-due cycles, a cycle's states in one call."""

from __future__ import annotations

import numpy as np
import pytest
from test_agent_parts import _neighbours, _points, _state

from dvmc.controller import Observation, VMController
from dvmc.errors import ConfigError
from dvmc.kernels import servo_kernel
from dvmc.kernels.step import compiled_entry, robot_step_entry, robot_step_kernel
from dvmc.messages import Claim, ClaimKind, RobotState, Status
from dvmc.robot import Q_HOME, UR5Model
from dvmc.sim import scenario_from_dict
from dvmc.sim.world import build_agent
from dvmc.transport import InProcessBus

# ------------------------------------------------------------------ bus


def _claim(k: int) -> Claim:
    return Claim("robot/1", float(k), ClaimKind.BLOCK, k)


@pytest.mark.parametrize("latency", [0.0, 0.004])
def test_a_published_topic_reaches_a_subscription_opened_after_its_first_publication(
        latency: float) -> None:
    """The targets of a topic are cached per publishing endpoint: a subscription opened (or
    closed) later changes them at once, with and without a fixed latency."""
    bus = InProcessBus(latency_s=latency)
    pub, a, b = bus.endpoint("p"), bus.endpoint("a"), bus.endpoint("b")
    sa = a.subscribe("claim")
    pub.publish("claim", _claim(0))
    sb = b.subscribe("claim")
    pub.publish("claim", _claim(1))
    sa.close()
    pub.publish("claim", _claim(2))
    bus.advance_to(0.01)
    assert [m.item for m in sb.drain()] == [1, 2]
    assert sa.drain() == []
    st = bus.stats
    assert st.published == 3
    # (a delivery due for a subscription closed meanwhile is discarded)
    assert (st.delivered, st.discarded) == ((4, 0) if latency == 0.0 else (2, 2))
    assert st.pending == 0


@pytest.mark.parametrize("latency", [0.0, 0.004])
def test_the_queue_shows_what_the_next_drain_returns(latency: float) -> None:
    bus = InProcessBus(latency_s=latency)
    pub, rx = bus.endpoint("p"), bus.endpoint("r")
    sub = rx.subscribe("claim")
    assert sub.queue == [] and not sub.queue
    for k in range(3):
        pub.publish("claim", _claim(k))
    bus.advance_to(0.002)
    if latency:
        assert sub.queue == []   # not due yet
        bus.advance_to(0.004)
    queued = list(sub.queue)
    assert [m.item for m in queued] == [0, 1, 2]
    assert sub.drain() == queued and sub.queue == []
    assert rx.received_by_topic == {"claim": 3}


def test_a_bad_message_is_refused_on_a_topic_published_before() -> None:
    bus = InProcessBus()
    pub = bus.endpoint("p")
    bus.endpoint("r").subscribe("claim")
    pub.publish("claim", _claim(0))
    with pytest.raises(Exception, match="not a dvmc message"):
        pub.publish("claim", "not a message")
    assert bus.stats.published == 1


# ------------------------------------------------------------------ kernels


def test_the_compiled_entry_runs_the_kernel_bit_for_bit_and_refuses_a_wrong_dtype() -> None:
    model = UR5Model()
    q = Q_HOME.copy()
    q_d = q + 0.05
    args = (q, q_d, 100.0, model.v_max, model.q_lower, model.q_upper, 0.002)
    a, da, b, db = (np.empty(6) for _ in range(4))
    servo_kernel(*args, a, da)
    compiled_entry(servo_kernel)(*args, b, db)
    assert a.tobytes() == b.tobytes() and da.tobytes() == db.tobytes()
    with pytest.raises(TypeError):
        compiled_entry(servo_kernel)(q.astype(np.float32), *args[1:], b, db)
    assert robot_step_entry is not robot_step_kernel   # numba compiled it
    plain = object()
    assert compiled_entry(plain) is plain   # (a function without a compiled signature)


# ------------------------------------------------------------------ controller


def _run(ctrl: VMController, observations: list[Observation]) -> list[bytes]:
    out = []
    for k, obs in enumerate(observations):
        r = ctrl.step(obs, k * 0.002, 0.002)
        out.append(r.q_d.tobytes() + r.points.tobytes() + r.point_forces.tobytes())
    return out


def test_observation_arrays_checked_once_give_the_floats_of_fresh_arrays(ur5: UR5Model) -> None:
    """The same foreign points and hands handed on for several cycles (as the agent does) give
    the very floats of copies handed every cycle."""
    rng = np.random.default_rng(4)
    base = VMController(ur5, Q_HOME).virtual.kinematics()
    pts = base.points + np.array([0.0, 0.12, 0.05])
    hands = base.tool + rng.normal(scale=0.03, size=(2, 21, 3))
    vel = rng.normal(scale=0.1, size=(2, 21, 3))
    q = Q_HOME.copy()
    shared = [Observation(q, pts, hands, vel)] * 6
    fresh = [Observation(q.copy(), pts.copy(), hands.copy(), vel.copy()) for _ in range(6)]
    lists = [Observation(q.tolist(), pts.tolist(), hands.tolist(), vel.tolist())
             for _ in range(6)]
    a, b, c = (VMController(ur5, Q_HOME) for _ in range(3))
    assert _run(a, shared) == _run(b, fresh) == _run(c, lists)


def test_a_bad_observation_after_good_ones_is_still_refused(ur5: UR5Model) -> None:
    ctrl = VMController(ur5, Q_HOME)
    hands = ctrl.virtual.kinematics().tool + np.zeros((1, 21, 3)) + 0.3
    ctrl.step(Observation(Q_HOME.copy(), hands=hands), 0.0, 0.002)
    with pytest.raises(ConfigError, match="hand_velocities"):
        ctrl.step(Observation(Q_HOME.copy(), hands=hands, hand_velocities=np.zeros((2, 21, 3))),
                  0.002, 0.002)
    with pytest.raises(ConfigError, match="robot_points"):
        ctrl.step(Observation(Q_HOME.copy(), robot_points=np.zeros((4, 2))), 0.002, 0.002)


# ------------------------------------------------------------------ agent


@pytest.mark.parametrize("stride", [1, 3, 7])
def test_periodic_work_by_next_due_cycles_is_the_division_rule(stride: int) -> None:
    """Whatever the cycle numbers (consecutive, skipping, going back), the work due is what
    ``cycle // p > prev // p`` says for every period."""
    sc = scenario_from_dict({"robots": 1})
    agent = build_agent(sc, 1, InProcessBus().endpoint("robot/1"))
    agent._slow_period = 25
    periods = (agent._eval_period, 50, agent._supervisor_period, agent._state_period, 25)
    cycles = list(range(0, 400, stride)) + list(range(100, 160))   # (then back to 100)
    prev = -1
    for cycle in cycles:
        p = prev if prev < cycle else cycle - 1
        due = agent._due if agent._due is not None and prev == p else agent._due_after(p)
        want = [cycle // n > p // n for n in periods]
        got = [cycle >= d for d in due[:5]]
        assert got == want, (cycle, prev)
        if cycle >= due[5]:
            agent._due_after(cycle)
        assert any(want[:3] + want[4:]) <= (cycle >= due[5])
        prev = cycle


def test_the_agents_cycle_on_skipping_numbers_publishes_its_state_every_cycle() -> None:
    sc = scenario_from_dict({"robots": 1})
    bus = InProcessBus()
    agent = build_agent(sc, 1, bus.endpoint("robot/1"))
    sub = bus.endpoint("probe").subscribe("state/robot/1")
    q = agent.ctrl.virtual.q.copy()
    seqs = []
    for k in (0, 1, 2, 5, 9, 3, 4):
        agent.cycle = k
        agent.step(k * 0.002, q)
        seqs += [m.seq for m in sub.drain()]
    assert seqs == [0, 1, 2, 5, 9, 3, 4]


def test_a_cycles_states_taken_in_one_call_are_taken_as_one_by_one() -> None:
    a, b = _points([0.5, 0.0, 0.3]), _points([-0.5, 0.0, 0.3])
    msgs = [_state(2, 0.0, 3, a), _state(3, 0.0, 1, b), _state(2, 0.1, 2, b),
            "not a state", _state(1, 0.1, 9, a), _state(3, 0.1, 2, a),
            _state(2, 0.2, 4, b, status=Status.FROZEN)]
    one, _, _, log_one = _neighbours()
    all_, _, _, log_all = _neighbours()
    for m in msgs:
        one.take(m, 0.2)
    all_.take_all(msgs, 0.2)
    for nbs in (one, all_):
        assert nbs.dropped == 1 and nbs.foreign_dirty
    assert {j: (nb.state.seq, nb.t_heard) for j, nb in one.by_id.items()} == {
        j: (nb.state.seq, nb.t_heard) for j, nb in all_.by_id.items()}
    assert one.heard == all_.heard
    assert list(one.by_id) == list(all_.by_id) == [2, 3]
    assert isinstance(msgs[0], RobotState)


class _Opaque:
    """A transport whose subscriptions show no queue (as over a network)."""

    class _Sub:
        def __init__(self, sub) -> None:
            self._sub = sub

        def drain(self) -> list:
            return self._sub.drain()

        def close(self) -> None:
            self._sub.close()

    def __init__(self, ep) -> None:
        self._ep = ep

    def publish(self, topic, msg) -> None:
        self._ep.publish(topic, msg)

    def subscribe(self, prefix):
        return self._Sub(self._ep.subscribe(prefix))

    def subscribe_many(self, prefixes):
        return self._Sub(self._ep.subscribe_many(prefixes))


def test_an_agent_on_subscriptions_without_a_queue_drains_the_same_messages() -> None:
    sc = scenario_from_dict({"robots": 2, "negotiation": False})
    got = []
    for opaque in (False, True):
        bus = InProcessBus()
        ep = bus.endpoint("robot/1")
        agent = build_agent(sc, 1, _Opaque(ep) if opaque else ep)
        assert agent._peek is not opaque
        other = bus.endpoint("robot/2")
        q = agent.ctrl.virtual.q.copy()
        for k in range(12):
            if k in (2, 7):
                other.publish("claim", Claim("robot/2", k * 0.002, ClaimKind.BLOCK, k))
            agent.step(k * 0.002, q)
        got.append((agent.book.owner(ClaimKind.BLOCK, 2), agent.book.owner(ClaimKind.BLOCK, 7),
                    dict(agent.received), agent.last.q_d.tobytes()))
    assert got[0] == got[1]
    assert got[0][0] == got[0][1] == "robot/2" and got[0][2]["claim"] == 2
