"""Tests of dvmc.negotiation: stall detection, the rules of Section III-B and the protocol.

Everything here is hand-made: bid sets with known answers for :func:`decide`, and two to four
:class:`Negotiator` instances exchanging their messages through a tiny in-test bus (:class:`Bus`)
with a chosen latency / ordering, driven at the controller period (2 ms). No robot simulation.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from dvmc.errors import ConfigError
from dvmc.messages import NegotiationBid, PriorityRelease
from dvmc.negotiation import (
    NegotiationParams,
    Negotiator,
    OwnInfo,
    StallDetector,
    decide,
)

DT = 0.002
STALLED = 6.0      # ρ above the 4 N threshold
FREE = 0.0
YIELD = (False, True)
PRIORITY = (True, False)
NORMAL = (True, True)


# ---------------------------------------------------------------------------- helpers
def bid(robot_id: int, *, round_id: int = 0, t: float = 0.0, stalled: bool = True,
        resting: bool = False, handling: bool = False, nearest: float = 0.5,
        target_distance: float = 0.5, count: int = 0, position=(0.0, 0.0, 0.0)
        ) -> NegotiationBid:
    return NegotiationBid(robot_id, round_id, t, stalled, resting, handling, nearest,
                          target_distance, count, np.asarray(position, dtype=float))


def own(rho: float = FREE, *, resting: bool = False, handling: bool = False,
        nearest: float = 0.2, target=(0.0, 0.0, 0.1), position=(0.3, 0.0, 0.1),
        target_distance: float | None = None) -> OwnInfo:
    target = np.asarray(target, dtype=float)
    position = np.asarray(position, dtype=float)
    if target_distance is None:
        target_distance = float(np.linalg.norm(target - position))
    return OwnInfo(rho, resting, handling, nearest, target, target_distance, position)


class Bus:
    """Hand-driven message exchange between negotiators.

    Each :meth:`step` advances the clock by ``DT`` and calls every (non-silent) negotiator's
    ``update`` with the messages due for it; what it publishes is queued for every *other*
    negotiator and delivered ``latency(src, dst, msg)`` cycles later (default 1: next cycle).
    ``reverse=True`` hands each inbox over in reverse arrival order.
    """

    def __init__(self, negs, latency=None, reverse: bool = False) -> None:
        self.negs = {n.id: n for n in negs}
        self.latency = latency or (lambda src, dst, msg: 1)
        self.reverse = reverse
        self.pending: dict[int, list] = {i: [] for i in self.negs}
        self.cycle = 0
        self.t = 0.0
        self.silent: set[int] = set()
        self.sent: list[tuple[float, int, object]] = []
        self.modes: dict[int, tuple[bool, bool]] = {}
        self._seq = 0

    def step(self, scene, holder_alive: dict[int, bool] | None = None):
        """``scene``: id → OwnInfo kwargs (dict) or a callable ``(id, negotiator) → OwnInfo``."""
        self.cycle += 1
        self.t += DT
        outs = {}
        for i, n in self.negs.items():
            if i in self.silent:
                continue
            due = sorted(m for m in self.pending[i] if m[0] <= self.cycle)
            self.pending[i] = [m for m in self.pending[i] if m[0] > self.cycle]
            msgs = [m[2] for m in due]
            if self.reverse:
                msgs.reverse()
            info = scene(i, n) if callable(scene) else own(**scene[i])
            alive = True if holder_alive is None else holder_alive.get(i, True)
            self.modes[i], outs[i] = n.update(self.t, info, msgs, holder_alive=alive)
        for i, out in outs.items():
            for m in out:
                self.sent.append((self.t, i, m))
                for j in self.negs:
                    if j != i:
                        self._seq += 1
                        self.pending[j].append(
                            (self.cycle + self.latency(i, j, m), self._seq, m))
        return self.modes

    def run_until(self, scene, cond, max_cycles: int = 5000, **kw) -> int:
        for k in range(max_cycles):
            self.step(scene, **kw)
            if cond():
                return k + 1
        raise AssertionError(f"condition not met within {max_cycles} cycles")

    def bids(self) -> list[tuple[float, int, NegotiationBid]]:
        return [(t, i, m) for t, i, m in self.sent if isinstance(m, NegotiationBid)]

    def releases(self) -> list[tuple[float, int, PriorityRelease]]:
        return [(t, i, m) for t, i, m in self.sent if isinstance(m, PriorityRelease)]


def negotiators(n: int, params: NegotiationParams | None = None, seed: int = 0):
    return [Negotiator(i, params, seed=seed) for i in range(n)]


def stalled_scene(n: int, **kw) -> dict[int, dict]:
    """``n`` robots, all stalled, each with its own target 0.3 m away (rule iv only)."""
    return {i: dict(rho=STALLED, target=(0.0, 0.1 * i, 0.1), position=(0.3, 0.1 * i, 0.1), **kw)
            for i in range(n)}


def decided(negs) -> bool:
    return all(n.holder is not None for n in negs)


FAST = NegotiationParams(stall_hold_s=0.0)


# ---------------------------------------------------------------------------- stall detector
class TestStallDetector:
    def test_above_threshold_shorter_than_hold_is_not_a_stall(self):
        d = StallDetector(threshold=4.0, hold_s=0.3)
        for k in range(149):                       # 0 … 0.296 s: 0.296 s < 0.3 s above
            assert d.update(k * DT, 5.0) is False
        assert d.detected_at is None
        assert d.update(0.299, 5.0) is False

    def test_held_long_enough_is_a_stall_detected_at_the_right_time(self):
        d = StallDetector(threshold=4.0, hold_s=0.3)
        t0 = 1.0
        for k in range(149):
            assert not d.update(t0 + k * DT, 4.5)
        assert d.update(t0 + 150 * DT, 4.5)        # 0.3 s after the first sample above
        assert d.detected_at == pytest.approx(t0 + 0.3)
        assert d.update(t0 + 151 * DT, 10.0)       # stays stalled, detection time kept
        assert d.detected_at == pytest.approx(t0 + 0.3)

    def test_accumulated_clock_reaches_the_hold(self):
        # t += 0.002 accumulates rounding error; the stall must still come at 150 steps
        d = StallDetector(threshold=4.0, hold_s=0.3)
        t, n = 0.0, 0
        while not d.update(t, 5.0):
            t += DT
            n += 1
            assert n < 1000
        assert n == 150

    def test_dip_below_threshold_resets(self):
        d = StallDetector(threshold=4.0, hold_s=0.3)
        for k in range(100):
            d.update(k * DT, 5.0)
        d.update(100 * DT, 3.0)                    # dip (at threshold is not above either)
        for k in range(101, 101 + 149):
            assert not d.update(k * DT, 5.0), k
        assert d.update((101 + 150) * DT, 5.0)
        assert d.detected_at == pytest.approx((101 + 150) * DT)

    def test_stall_ends_when_rho_drops_and_can_be_detected_again(self):
        d = StallDetector(threshold=4.0, hold_s=0.1)
        d.update(0.0, 5.0)
        assert d.update(0.1, 5.0)
        assert not d.update(0.102, 4.0)            # exactly the threshold: not above
        assert not d.stalled
        assert not d.update(0.2, 5.0)
        assert d.update(0.3, 5.0)
        assert d.detected_at == pytest.approx(0.3)

    def test_zero_hold_is_the_raw_test(self):
        d = StallDetector(threshold=4.0, hold_s=0.0)
        assert not d.update(0.0, 4.0)
        assert d.update(0.002, 4.0001)
        assert d.detected_at == pytest.approx(0.002)
        assert not d.update(0.004, 1.0)
        assert d.update(0.006, 7.0)
        assert d.detected_at == pytest.approx(0.006)

    @pytest.mark.parametrize("rho", [math.nan, math.inf, -math.inf])
    def test_non_finite_rho_is_an_error(self, rho):
        d = StallDetector()
        with pytest.raises(ConfigError, match="rho"):
            d.update(0.0, rho)

    def test_negotiator_rejects_nan_rho(self):
        n = Negotiator(0)
        with pytest.raises(ConfigError, match="rho"):
            n.update(0.0, own(math.nan), [])

    @pytest.mark.parametrize("kw", [dict(threshold=0.0), dict(threshold=-1.0),
                                    dict(hold_s=-0.1), dict(threshold=math.nan)])
    def test_bad_parameters(self, kw):
        with pytest.raises(ConfigError):
            StallDetector(**kw)


class TestParams:
    @pytest.mark.parametrize("kw", [dict(alpha=0.0), dict(window_s=-1.0), dict(settle_s=0.0),
                                    dict(lease_s=math.nan), dict(local_radius_m=0.0),
                                    dict(stall_hold_s=-0.1), dict(near_target_m=-0.06)])
    def test_invalid(self, kw):
        with pytest.raises(ConfigError):
            NegotiationParams(**kw)

    def test_paper_defaults(self):
        p = NegotiationParams()
        assert p.rho_threshold == 4.0
        assert p.near_target_m == pytest.approx(0.06)
        assert p.local_radius_m is None            # all robots take part (paper's setting)


# ---------------------------------------------------------------------------- decide()
P = NegotiationParams()


class TestRules:
    def test_empty_bid_set_is_an_error(self):
        with pytest.raises(ConfigError):
            decide([], P, seed=0)

    def test_rule_i_resting_never_wins(self):
        for r in range(50):
            d = decide([bid(0, round_id=r, resting=True, target_distance=0.0, handling=True,
                            nearest=0.01),
                        bid(1, round_id=r, count=10)], P, seed=3)
            assert d.winner == 1
            assert d.participants == (0, 1)
            assert 0 not in d.probabilities

    def test_rule_i_all_resting_gives_no_winner(self):
        d = decide([bid(0, resting=True), bid(1, resting=True, handling=True, nearest=0.0)],
                   P, seed=0)
        assert d.winner is None
        assert d.rule == "none"
        assert d.participants == (0, 1)
        assert d.probabilities == {}

    @pytest.mark.parametrize("r", range(20))
    def test_rule_ii_handling_near_beats_near_target(self, r):
        bids = [bid(0, round_id=r, target_distance=0.001),           # rule (iii)
                bid(1, round_id=r, handling=True, nearest=0.10, count=50),  # rule (ii)
                bid(2, round_id=r)]
        d = decide(bids, P, seed=r)
        assert (d.winner, d.rule) == (1, "ii")
        assert d.probabilities == {1: 1.0}

    @pytest.mark.parametrize("nearest", [0.25, 0.26, 1.0])
    def test_rule_ii_handling_but_far_does_not_count(self, nearest):
        bids = [bid(0, target_distance=0.03),
                bid(1, handling=True, nearest=nearest)]
        d = decide(bids, P, seed=0)
        assert (d.winner, d.rule) == (0, "iii")

    def test_rule_ii_needs_handling(self):
        d = decide([bid(0, nearest=0.01), bid(1, target_distance=0.0)], P, seed=0)
        assert (d.winner, d.rule) == (1, "iii")

    @pytest.mark.parametrize("r", range(20))
    def test_rule_iii_near_target_beats_others(self, r):
        bids = [bid(0, round_id=r, target_distance=0.061),
                bid(1, round_id=r, target_distance=0.059, count=50),
                bid(2, round_id=r, target_distance=0.3)]
        d = decide(bids, P, seed=r)
        assert (d.winner, d.rule) == (1, "iii")

    def test_rule_iv_draw_among_all_eligible(self):
        winners = set()
        for r in range(200):
            bids = [bid(0, round_id=r), bid(1, round_id=r), bid(2, round_id=r),
                    bid(3, round_id=r, resting=True)]
            d = decide(bids, P, seed=1)
            assert d.rule == "iv"
            assert set(d.probabilities) == {0, 1, 2}
            assert sum(d.probabilities.values()) == pytest.approx(1.0)
            winners.add(d.winner)
        assert winners == {0, 1, 2}

    @pytest.mark.parametrize("rule", ["ii", "iii"])
    def test_ties_inside_a_rule_are_broken_by_the_draw(self, rule):
        if rule == "ii":
            cand = dict(handling=True, nearest=0.1)
        else:
            cand = dict(target_distance=0.02)
        wins = {1: 0, 3: 0}
        for r in range(300):
            bids = [bid(0, round_id=r), bid(1, round_id=r, **cand),
                    bid(2, round_id=r), bid(3, round_id=r, **cand)]
            d = decide(bids, P, seed=5)
            assert d.rule == rule
            assert d.winner in (1, 3)
            assert set(d.probabilities) == {1, 3}
            wins[d.winner] += 1
        assert min(wins.values()) > 100            # both drawn, ~150 each

    def test_draw_inside_rule_uses_the_counters(self):
        wins = {0: 0, 1: 0}
        for r in range(2000):
            bids = [bid(0, round_id=r, target_distance=0.01, count=0),
                    bid(1, round_id=r, target_distance=0.01, count=3), bid(2, round_id=r)]
            d = decide(bids, P, seed=2)
            wins[d.winner] += 1
        p1 = math.exp(-3) / (1 + math.exp(-3))
        se = math.sqrt(p1 * (1 - p1) / 2000)
        assert abs(wins[1] / 2000 - p1) < 4 * se

    def test_permutations_give_the_same_decision(self):
        for r in range(30):
            bids = [bid(0, round_id=r, count=1, t=0.01), bid(1, round_id=r, count=0, t=0.02),
                    bid(2, round_id=r, count=2, t=0.0), bid(3, round_id=r, t=0.03),
                    bid(4, round_id=r, resting=True)]
            ref = decide(bids, P, seed=11)
            for perm in itertools.permutations(bids):
                d = decide(list(perm), P, seed=11)
                assert d == ref

    def test_first_bid_of_a_robot_counts(self):
        first = bid(1, t=0.0, target_distance=0.01)           # rule (iii)
        again = bid(1, t=0.01, target_distance=0.5)
        for order in ([first, again, bid(0)], [again, bid(0), first]):
            d = decide(order, P, seed=0)
            assert d.participants == (0, 1)
            assert (d.winner, d.rule) == (1, "iii")

    def test_draw_depends_on_seed_and_round_only(self):
        """Fields irrelevant to the rules (times, positions, stall flag, distances that keep the
        same group) never change the outcome; the same (seed, round) always does the same."""
        rng = np.random.default_rng(0)
        for r in range(100):
            ref = decide([bid(i, round_id=r, count=c) for i, c in enumerate((0, 1, 1))],
                         P, seed=7)
            noisy = [bid(i, round_id=r, count=c, t=float(rng.uniform(0, 100)),
                         stalled=bool(rng.integers(2)), position=rng.normal(size=3),
                         nearest=float(rng.uniform(0.3, 2.0)),
                         target_distance=float(rng.uniform(0.07, 2.0)))
                     for i, c in enumerate((0, 1, 1))]
            assert decide(noisy, P, seed=7) == ref
        # ... nor do bidders outside the chosen group (resting ones, rule-iv ones under (iii))
        for r in range(100):
            core = [bid(0, round_id=r), bid(1, round_id=r, count=1)]
            ref = decide(core, P, seed=7).winner
            extra = [bid(5, round_id=r, resting=True), bid(6, round_id=r, resting=True)]
            assert decide(core + extra, P, seed=7).winner == ref
            near = [bid(i, round_id=r, target_distance=0.01, count=i) for i in (0, 1)]
            ref = decide(near, P, seed=7).winner
            assert decide(near + [bid(2, round_id=r), bid(3, round_id=r)], P, 7).winner == ref
        # ... and the seed and the round do matter
        w = lambda seed, r: decide([bid(i, round_id=r) for i in range(3)], P, seed).winner  # noqa: E731
        assert [w(0, r) for r in range(40)] != [w(1, r) for r in range(40)]
        assert len({w(0, r) for r in range(40)}) == 3

    def test_group_of_one_needs_no_draw(self):
        d = decide([bid(4, count=1000)], P, seed=0)
        assert (d.winner, d.rule) == (4, "iv")
        assert d.probabilities == {4: 1.0}

    def test_huge_counts_do_not_overflow(self):
        d = decide([bid(0, count=10**6), bid(1, count=10**6 + 1)],
                   NegotiationParams(alpha=50.0), seed=0)
        assert all(math.isfinite(p) for p in d.probabilities.values())
        assert d.winner == 0                        # exp(-50) relative weight for robot 1


# ---------------------------------------------------------------------------- fairness
def _freqs(counts, alpha, n_rounds, seed=0):
    params = NegotiationParams(alpha=alpha)
    wins = np.zeros(len(counts))
    for r in range(n_rounds):
        d = decide([bid(i, round_id=r, count=c) for i, c in enumerate(counts)], params, seed)
        wins[d.winner] += 1
    return wins / n_rounds


class TestFairness:
    @pytest.mark.parametrize("seed", [0, 1])
    def test_biased_draw_matches_the_paper_distribution(self, seed):
        counts, alpha, n = (0, 1, 2), 1.0, 4000
        w = np.exp(-alpha * np.array(counts, dtype=float))
        p = w / w.sum()                             # 0.665, 0.245, 0.090
        freq = _freqs(counts, alpha, n, seed)
        se = np.sqrt(p * (1 - p) / n)
        assert np.all(np.abs(freq - p) < 4 * se), (freq, p)
        d = decide([bid(i, count=c) for i, c in enumerate(counts)], NegotiationParams(), 0)
        assert [d.probabilities[i] for i in range(3)] == pytest.approx(p)

    def test_equal_counts_give_a_uniform_draw(self):
        n = 3000
        freq = _freqs((4, 4, 4), 1.0, n)
        se = math.sqrt((1 / 3) * (2 / 3) / n)
        assert np.all(np.abs(freq - 1 / 3) < 4 * se), freq

    @staticmethod
    def _spread(alpha: float, n_robots: int, n_rounds: int, seed: int) -> tuple[int, int]:
        """Repeated rounds with the winner's counter incremented: (final, worst) max-min."""
        params = NegotiationParams(alpha=alpha)
        c = [0] * n_robots
        worst = 0
        for r in range(n_rounds):
            d = decide([bid(i, round_id=r, count=c[i]) for i in range(n_robots)], params, seed)
            c[d.winner] += 1
            worst = max(worst, max(c) - min(c))
        assert sum(c) == n_rounds
        return max(c) - min(c), worst

    def test_biased_draw_evens_out_the_counts(self):
        n_rounds, seeds = 300, range(4)
        biased = [self._spread(1.0, 3, n_rounds, s) for s in seeds]
        for final, worst in biased:
            assert worst <= 5, biased              # never more than ~2 % of the total apart
            assert final <= 4, biased
        # sanity: without bias (alpha -> 0) the draw is a plain uniform one and the counts
        # drift apart like a random walk (spread ~ sqrt(n_rounds))
        uniform = [self._spread(1e-9, 3, n_rounds, s) for s in seeds]
        worst_b = np.mean([w for _, w in biased])
        worst_u = np.mean([w for _, w in uniform])
        assert worst_u > 3 * worst_b, (uniform, biased)
        assert worst_u > 12


