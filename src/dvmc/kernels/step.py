"""One robot's whole control step as one compiled call (numba): forward kinematics and the
WORLD Jacobian of the virtual UR5 (:mod:`dvmc.kernels.chain`), the virtual mechanism
(:func:`dvmc.kernels.mechanism_kernel`, or :func:`dvmc.kernels.fitted_mechanism_kernel` with
the fitted capsules), the articulated-body algorithm for ``q̈``, the table stop
(:func:`dvmc.kernels.table_stop_kernel`) and the semi-implicit Euler step with the hard stops
(:func:`dvmc.kernels.integrate_kernel`): what :meth:`dvmc.controller.VMController.step` did
with Pinocchio's ``computeJointJacobians`` and ``aba`` around the mechanism kernel, in one call
with few arguments (each argument of a compiled call costs about 80 ns to pass).

The constants of a robot are packed into one read-only vector (:func:`pack_constants`, layout
``C_*``): the header (number of fitted capsule ends, 0 for the 12 points), the mechanism's
parameters ``sp``, the body point table ``geo``, the chain table (:mod:`dvmc.kernels.chain`),
the base placement, the joints' hard stops, and for the fitted avoidance ``csp``, ``cgeo`` and
``ctab``. Checked against the Pinocchio path in ``tests/test_chain.py``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, types

from dvmc.kernels import (
    _B,
    _F,
    _I,
    _R1,
    _R2,
    _R3,
    _W2,
    N_POINTS,
    ROW_POINTS,
    SP_SIZE,
    SP_TABLE_Z,
    TABLE_STOP_BIT,
    _integrate,
    _mechanism,
    _table_stop,
)
from dvmc.kernels.chain import CH_AXIS, CH_SIZE, N_JOINTS, _aba, _fk, _jacobian
from dvmc.kernels.fitted import CSP_SIZE, _fitted_mechanism

GEO_COLS = 6
C_NE = 0                                   # number of fitted capsule ends (0: the 12 points)
C_SP = 4
C_GEO = C_SP + SP_SIZE
C_CHAIN = C_GEO + N_POINTS * GEO_COLS
C_H0 = C_CHAIN + N_JOINTS * CH_SIZE
C_LO = C_H0 + 16
C_HI = C_LO + N_JOINTS
C_VMAX = C_HI + N_JOINTS                   # the virtual joints' speed bounds [rad/s] (inf: none)
C_CSP = C_VMAX + N_JOINTS
C_CAPS = C_CSP + CSP_SIZE                  # cgeo (n_e, 8), then ctab (n_e / 2, 3)

#: the step's status: the state was advanced; ρ was not finite (nothing was integrated); the
#: new state was not finite (``qva`` holds it and ``q̈``)
STEP_OK, STEP_NONFINITE_RHO, STEP_DIVERGED = 0, 1, 2

_C1 = types.Array(types.float64, 1, "C", readonly=True)


def pack_constants(sp: np.ndarray, geo: np.ndarray, chain: np.ndarray, base: np.ndarray,
                   stop_lo: np.ndarray, stop_hi: np.ndarray, csp: np.ndarray | None = None,
                   cgeo: np.ndarray | None = None, ctab: np.ndarray | None = None,
                   speed_max: np.ndarray | None = None) -> np.ndarray:
    """The read-only constant vector of :func:`robot_step_kernel` (layout ``C_*``); the fitted
    avoidance's ``csp``, ``cgeo`` (2C, 8) and ``ctab`` (C, 3) all or none; ``speed_max`` the
    joints' speed bounds [rad/s] (None: none)."""
    fitted = cgeo is not None
    n_e = len(cgeo) if fitted else 0
    c = np.zeros(C_CAPS + 8 * n_e + 3 * (n_e // 2))
    c[C_NE] = n_e
    c[C_SP:C_SP + SP_SIZE] = sp
    c[C_GEO:C_CHAIN] = np.asarray(geo, dtype=float).reshape(-1)
    c[C_CHAIN:C_H0] = np.asarray(chain, dtype=float).reshape(-1)
    c[C_H0:C_LO] = np.asarray(base, dtype=float).reshape(-1)
    c[C_LO:C_HI] = stop_lo
    c[C_HI:C_VMAX] = stop_hi
    c[C_VMAX:C_CSP] = np.inf if speed_max is None else speed_max
    if fitted:
        c[C_CSP:C_CAPS] = csp
        c[C_CAPS:C_CAPS + 8 * n_e] = np.asarray(cgeo, dtype=float).reshape(-1)
        c[C_CAPS + 8 * n_e:] = np.asarray(ctab, dtype=float).reshape(-1)
    c.setflags(write=False)
    return c


@njit(types.Tuple((_F, _I, _F, _I))(_C1, _R1, _R1, _R1, _R1, _R2, _R3, _R3, _B, _I, _F, _B, _B,
                                    _F, _F, _W2, _W2, _W2), cache=True)
def robot_step_kernel(const, goal, q, v, q_meas, Q, hands, hand_vel, goal_active, robot_mode,
                      tool_table_z, use_damper, use_twin, t, h, out, cout, qva):
    """One step ``h`` of the virtual robot from ``(q, v)`` at time ``t``: the joint placements
    and WORLD Jacobian at ``q``, the mechanism into ``out`` (and ``cout`` with the fitted
    avoidance; the layouts of :func:`dvmc.kernels.fitted_mechanism_kernel`) with its torque
    ``τ``, ``q̈ = ABA(q, v, τ)`` corrected by the table stop, then
    ``q̇' = q̇ + h q̈, q' = q + h q̇'`` with the hard stops into ``qva`` (3, 6): rows ``q'``,
    ``q̇'``, ``q̈``. Returns ``(rho, mask, nearest, status)`` (``STEP_*``); nothing is
    integrated when ρ is not finite."""
    n_e = int(const[C_NE])
    sp = const[C_SP:C_SP + SP_SIZE]
    geo = const[C_GEO:C_CHAIN].reshape((N_POINTS, GEO_COLS))
    chain = const[C_CHAIN:C_H0].reshape((N_JOINTS, CH_SIZE))
    Hs = np.empty((N_JOINTS + 1, 4, 4))
    Hs[0] = const[C_H0:C_LO].reshape((4, 4))
    J = np.empty((6, N_JOINTS))
    _fk(chain, q, Hs)
    _jacobian(chain, Hs, J)
    tau = np.empty(N_JOINTS)
    if n_e > 0:
        e0 = C_CAPS + 8 * n_e
        cgeo = const[C_CAPS:e0].reshape((n_e, 8))
        ctab = const[e0:e0 + 3 * (n_e // 2)].reshape((n_e // 2, 3))
        rho, mask, nearest = _fitted_mechanism(
            Hs, J, q, v, q_meas, Q, hands, hand_vel, goal_active, robot_mode, tool_table_z,
            use_damper, use_twin, geo, sp, goal, t, cgeo, ctab, const[C_CSP:C_CAPS], out, cout,
            tau)
    else:
        rho, mask, nearest = _mechanism(
            Hs, J, q, v, q_meas, Q, hands, hand_vel, goal_active, robot_mode, tool_table_z,
            use_damper, use_twin, geo, sp, goal, t, out, tau)
    if not math.isfinite(rho):
        return rho, mask, nearest, STEP_NONFINITE_RHO
    a = qva[2]
    _aba(chain, Hs, J, v, tau, a)
    if mask & TABLE_STOP_BIT:
        _table_stop(Hs, out[ROW_POINTS:ROW_POINTS + N_POINTS], geo, sp[SP_TABLE_Z],
                    chain[:, CH_AXIS], v, h, a)
    if not _integrate(q, v, a, h, const[C_LO:C_HI], const[C_HI:C_VMAX],
                      const[C_VMAX:C_CSP], qva[0], qva[1]):
        return rho, mask, nearest, STEP_DIVERGED
    return rho, mask, nearest, STEP_OK


def compiled_entry(kernel):
    """The compiled entry point of a kernel of one explicit signature: the very machine code a
    call of ``kernel`` runs, without the dispatcher's resolution of the argument types (about
    30 ns an argument). Arguments are unboxed as the signature says: an array of another
    dtype or rank raises ``TypeError``, a number is converted. ``kernel`` itself when it has
    no compiled signature (numba's JIT disabled)."""
    try:
        return kernel.overloads[kernel.signatures[0]].entry_point
    except (AttributeError, IndexError, KeyError):
        return kernel


#: :func:`robot_step_kernel`'s compiled entry (what :class:`dvmc.controller.VMController` calls)
robot_step_entry = compiled_entry(robot_step_kernel)
