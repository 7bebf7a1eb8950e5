"""Interest management (dvmc.interest): the reach bound, candidate sets, the two-tier feed and
its switching without hand-over (the slow tier always subscribed), on the in-process bus (the
Zenoh side is in tests/test_multirouter.py)."""

from __future__ import annotations

import numpy as np
import pytest

from dvmc.errors import ConfigError
from dvmc.interest import (
    FULL_TOPIC,
    SLOW_TOPIC,
    InterestParams,
    NeighbourFeed,
    candidate_sets,
    point_set_gap,
    reach_bound,
    topic_category,
)
from dvmc.messages import RobotState, Status
from dvmc.robot import UR5Model
from dvmc.transport import InProcessBus


def _random_q(model: UR5Model, rng: np.random.Generator, n: int) -> np.ndarray:
    lo = np.maximum(model.q_lower, -np.pi)
    hi = np.minimum(model.q_upper, np.pi)
    return rng.uniform(lo, hi, size=(n, 6))


def test_reach_bound_bounds_every_sampled_configuration_and_is_tight():
    rng = np.random.default_rng(7)
    model = UR5Model((0.3, -1.2, 0.0), 0.7)
    data = model.create_data()
    r = reach_bound(model)
    far = max(float(np.linalg.norm(model.body_points(data, q) - model.base_position,
                                   axis=1).max()) for q in _random_q(model, rng, 3000))
    assert far <= r
    # tight: within the 2 cm safety and the sampling's shortfall
    assert r < far + 0.05
    # the bound does not depend on where the robot stands
    assert reach_bound(UR5Model()) == pytest.approx(r, abs=1e-12)


def test_candidates_contain_every_pair_that_ever_comes_within_the_margin():
    """Eq. (1) is a superset of what any broad phase with that margin keeps: random arms on a
    dense line (0.5 m pitch, facing rows 1 m apart), random configurations."""
    rng = np.random.default_rng(3)
    bases = {}
    for k in range(6):
        bases[2 * k + 1] = (0.5 * k, -0.5, 0.0)
        bases[2 * k + 2] = (0.5 * k, 0.5, 0.0)
    models = {i: UR5Model(b, 0.0 if b[1] < 0 else np.pi) for i, b in bases.items()}
    reach = {i: reach_bound(m) for i, m in models.items()}
    margin = 0.35
    cand = candidate_sets(bases, reach, margin)
    for i, c in cand.items():  # symmetric, never itself
        assert i not in c
        assert all(i in cand[j] for j in c)
    # a robot 4 stations away on the same side is not a candidate of robot 1...
    assert 9 not in cand[1] or np.linalg.norm(np.subtract(bases[9], bases[1])) <= (
        2 * reach[1] + margin)
    datas = {i: m.create_data() for i, m in models.items()}
    pts = {i: np.stack([models[i].body_points(datas[i], q) for q in _random_q(models[i], rng,
                                                                            300)])
           for i in models}
    close_pairs = 0
    for i in models:
        for j in models:
            if j <= i:
                continue
            gap = np.min(np.linalg.norm(pts[i][:, :, None, :] - pts[j][:, None, :, :], axis=-1),
                         axis=(1, 2))
            if (gap <= margin).any():
                close_pairs += 1
                assert j in cand[i], (i, j, float(gap.min()))
    assert close_pairs > 10  # the sampling did bring neighbours together


def test_point_set_gap_is_the_smallest_distance():
    a = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    b = np.array([[[3.0, 0.0, 0.0], [1.0, 2.0, 0.0]], [[0.0, 0.0, 0.5], [9.0, 9.0, 9.0]]])
    assert point_set_gap(a, b) == pytest.approx([2.0, 0.5])


def test_topic_category_strips_a_trailing_id():
    assert topic_category("state/robot/12") == "state/robot"
    assert topic_category("state/slow/3") == "state/slow"
    assert topic_category("claim") == "claim"
    assert topic_category("negotiation") == "negotiation"
    assert topic_category("") == "*"


