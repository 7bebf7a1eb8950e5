"""The tool centre point's table stop: the tool grasps 15 mm above the table (a 3 cm block's
centre), its table barrier is a bounded force (150 N), and a sum of other springs larger than
that (a person's hand appearing beside an arm switches on ten hand springs at once, up to about
450 N) must not drive it through the table top, on which its contact is judged."""

from __future__ import annotations

import numpy as np
import pytest

from dvmc.components import TanhSpring
from dvmc.controller import ControllerParams, Observation, VMController, table_stops
from dvmc.robot import Q_HOME, TOOL_INDEX, UR5Model

DT = 0.002


def _lowest_tool_z(ur5: UR5Model, margin: float | None, steps: int = 600) -> float:
    """A goal spring of 395 N (more than twice the barrier's peak) pulls the tool to 5 cm
    below the table top, straight under it; the lowest virtual tool height over ``steps``
    cycles."""
    p = ControllerParams(goal_spring=TanhSpring(20000.0, 400.0), table_stop_margin=margin)
    ctrl = VMController(ur5, Q_HOME, p)
    tool = ctrl.virtual.kinematics().tool
    ctrl.set_target(np.array([tool[0], tool[1], p.table_z - 0.05]), 0.0, speed=2.0)
    low = np.inf
    for k in range(steps):
        ctrl.step(Observation(q_measured=ctrl.virtual.q.copy()), k * DT, DT)
        low = min(low, float(ctrl.virtual.kinematics().tool[2]) - p.table_z)
    return low


def test_a_tool_pulled_harder_than_its_table_barrier_stops_above_the_table(
        ur5: UR5Model) -> None:
    """Without the stops the tool goes through the table top; with them it lands on its stop,
    ``table_stop_margin`` above it, and goes no lower."""
    assert _lowest_tool_z(ur5, None) < -0.005
    low = _lowest_tool_z(ur5, 0.005)
    assert low == pytest.approx(0.005, abs=1e-3)
    assert low > 0.0


@pytest.mark.parametrize("margin", [0.0, 0.005, 0.02])
def test_the_tool_stop_is_the_margin_above_the_table(ur5: UR5Model, margin: float) -> None:
    """The tool centre point has no radius: its stop is the margin itself; off with the rest."""
    stops = table_stops(ControllerParams(table_stop_margin=margin), ur5.point_geometry)
    assert stops[TOOL_INDEX] == margin
    off = table_stops(ControllerParams(table_stop_margin=None), ur5.point_geometry)
    assert np.all(off == -np.inf)
