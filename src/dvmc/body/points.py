"""The fitted capsules as points of the kinematic chain, and the switch that puts them to use.

Every capsule of :class:`~dvmc.body.model.BodyModel` has its axis fixed in a URDF link frame, and
the UR5's link frames coincide with its joint frames (``base_link`` with the base frame), so a
capsule end is a point ``a = H_j · o`` of joint ``j`` (0: the base, 1..6: ``oMi[j]``) like the
twelve body points: :func:`capsule_geometry` gives the (2C, 4) table ``[j, o]`` that
:meth:`dvmc.robot.UR5Model.capsule_points` and the compiled kernels read (rows ``2c``, ``2c+1``:
capsule ``c``'s ends ``p0``, ``p1``).

Another robot is known only by its twelve published body points; :func:`foreign_geometry` is the
table from which :func:`dvmc.kernels.foreign_capsules_kernel` rebuilds its capsules from them
(the joint frames from the points, module :mod:`dvmc.kernels`). Two frames are not determined by
the points: the base's yaw and wrist 3's turn about the tool axis; the two capsules on them
(``base``, ``wrist_3``) are replaced by spheres that hold them whatever the angle (the axis'
projection onto the frame's fixed axis, the radius grown by the axis' distance from it).

:class:`BodyParams` is the switch: which body model the safety figures are judged on and which
one the dvmc profile's avoidance springs keep apart.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from dvmc.body.fitted import CAPSULES as _FITTED
from dvmc.body.model import HAND_RADIUS_M, BodyModel, _model
from dvmc.config import bounds, check_fields
from dvmc.errors import ConfigError

BODY_MODELS = ("points", "fitted")
"""``points``: the 12 body points and the capsules of :mod:`dvmc.capsules`; ``fitted``: the
fitted capsules of :mod:`dvmc.body.model` (and hand keypoints as :data:`HAND_RADIUS_M`
spheres)."""


SURFACE_REACH_M = 0.18
"""Every point of a fitted capsule's surface lies within this of one of the robot's 12 body
points [m] (the largest, 0.173 m, is the base's: its capsule is 0.09 m below the shoulder point,
its radius 0.085 m; a test checks it over random poses): the broad phase, which measures
between body points, widens its margins by it for the fitted avoidance."""


HAND_EXEMPT_PARTS = ("base", "shoulder", "upper_arm_shoulder")
"""The fitted capsules without hand springs by default (:attr:`BodyParams.hand_exempt_parts`):
those at the base, which the joints cannot move away from a hand."""

HAND_FORCE_CAP: float | None = 1.0
"""The default bound on a prioritised robot's summed spring force from one hand, in units of
the hand spring's peak ``|f_max|`` (:attr:`BodyParams.hand_force_cap`): one spring at its
peak."""

CONTACT_BAND_M = 0.01
"""The default contact band [m] (:attr:`BodyParams.contact_band`): the body margin of the
fitted capsules (:data:`dvmc.body.fit.MARGIN_M`)."""

CLOSING_DAMPING = 150.0
"""The default closing damper's ``c0`` [N s/m] (:attr:`BodyParams.closing_damping`): the paper's
hand damper's (Section IV, ``c0 = 150 N s/m``)."""

CLOSING_RADIUS_M = 0.1
"""The default gap [m] below which the closing damper acts (:attr:`BodyParams.closing_radius`)."""

CLOSING_FORCE_MAX = 60.0
"""The default peak [N] of the closing damper (:attr:`BodyParams.closing_force_max`)."""

CLOSING_FREE_SPEED = 0.3
"""The default closing speed [m/s] the closing damper lets pass
(:attr:`BodyParams.closing_free_speed`): the robot speed ``v_r`` of the protective separation
distance (``[ssm]``)."""

CONTACT_BAND_GAIN = 4.0
"""The default gain of the contact band's barrier (:attr:`BodyParams.band_gain`): at contact
the robot spring or the table barrier pushes with ``1 + 4 = 5`` times its peak."""