def test_near_distance_and_validation():
    p = InterestParams(margin_m=0.3, max_point_speed_m_s=1.0, slow_period=25, eval_period=5,
                       latency_s=0.01)
    assert p.near_distance(0.002) == pytest.approx(0.3 + 2 * 1.0 * (30 * 0.002 + 0.01))
    for kw in ({"margin_m": 0.0}, {"slow_period": 0}, {"eval_period": 1.5},
               {"hysteresis_m": -1.0}, {"enabled": "yes"}):
        with pytest.raises(ConfigError, match="interest"):
            InterestParams(**kw)


def _state(rid: int, seq: int, x: float) -> RobotState:
    pts = np.zeros((12, 3))
    pts[:, 0] = x
    pts[:, 2] = np.linspace(0.0, 0.8, 12)
    return RobotState(rid, seq * 0.002, seq, pts, pts[11], Status.IDLE, -1, False)


def test_feed_switches_tiers_and_never_leaves_a_candidate_unheard():
    """Robot 2 walks away from robot 1 and back: robot 1 demotes it to the slow tier and
    promotes it again; at no cycle is robot 2 unheard for longer than one slow period, and
    while it is near every one of its states arrives."""
    bus = InProcessBus()
    pub = bus.endpoint("robot/2")
    sub_ep = bus.endpoint("robot/1")
    params = InterestParams(slow_period=5, eval_period=1, hysteresis_m=0.1)
    feed = NeighbourFeed(sub_ep, 1, [2, 3], params, 0.002)
    assert feed.near == (2, 3)  # unknown positions: near
    own = _state(1, 0, 0.0).points
    xs = [0.2] * 10 + [3.0] * 30 + [0.2] * 30
    last_heard, longest_silence, heard_near = -1, 0, []
    known: dict[int, np.ndarray] = {}
    for k, x in enumerate(xs):
        st = _state(2, k, x)
        pub.publish(f"{FULL_TOPIC}/2", st)
        if k % params.slow_period == 0:
            pub.publish(f"{SLOW_TOPIC}/2", st)
        got, _ = feed.drain_states()
        seqs = {m.seq for m in got}
        if seqs:
            longest_silence = max(longest_silence, k - last_heard)
            last_heard = k
            known[2] = got[-1].points
        if 2 in feed.near:
            heard_near.append(k in seqs)
        feed.update(own, known)
    assert feed.demotions == 1 and feed.promotions == 1
    assert longest_silence <= params.slow_period
    # near (after the first cycles and the promotion's first delivery): every state heard
    assert sum(heard_near) >= len(heard_near) - 2
    assert feed.near == (2, 3)  # 3 was never heard: still near
    # full rate for the near ones (2, 3), the slow tier for every candidate in one queue
    subs = [s for s in sub_ep._subscriptions if s.prefix.startswith("state")]
    assert sorted(s._prefixes for s in subs) == [
        (f"{FULL_TOPIC}/2",), (f"{FULL_TOPIC}/3",), (f"{SLOW_TOPIC}/2", f"{SLOW_TOPIC}/3")]


def test_feed_without_candidates_hears_everyone():
    bus = InProcessBus()
    a, b = bus.endpoint("robot/1"), bus.endpoint("robot/7")
    feed = NeighbourFeed(a, 1, None, InterestParams(), 0.002)
    b.publish(f"{FULL_TOPIC}/7", _state(7, 1, 5.0))
    got, n_slow = feed.drain_states()
    assert len(got) == 1 and n_slow == 0 and not feed.selective



