"""Agent-level behaviour around silent neighbours (lease expiry)."""

from __future__ import annotations

import numpy as np

from dvmc.messages import Claim, ClaimKind, RobotState, Status
from dvmc.sim import scenario_from_dict
from dvmc.sim.world import build_agent
from dvmc.transport import InProcessBus


def test_silent_neighbour_claims_released_but_held_block_stays_used():
    sc = scenario_from_dict({"robots": 2, "negotiation": False})
    bus = InProcessBus()
    agent = build_agent(sc, 1, bus.endpoint("robot/1"))
    other = bus.endpoint("robot/2")
    q = agent.ctrl.virtual.q.copy()
    pts = np.tile([0.4, 0.0, 0.3], (12, 1))
    # robot 2 claims block 5 and cell 9, and reports holding block 3
    other.publish("claim", Claim("robot/2", 0.0, ClaimKind.BLOCK, 5))
    other.publish("claim", Claim("robot/2", 0.0, ClaimKind.CELL, 9))
    other.publish("state/robot/2", RobotState(2, 0.0, 0, pts, pts[-1], Status.HOLDING, 3))
    agent.step(0.0, q)
    assert agent.book.owner(ClaimKind.BLOCK, 5) == "robot/2"
    assert not agent.book.done(ClaimKind.BLOCK, 3)
    # then silence: beyond the 2 s lease its claims are freed ...
    t = 0.0
    for _ in range(1200):
        t += 0.002
        agent.step(t, q)
    assert agent.book.owner(ClaimKind.BLOCK, 5) != "robot/2"
    assert agent.book.is_free(ClaimKind.CELL, 9) or agent.book.owner(ClaimKind.CELL, 9) == \
        "robot/1"
    # ... but the block still in its gripper is not offered to anyone
    assert agent.book.done(ClaimKind.BLOCK, 3)
    kinds = [e[1] for e in agent.events]
    assert "lease_expired" in kinds and "block_stranded" in kinds
    # and its last known body points are still avoided (not forgotten)
    assert len(agent.foreign_points()) == 12