@dataclass(frozen=True)
class BodyParams:
    """Which body model each part of a run uses (``"points"`` or ``"fitted"``).

    ``figures``: the safety figures (``d_min_rr_body_m``, ``d_min_rh_body_m``, ``contacts``,
    ``collisions``) and the fitted capsule ends recorded in ``timeseries.npz``
    (``body_capsule_points``) — ``points``: the capsules between the 12 body points
    (:mod:`dvmc.capsules`); ``fitted``: the fitted capsules, the table rule of
    :attr:`BodyModel.table_mask`. ``avoidance``: the dvmc profile's robot, hand and table
    springs — ``points``: between the 12 body points (paper eq. 3); ``fitted``: one spring per
    pair of fitted capsules on their surface gap (:func:`dvmc.kernels.fitted_mechanism_kernel`).
    The paper profile always keeps the 12 points for its forces (the agent builds it so).

    ``sigma_scale``: with the fitted avoidance, each surface-gap spring's σ is the profile's
    spring's σ times this, with the same peak force ``|f_max|`` (stiffness divided by it):
    a gap is shorter than the distance between body points inside the bodies, so the
    profile's σ on a gap acts farther out than the same spring between points.
    ``hand_sigma_scale``, ``safety_sigma_scale``: the same for the hand springs and for the
    prioritised robot's safety spring (None: ``sigma_scale``).

    ``hand_exempt_parts``: fitted capsules (names of :class:`BodyModel`) that carry no hand
    springs. The default are the capsules at the base, which no joint can move away from a
    hand: ``base`` (on the base link) and ``shoulder`` (on the pan axis) get no torque from any
    force, and ``upper_arm_shoulder`` (on the shoulder-lift axis) only a pan torque from its
    0.136 m offset; their springs would add up to ``3 |f_max|`` to the hand group's force
    (and to ρ, eq. 5) without moving the arm away.

    ``hand_force_cap``: while the robot is prioritised (its robot springs given way to the
    safety spring, its neighbours yielding), the bound on the summed magnitude of one hand's
    springs, in units of the hand spring's peak ``|f_max|`` (None: no bound). With
    ``S_h = Σ_a |f_ah|`` over the capsules within reach of hand ``h``, every spring of that
    hand is scaled by ``λ_h = min(1, hand_force_cap · |f_max| / S_h)`` (directions kept,
    :func:`dvmc.kernels.fitted._capsule_hands`). The hand spring's σ (0.18 m) reaches over
    most of the arm, so a hand near it pushes on every capsule at once (up to ``10 |f_max|``
    on the capsules that carry springs); a prioritised robot, held off its neighbours only by
    the safety spring (peak 40 N a pair), is pushed into a yielding one. A robot that is not
    prioritised keeps its springs unbounded (its robot springs hold it, and the bound would
    let a hand come closer).

    ``contact_band``, ``band_gain``: with the fitted avoidance, below a contact gap of
    ``contact_band`` [m] (the gap between fitted capsules, or from a capsule to the table, that
    the contacts are judged on) the robot springs (both the full one and the prioritised
    robot's safety spring) and the table barrier grow linearly beyond their peak ``|f_peak|``:
    ``f = |f_peak| (1 + band_gain (contact_band - g) / contact_band)``
    (:func:`dvmc.kernels.fitted.band_force`). Every one of these springs is bounded, and a
    bounded spring is overcome by any larger sum of other bounded springs: two robots whose
    goal springs (40 N each) resume towards each other, or the hand springs at a wrist whose
    shoulder-lift torque presses an arm capsule into the table. ``band_gain`` 0: off.

    ``closing_damping`` [N s/m], ``closing_radius`` [m], ``closing_force_max`` [N],
    ``closing_free_speed`` [m/s]: with the fitted avoidance, a unilateral saturating damper
    (the paper's eq. 4, there between the tool and a hand) between every pair of own and
    foreign capsules whose surface gap ``g`` is below ``closing_radius``: on the own closest
    point moving toward the other robot's at ``ṙ > v_free``,
    ``min(c0 (1 - g/R) (ṙ - v_free), f_max)`` away from it
    (:func:`dvmc.kernels.fitted.closing_force`); the free speed keeps it out of the ordinary
    passing of two robots (the goal filter's 0.4 m/s tool speed, mostly not toward each
    other). The Gaussian robot spring is a force of position only: two robots released
    toward each other at 1 m/s (the end of a priority period, an arm thrown by a hand seen
    whole) cross its range in a few cycles. Each robot
    brakes only its own approach (it does not know the other's velocity), so two approaching
    robots are both braked. ``closing_damping`` 0: off.

    The default is the fitted model for both, ``sigma_scale`` 0.3 with the hand springs
    unscaled (``hand_sigma_scale`` 1.0): the setting that kept the meshes apart over the
    measured campaigns (docs/body.md); :meth:`points` is the model of the paper.
    """

    figures: str = "fitted"
    avoidance: str = "fitted"
    sigma_scale: float = field(default=0.3, metadata=bounds(0.0, 10.0, lo_open=True))
    hand_sigma_scale: float | None = field(default=1.0,
                                           metadata=bounds(0.0, 10.0, lo_open=True,
                                                           optional=True))
    safety_sigma_scale: float | None = field(default=None,
                                             metadata=bounds(0.0, 10.0, lo_open=True,
                                                             optional=True))
    hand_exempt_parts: tuple[str, ...] = HAND_EXEMPT_PARTS
    hand_force_cap: float | None = field(default=HAND_FORCE_CAP,
                                         metadata=bounds(0.0, 100.0, lo_open=True,
                                                         optional=True))
    contact_band: float = field(default=CONTACT_BAND_M, metadata=bounds(0.0, 0.1))
    band_gain: float = field(default=CONTACT_BAND_GAIN, metadata=bounds(0.0, 100.0))
    closing_damping: float = field(default=CLOSING_DAMPING, metadata=bounds(0.0, 1e4))
    closing_radius: float = field(default=CLOSING_RADIUS_M,
                                  metadata=bounds(0.0, 1.0, lo_open=True))
    closing_force_max: float = field(default=CLOSING_FORCE_MAX,
                                     metadata=bounds(0.0, 1e4, lo_open=True))
    closing_free_speed: float = field(default=CLOSING_FREE_SPEED, metadata=bounds(0.0, 10.0))

    def __post_init__(self) -> None:
        for name in ("figures", "avoidance"):
            v = getattr(self, name)
            if v not in BODY_MODELS:
                raise ConfigError(f"body.{name}", v, f"must be one of {', '.join(BODY_MODELS)}")
        check_fields(self, "body")
        for name in ("sigma_scale", "hand_sigma_scale", "safety_sigma_scale"):
            v = getattr(self, name)
            object.__setattr__(self, name, float(self.sigma_scale if v is None else v))
        parts = self.hand_exempt_parts
        names = tuple(c[0] for c in _FITTED)
        if (not isinstance(parts, (tuple, list))
                or not all(isinstance(n, str) and n in names for n in parts)):
            raise ConfigError("body.hand_exempt_parts", parts,
                              f"must be a list of capsule names of {', '.join(names)}")
        object.__setattr__(self, "hand_exempt_parts", tuple(dict.fromkeys(parts)))
        if self.hand_force_cap is not None:
            object.__setattr__(self, "hand_force_cap", float(self.hand_force_cap))
        for name in ("contact_band", "band_gain", "closing_damping", "closing_radius",
                     "closing_force_max", "closing_free_speed"):
            object.__setattr__(self, name, float(getattr(self, name)))

    @property
    def hand_exempt_mask(self) -> int:
        """The bit set of :attr:`hand_exempt_parts` (bit ``c``: capsule ``c`` of the fitted
        model carries no hand springs)."""
        names = [c[0] for c in _FITTED]
        return sum(1 << names.index(n) for n in self.hand_exempt_parts)

    @classmethod
    def fitted(cls, sigma_scale: float = 0.3, hand_sigma_scale: float | None = 1.0,
               safety_sigma_scale: float | None = None,
               hand_exempt_parts: tuple[str, ...] = HAND_EXEMPT_PARTS,
               hand_force_cap: float | None = HAND_FORCE_CAP) -> BodyParams:
        """Both the figures and the avoidance on the fitted capsules (the default)."""
        return cls("fitted", "fitted", sigma_scale, hand_sigma_scale, safety_sigma_scale,
                   hand_exempt_parts, hand_force_cap)

    @classmethod
    def points(cls) -> BodyParams:
        """Both on the 12 body points and the capsules of :mod:`dvmc.capsules` (the model of
        the paper, which leaves parts of the UR5's meshes outside it)."""
        return cls("points", "points", 1.0, None, None)

    @property
    def fitted_figures(self) -> bool:
        return self.figures == "fitted"

    @property
    def fitted_avoidance(self) -> bool:
        return self.avoidance == "fitted"