def test_slow_tier_waits_for_the_evaluation_drain_and_loses_nothing():
    """drain_states(slow=False) (the agent's cycles between two evaluations) drains the near
    robots only; the next drain_states() returns every slow-tier state received meanwhile, in
    order, and counts them as slow."""
    bus = InProcessBus()
    rx, tx2, tx3 = bus.endpoint("robot/1"), bus.endpoint("robot/2"), bus.endpoint("robot/3")
    params = InterestParams(slow_period=2, eval_period=1, hysteresis_m=0.1)
    feed = NeighbourFeed(rx, 1, [2, 3], params, 0.002)
    own = _state(1, 0, 0.0).points
    known = {2: _state(2, 0, 0.2).points, 3: _state(3, 0, 3.0).points}
    feed.update(own, known)                     # 3 is far: demoted, its full rate closed
    assert feed.near == (2,)
    for k in range(2, 6):
        tx2.publish(f"{FULL_TOPIC}/2", _state(2, k, 0.2))
        tx3.publish(f"{FULL_TOPIC}/3", _state(3, k, 3.0))   # not subscribed any more
        tx3.publish(f"{SLOW_TOPIC}/3", _state(3, k, 3.0))
        got, n_slow = feed.drain_states(slow=False)
        assert [(m.robot_id, m.seq) for m in got] == [(2, k)] and n_slow == 0
    got, n_slow = feed.drain_states()
    assert [(m.robot_id, m.seq) for m in got] == [(3, k) for k in range(2, 6)] and n_slow == 4


def test_point_set_gap_matches_the_difference_form_on_random_sets():
    rng = np.random.default_rng(7)
    for _ in range(50):
        a = rng.uniform(-2, 2, (12, 3))
        b = rng.uniform(-2, 2, (int(rng.integers(1, 20)), 12, 3))
        want = np.array([np.linalg.norm(a[:, None] - s[None], axis=2).min() for s in b])
        assert np.allclose(point_set_gap(a, b), want, atol=1e-9)
    # a touching pair (distance 0) stays 0, not NaN from rounding
    a = rng.uniform(-1, 1, (12, 3))
    assert point_set_gap(a, a[None])[0] == pytest.approx(0.0, abs=1e-7)


def test_gap_kernel_cutoff_is_exact_within_and_a_lower_bound_beyond():
    """With a finite cutoff the kernel gives the exact gap of every set it cannot rule out,
    and for the others a value above the cutoff that is a lower bound of the exact gap."""
    from dvmc.kernels import point_set_gaps_kernel

    rng = np.random.default_rng(11)
    for _ in range(50):
        a = rng.uniform(-0.5, 0.5, (12, 3))
        b = rng.uniform(-0.5, 0.5, (8, 12, 3)) + rng.uniform(-3, 3, (8, 1, 3))
        exact = point_set_gap(a, b)
        cut = float(rng.uniform(0.2, 1.5))
        got = np.empty(8)
        point_set_gaps_kernel(a, b.reshape(-1, 3), 12, cut, got)
        within = exact <= cut
        assert np.allclose(got[within], exact[within], atol=1e-12)
        assert (got[~within] > cut).all() and (got[~within] <= exact[~within] + 1e-12).all()


def test_subscribe_many_is_one_queue_for_several_prefixes():
    bus = InProcessBus()
    rx, tx = bus.endpoint("robot/1"), bus.endpoint("robot/2")
    sub = rx.subscribe_many(["negotiation/bid/2", "negotiation/release/2", "negotiation/bid/3"])
    pts = np.zeros((12, 3))
    m = [RobotState(k, 0.0, k, pts, pts[-1], Status.IDLE) for k in range(4)]
    tx.publish("negotiation/bid/2", m[0])
    tx.publish("negotiation/release/2", m[1])
    tx.publish("negotiation/bid/4", m[2])   # not subscribed
    tx.publish("negotiation/bid/3", m[3])
    bus.advance_to(1.0)
    assert [x.robot_id for x in sub.drain()] == [0, 1, 3] and sub.drain() == []
    sub.close()
    tx.publish("negotiation/bid/2", m[0])
    bus.advance_to(2.0)
    assert sub.drain() == []
    with pytest.raises(ConfigError, match="topic_prefixes"):
        rx.subscribe_many([])