# ---------------------------------------------------------------------------- protocol
class TestProtocol:
    def test_two_stalled_robots_one_winner_then_release(self):
        params = NegotiationParams()               # default 0.3 s debounce
        negs = negotiators(2, params, seed=4)
        bus = Bus(negs)
        scene = stalled_scene(2)
        bus.run_until(scene, lambda: decided(negs))
        # both bid in the same cycle, once the stall had held 0.3 s (first sample at 0.002)
        bids = bus.bids()
        assert [i for _, i, _ in bids] == [0, 1]
        assert all(t == pytest.approx(0.002 + 0.3) for t, _, _ in bids)
        assert all(m.round_id == 0 and m.stalled and m.count == 0 for _, _, m in bids)
        t_first = bids[0][0]
        assert bus.t == pytest.approx(t_first + params.window_s + params.settle_s, abs=DT)
        # same holder everywhere, exactly one prioritised
        w = negs[0].holder
        assert negs[1].holder == w
        assert [n.prioritised for n in negs].count(True) == 1
        loser = 1 - w
        assert bus.modes[w] == PRIORITY
        assert bus.modes[loser] == YIELD
        assert negs[w].count == 1 and negs[loser].count == 0
        assert all(n.counts == {w: 1} for n in negs)
        t_decision = bus.t
        # priority holds while the winner is on its way
        for _ in range(100):
            bus.step(scene)
            assert bus.modes[w] == PRIORITY and bus.modes[loser] == YIELD
        assert bus.releases() == []
        # the winner reaches its target (and nobody is stalled any more)
        scene[w]["position"] = scene[w]["target"]
        scene[0]["rho"] = scene[1]["rho"] = FREE
        bus.step(scene)
        (t_rel, src, rel), = bus.releases()
        assert (src, rel.robot_id, rel.round_id) == (w, w, 0)
        assert bus.modes[w] == NORMAL and negs[w].epoch == 1
        assert bus.modes[loser] == YIELD           # has not heard the release yet
        bus.step(scene)
        assert bus.modes == {0: NORMAL, 1: NORMAL}
        assert all(n.epoch == 1 and n.holder is None for n in negs)
        for n in negs:
            (entry,) = n.log
            assert {"t", "round", "participants", "rule", "winner",
                    "resolved_after_s"} <= set(entry)
            assert entry["t"] == pytest.approx(t_decision)
            assert (entry["round"], entry["participants"], entry["rule"], entry["winner"]) == (
                0, [0, 1], "iv", w)
            assert entry["resolved_after_s"] == pytest.approx(t_rel - t_decision)
            assert entry["ended_by"] in ("reached", "release")
        assert n.summary()["negotiations"] == 1

    def test_target_change_ends_the_priority(self):
        negs = negotiators(2, FAST)
        bus = Bus(negs)
        scene = stalled_scene(2)
        bus.run_until(scene, lambda: decided(negs))
        w = negs[0].holder
        scene[w]["target"] = (0.5, 0.5, 0.5)       # the task moved on
        bus.step(scene)
        assert len(bus.releases()) == 1
        assert negs[w].log[-1]["ended_by"] == "reached"

    def test_winner_still_handling_keeps_the_priority(self):
        negs = negotiators(2, FAST)
        bus = Bus(negs)
        scene = stalled_scene(2)
        bus.run_until(scene, lambda: decided(negs))
        w = negs[0].holder
        scene[w] |= dict(position=scene[w]["target"], handling=True)
        for _ in range(20):
            bus.step(scene)
        assert bus.releases() == [] and negs[w].prioritised
        scene[w]["handling"] = False
        bus.step(scene)
        assert len(bus.releases()) == 1

    def test_winner_times_out_after_max_priority(self):
        params = NegotiationParams(stall_hold_s=0.0, max_priority_s=0.2, lease_s=0.1)
        negs = negotiators(3, params)
        bus = Bus(negs)
        scene = stalled_scene(3)
        bus.run_until(scene, lambda: decided(negs))
        w = negs[0].holder
        t_dec = bus.t
        bus.run_until(scene, lambda: bus.releases() != [])
        assert bus.t == pytest.approx(t_dec + 0.2, abs=1.5 * DT)
        assert negs[w].log[0]["ended_by"] == "timeout"
        bus.step(scene)
        assert all(n.log[0]["ended_by"] in ("timeout", "release", "caught up") for n in negs)
        assert all(n.epoch >= 1 for n in negs)

    def test_three_robots_rule_ii_winner_on_every_instance(self):
        for seed in range(5):
            negs = negotiators(3, FAST, seed=seed)
            bus = Bus(negs)
            scene = stalled_scene(3)
            scene[2] |= dict(handling=True, nearest=0.1)
            bus.run_until(scene, lambda negs=negs: decided(negs))
            assert [n.holder for n in negs] == [2, 2, 2]
            assert bus.modes == {0: YIELD, 1: YIELD, 2: PRIORITY}
            assert all(n.log[0]["rule"] == "ii" for n in negs)

    def test_two_rounds_started_at_once_make_one_decision(self):
        """Both robots open 'their' round in the same cycle: it is the same round (the epoch)."""
        for seed in range(8):
            negs = negotiators(2, FAST, seed=seed)
            bus = Bus(negs)
            scene = stalled_scene(2)
            bus.step(scene)
            assert len(bus.bids()) == 2            # both bid in cycle 1
            bus.run_until(scene, lambda negs=negs: decided(negs))
            for _ in range(30):
                bus.step(scene)
            assert negs[0].holder == negs[1].holder
            assert [len(n.log) for n in negs] == [1, 1]
            assert negs[0].log[0]["winner"] == negs[1].log[0]["winner"]
            assert len(bus.bids()) == 2            # nobody bids during the priority period

    def test_non_bidder_receiving_bids_also_yields(self):
        negs = negotiators(3, FAST)
        bus = Bus(negs)
        scene = stalled_scene(3)
        scene[2]["rho"] = FREE                     # not stalled: takes no part, but yields
        bus.run_until(scene, lambda: decided(negs))
        assert negs[2].log[0]["participants"] == [0, 1]
        assert negs[2].holder in (0, 1) and bus.modes[2] == YIELD

    @staticmethod
    def _staggered(latency=None, reverse=False, seed=0):
        """Robots 0, 1, 2 start stalling 0, 10 and 20 ms apart (all inside the 50 ms window),
        robot 3 60 ms after robot 0 (outside the window, before the decision at 70 ms)."""
        negs = negotiators(4, FAST, seed=seed)
        bus = Bus(negs, latency=latency, reverse=reverse)
        starts = {0: 0.1, 1: 0.11, 2: 0.12, 3: 0.16}

        def scene(i, n):
            return own(STALLED if bus.t >= starts[i] - 1e-9 else FREE,
                       target=(0.0, 0.1 * i, 0.1), position=(0.3, 0.1 * i, 0.1))

        bus.run_until(scene, lambda: decided(negs))
        t_dec = bus.t
        for _ in range(20):
            bus.step(scene)
        return negs, bus, t_dec

    def test_late_and_reordered_bids_give_the_same_decision(self):
        ref_negs, _, ref_t = self._staggered()
        ref = ref_negs[0].log[0]
        assert ref["participants"] == [0, 1, 2]   # robot 3's bid came after the window
        assert all(n.log[0] == ref for n in ref_negs)
        for k in range(6):
            rng = np.random.default_rng(k)
            # jitter below settle_s (20 ms = 10 cycles): 1 … 9 cycles, hence reordering too
            jitter = lambda s, d, m, rng=rng: int(rng.integers(1, 10))  # noqa: E731
            negs, bus, t_dec = self._staggered(latency=jitter, reverse=bool(k % 2))
            assert t_dec == pytest.approx(ref_t)
            for n in negs:
                (e,) = n.log
                assert (e["round"], e["participants"], e["rule"], e["winner"]) == (
                    ref["round"], ref["participants"], ref["rule"], ref["winner"])
                assert e["t"] == pytest.approx(ref["t"])
            assert len({n.holder for n in negs}) == 1

    def test_staggered_decision_is_the_same_for_every_seed_on_every_robot(self):
        winners = set()
        for seed in range(12):
            negs, _, _ = self._staggered(reverse=True, seed=seed,
                                         latency=lambda s, d, m: 3 if s > d else 1)
            assert len({n.holder for n in negs}) == 1
            winners.add(negs[0].holder)
        assert winners <= {0, 1, 2}                # robot 3 (late) can never win this round
        assert len(winners) >= 2

    def test_bid_for_a_past_epoch_is_ignored(self):
        negs = negotiators(2, FAST)
        bus = Bus(negs)
        scene = stalled_scene(2)
        bus.run_until(scene, lambda: decided(negs))
        w = negs[0].holder
        scene[w]["position"] = scene[w]["target"]
        scene[0]["rho"] = scene[1]["rho"] = FREE
        bus.step(scene)
        bus.step(scene)
        assert all(n.epoch == 1 and n.holder is None for n in negs)
        n = negs[0]
        stale = bid(1, round_id=0, t=bus.t, handling=True, nearest=0.01, target_distance=0.0)
        for _ in range(100):
            bus.t += DT
            mode, out = n.update(bus.t, own(FREE), [stale] if _ == 0 else [])
            assert mode == NORMAL and out == []
        assert n.epoch == 1 and n.holder is None and len(n.log) == 1
        assert 0 not in n._rounds

    def test_bid_from_a_later_epoch_catches_a_lagging_robot_up(self):
        n = Negotiator(0, FAST)
        n.update(0.0, own(FREE), [])
        mode, out = n.update(0.002, own(STALLED), [bid(1, round_id=3, t=0.0)])
        assert n.epoch == 3
        assert [m.round_id for m in out] == [3]    # its own bid joins round 3
        for k in range(2, 40):
            mode, out = n.update(k * DT, own(STALLED), [])
        assert n.holder in (0, 1) and n.log[0]["round"] == 3

    def test_release_from_a_later_epoch_catches_a_lagging_robot_up(self):
        n = Negotiator(0, FAST)
        mode, out = n.update(0.0, own(FREE), [PriorityRelease(1, 2, 0.0)])
        assert n.epoch == 3 and mode == NORMAL and out == []
        mode, out = n.update(0.002, own(FREE), [PriorityRelease(1, 1, 0.0)])  # stale
        assert n.epoch == 3

    def test_all_resting_bidders_make_a_void_round(self):
        negs = negotiators(2, FAST)
        bus = Bus(negs)
        scene = stalled_scene(2, resting=True)
        bus.run_until(scene, lambda: all(n.log for n in negs))
        for n in negs:
            e = n.log[0]
            assert (e["winner"], e["rule"], e["participants"]) == (None, "none", [0, 1])
            assert e["resolved_after_s"] == 0.0
            assert n.epoch == 1 and n.holder is None and n.count == 0
        assert bus.modes == {0: NORMAL, 1: NORMAL}
        for _ in range(200):
            bus.step(scene)
            assert bus.modes == {0: NORMAL, 1: NORMAL}
        assert not any(n.counts for n in negs)

    def test_silent_bidder_delays_nobody(self):
        params = FAST
        for seed in range(6):
            negs = negotiators(3, params, seed=seed)
            bus = Bus(negs)
            scene = stalled_scene(3)
            bus.step(scene)                        # all three bid in cycle 1 ...
            t_first = bus.t
            bus.silent.add(2)                      # ... then robot 2 never answers again
            live = negs[:2]
            bus.run_until(scene, lambda live=live: decided(live))
            assert bus.t <= t_first + params.window_s + params.settle_s + DT + 1e-12
            assert negs[0].holder == negs[1].holder
            assert negs[0].log[0]["participants"] == [0, 1, 2]
            if negs[0].holder == 2:
                # the silent robot won: its state is no longer heard, the others move on
                assert bus.modes[0] == bus.modes[1] == YIELD
                bus.step(scene, holder_alive={0: False, 1: False})
                assert all(n.holder is None or n.holder != 2 for n in live)
                assert all(n.epoch >= 1 for n in live)
                assert all(n.log[0]["ended_by"] in ("lease", "caught up") for n in live)

    def test_silent_prioritised_robot_loses_its_priority_to_holder_alive(self):
        negs = negotiators(3, FAST)
        bus = Bus(negs)
        scene = stalled_scene(3)
        bus.run_until(scene, lambda: decided(negs))
        w = negs[0].holder
        others = [i for i in range(3) if i != w]
        bus.silent.add(w)
        bus.step(scene)
        assert all(bus.modes[i] == YIELD for i in others)
        bus.step(scene, holder_alive={i: False for i in others})
        assert all(bus.modes[i] == NORMAL for i in others)
        assert all(negs[i].epoch == 1 and negs[i].log[0]["ended_by"] == "lease"
                   for i in others)

    def test_silent_prioritised_robot_expires_after_max_priority_plus_lease(self):
        params = NegotiationParams(stall_hold_s=0.0, max_priority_s=0.4, lease_s=0.2)
        negs = negotiators(3, params)
        bus = Bus(negs)
        scene = stalled_scene(3)
        bus.run_until(scene, lambda: decided(negs))
        w = negs[0].holder
        others = [i for i in range(3) if i != w]
        t_dec = bus.t
        bus.silent.add(w)                          # crashes: no release ever comes
        while negs[others[0]].holder == w:
            bus.step(scene)
            if negs[others[0]].holder == w:
                assert all(bus.modes[i] == YIELD for i in others)
            assert bus.t < t_dec + 2.0
        t_end = bus.t
        assert t_end == pytest.approx(t_dec + params.max_priority_s + params.lease_s, abs=1.5 * DT)
        assert all(negs[i].holder != w for i in others)
        assert all(negs[i].log[0]["ended_by"] == "lease" for i in others)
        assert all(negs[i].log[0]["resolved_after_s"] == pytest.approx(
            params.max_priority_s + params.lease_s, abs=1.5 * DT) for i in others)
        # the survivors (still stalled) negotiate again among themselves
        bus.run_until(scene, lambda: all(negs[i].holder is not None for i in others))
        assert negs[others[0]].holder == negs[others[1]].holder
        assert negs[others[0]].holder in others

    def test_no_bid_without_neighbours(self):
        n = Negotiator(0, FAST)
        for k in range(200):
            mode, out = n.update(k * DT, own(STALLED, nearest=math.inf, handling=True), [])
            assert mode == NORMAL and out == []
        assert n.stall.stalled                     # in stall, but nobody to negotiate with
        assert n.log == []

    def test_rule_ii_bid_without_stall(self):
        n = Negotiator(0)                          # default debounce: no stall at all here
        mode, out = n.update(0.0, own(FREE, handling=True, nearest=0.1), [])
        (b,) = out
        assert isinstance(b, NegotiationBid)
        assert (b.stalled, b.handling, b.nearest_robot_m, b.round_id) == (False, True, 0.1, 0)
        # alone in its round, it wins it after the window
        for k in range(1, 40):
            mode, out = n.update(k * DT, own(FREE, handling=True, nearest=0.1), [])
            assert out == []
        assert n.prioritised and mode == PRIORITY and n.log[0]["rule"] == "ii"

    @pytest.mark.parametrize("kw", [dict(handling=True, nearest=0.25),
                                    dict(handling=True, nearest=0.4),
                                    dict(handling=False, nearest=0.01)])
    def test_no_bid_without_stall_and_rule_ii(self, kw):
        n = Negotiator(0, FAST)
        for k in range(50):
            mode, out = n.update(k * DT, own(FREE, **kw), [])
            assert mode == NORMAL and out == []

    def test_rule_ii_robot_beats_the_stalled_one(self):
        for seed in range(6):
            negs = negotiators(2, FAST, seed=seed)
            bus = Bus(negs)
            scene = {0: dict(rho=STALLED, target_distance=0.01),
                     1: dict(rho=FREE, handling=True, nearest=0.1)}
            bus.run_until(scene, lambda negs=negs: decided(negs))
            assert [n.holder for n in negs] == [1, 1]
            assert bus.modes == {0: YIELD, 1: PRIORITY}

    def test_local_radius(self):
        """Robots 0, 1 conflict; robot 2 is 0.4 m away (inside 0.5 m), robot 3 2 m away."""
        params = NegotiationParams(stall_hold_s=0.0, local_radius_m=0.5)
        negs = negotiators(4, params, seed=1)
        bus = Bus(negs)
        pos = {0: (0.0, 0.0, 0.1), 1: (0.2, 0.0, 0.1), 2: (0.1, 0.4, 0.1), 3: (2.0, 0.0, 0.1)}
        scene = {0: dict(rho=STALLED, position=pos[0], nearest=0.2),
                 1: dict(rho=STALLED, position=pos[1], nearest=0.2),
                 2: dict(rho=FREE, position=pos[2], nearest=0.4),
                 3: dict(rho=STALLED, position=pos[3], nearest=1.8)}  # stalled, but alone
        bus.run_until(scene, lambda: decided(negs))
        assert all(n.log[0]["participants"] == [0, 1] for n in negs)  # robot 3 did not bid
        w = negs[0].holder
        assert {n.holder for n in negs} == {w}
        assert bus.modes[w] == PRIORITY
        assert bus.modes[1 - w] == YIELD
        assert bus.modes[2] == YIELD               # within the radius of the holder
        assert bus.modes[3] == NORMAL              # far: keeps working
        assert not negs[3].yielding

    def test_repeated_rounds_even_out_the_counters(self):
        """Three robots stalled for good; the winner reaches its target at once. Over many
        rounds every instance agrees on every winner and the counters stay level."""
        negs = negotiators(3, FAST, seed=9)
        bus = Bus(negs)

        def scene(i, n):
            target = (0.0, 0.1 * i, 0.1)
            return own(STALLED, target=target, target_distance=0.3,
                       position=target if n.prioritised else (0.3, 0.1 * i, 0.1))

        n_rounds = 60
        bus.run_until(scene, lambda: all(len(n.log) >= n_rounds for n in negs), 10_000)
        logs = [[(e["round"], e["winner"], tuple(e["participants"])) for e in n.log[:n_rounds]]
                for n in negs]
        assert logs[0] == logs[1] == logs[2]
        assert [r for r, _, _ in logs[0]] == list(range(n_rounds))
        assert all(p == (0, 1, 2) for _, _, p in logs[0])
        c = np.bincount([w for _, w, _ in logs[0]], minlength=3)
        assert c.max() - c.min() <= 3, c
        # no two robots ever prioritised at once (checked by replaying with a state check)
        negs = negotiators(3, FAST, seed=9)
        bus = Bus(negs)
        for _ in range(1000):
            bus.step(scene)
            assert sum(n.prioritised for n in negs) <= 1
            assert list(bus.modes.values()).count(PRIORITY) <= 1
