"""The virtual joints' speed bound (``VirtualRobotParams.speed_bound``): the integrator clips
each joint's new speed at ``±v_max`` before the position update (closed form), the compiled
step and the Pinocchio-built integration apply it alike, and without a bound nothing changes.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from dvmc import kernels as K
from dvmc.controller import ControllerParams, Observation, VMController
from dvmc.errors import ConfigError
from dvmc.robot import NQ, Q_HOME, UR5Model, VirtualRobotParams, VirtualUR5

H = 0.002


def test_the_integrator_clips_each_joint_speed_before_the_position_update() -> None:
    q = np.linspace(-0.5, 0.5, NQ)
    v = np.array([0.5, -0.5, 0.9, -0.9, 0.0, 0.2])
    a = np.array([1000.0, -1000.0, 10.0, -10.0, 3000.0, -50.0])
    lo, hi = np.full(NQ, -np.inf), np.full(NQ, np.inf)
    v_max = np.full(NQ, 1.0)
    q_new, v_new = np.empty(NQ), np.empty(NQ)
    assert K.integrate_kernel(q, v, a, H, lo, hi, v_max, q_new, v_new)
    expected = np.clip(v + H * a, -1.0, 1.0)
    np.testing.assert_array_equal(v_new, expected)
    np.testing.assert_array_equal(q_new, q + H * expected)
    assert v_new[0] == 1.0 and v_new[1] == -1.0 and v_new[4] == 1.0   # the clipped joints
    # no bound: the very floats of the unclipped semi-implicit Euler step
    assert K.integrate_kernel(q, v, a, H, lo, hi, np.full(NQ, np.inf), q_new, v_new)
    np.testing.assert_array_equal(v_new, v + H * a)
    np.testing.assert_array_equal(q_new, q + H * (v + H * a))


@pytest.mark.parametrize("bad", [0.0, -0.5, 1.5, float("nan"), "fast"])
def test_the_speed_bound_is_validated(bad) -> None:
    with pytest.raises(ConfigError) as err:
        VirtualRobotParams(speed_bound=bad)
    assert err.value.field == "speed_bound"
    assert VirtualRobotParams().speed_bound == 1.0


def _running(bound: float | None) -> tuple[VMController, np.ndarray]:
    """A controller at the home pose whose virtual joints all start at 3× the UR5's speed
    limits, and those limits [rad/s]."""
    model = UR5Model((0.0, 0.0, 0.0), 0.0)
    p = ControllerParams()
    p = replace(p, virtual=replace(p.virtual, speed_bound=bound))
    ctrl = VMController(model, Q_HOME.copy(), params=p)
    vmax = np.asarray(model.v_max, dtype=float)
    ctrl.virtual.v = 3.0 * vmax * np.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0])
    return ctrl, vmax


@pytest.mark.parametrize("bound", [1.0, 0.25])
def test_the_compiled_step_holds_the_virtual_joints_within_the_bound(bound: float) -> None:
    ctrl, vmax = _running(bound)
    ref = VirtualUR5(ctrl.virtual.model, ctrl.virtual.q.copy(), ctrl.params.virtual)
    np.testing.assert_array_equal(ref.speed_max, bound * vmax)
    for k in range(20):
        ctrl.step(Observation(q_measured=ctrl.virtual.q.copy()), k * H, H)
        assert np.all(np.abs(ctrl.virtual.v) <= bound * vmax)
    # the first steps are at the bound (the joints start far above it)
    free, _ = _running(None)
    free.step(Observation(q_measured=free.virtual.q.copy()), 0.0, H)
    assert np.any(np.abs(free.virtual.v) > vmax)    # unbounded: still above the UR5's limits