def capsule_geometry(body: BodyModel | None = None) -> np.ndarray:
    """The (2C, 4) table ``[joint 0..6, offset in that joint's frame]`` of the capsule ends of
    ``body`` (default: the fitted model): row ``2c`` is capsule ``c``'s ``p0``, ``2c + 1`` its
    ``p1``, each ``frame.placement · p`` in its frame's parent joint (0: the base)."""
    b = BodyModel.fitted() if body is None else body
    m = _model()
    rows = []
    for c in range(b.n):
        f = m.frames[b.frame_ids[c]]
        for p in (b.p0[c], b.p1[c]):
            rows.append([float(f.parentJoint), *f.placement.act(np.asarray(p, dtype=float))])
    out = np.array(rows, dtype=float)
    out.setflags(write=False)
    return out


#: capsules whose frame's turn the 12 body points do not give: (name, the frame's fixed axis)
_UNDETERMINED = {"base": 2, "wrist_3": 1}


def foreign_geometry(body: BodyModel | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The capsule table and radii (C,) a controller uses for another robot's capsules, rebuilt
    from its body points: :func:`capsule_geometry` with ``base`` and ``wrist_3`` replaced by
    spheres on their frame's fixed axis (z of the base, y of wrist 3: the ends' projection onto
    it, radius grown by the ends' largest distance from it, so the sphere holds the capsule at
    every turn about that axis) — the base's sphere is centred on the axis segment's middle."""
    b = BodyModel.fitted() if body is None else body
    geo = np.array(capsule_geometry(b))
    radii = np.array(b.radii)
    for c, name in enumerate(b.names):
        if name not in _UNDETERMINED:
            continue
        ax = _UNDETERMINED[name]
        ends = geo[2 * c:2 * c + 2, 1:4]
        off = np.delete(ends, ax, axis=1)
        along = ends[:, ax]
        lo, hi = along.min(), along.max()
        mid = 0.5 * (lo + hi)
        # every point of the capsule's axis within reach of the sphere's centre on the axis:
        # sqrt(off² + (along - mid)²), then the radius
        grow = float(np.sqrt((off ** 2).sum(axis=1) + (along - mid) ** 2).max())
        centre = np.zeros(3)
        centre[ax] = mid
        geo[2 * c, 1:4] = geo[2 * c + 1, 1:4] = centre
        radii[c] += grow
    geo.setflags(write=False)
    radii.setflags(write=False)
    return geo, radii


@lru_cache(maxsize=1)
def fitted_tables() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(geometry (2C, 4), radii (C,), foreign geometry (2C, 4), foreign radii (C,),
    table mask (C,) as 0/1)`` of the fitted model, cached."""
    b = BodyModel.fitted()
    fg, fr = foreign_geometry(b)
    mask = b.table_mask.astype(float)
    mask.setflags(write=False)
    return capsule_geometry(b), b.radii, fg, fr, mask


__all__ = ["BODY_MODELS", "HAND_EXEMPT_PARTS", "HAND_FORCE_CAP", "HAND_RADIUS_M",
           "SURFACE_REACH_M", "BodyParams", "capsule_geometry", "fitted_tables",
           "foreign_geometry"]
