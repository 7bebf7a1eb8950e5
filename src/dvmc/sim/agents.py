"""One robot's agent as a world builds it from a scenario: the task split, the start pose, the
body model of its avoidance, its neighbour lists and the :class:`~dvmc.agent.RobotAgent` itself
(the in-process world and the multi-process runtime build their agents here)."""

from __future__ import annotations

import numpy as np

from dvmc import neighbourhood as nbh
from dvmc import seeds
from dvmc.agent import MAX_STALE_SHIFT_M, AgentConfig, RobotAgent
from dvmc.body import HAND_RADIUS_M
from dvmc.body.points import SURFACE_REACH_M, BodyParams
from dvmc.controller import ControllerParams
from dvmc.errors import ConfigError
from dvmc.interest import InterestParams, candidate_sets, reach_bound
from dvmc.negotiation import make_negotiator
from dvmc.robot import UR5Model
from dvmc.sim.scenario import (
    CLAIM_SETTLE_S,
    Scenario,
    home_configuration,
    rest_position,
    robot_model,
)
from dvmc.task import Assignment


def build_assignment(scenario: Scenario) -> dict[str, Assignment]:
    """Every agent's share of the task (robots and humans), as each agent computes it itself."""
    anchors = {s.agent_id: np.asarray(s.base) for s in scenario.robots}
    anchors.update({h.agent_id: np.asarray(h.anchor) for h in scenario.humans
                    if h.kind == "task"})
    assignment = scenario.cell_plan.assign(anchors, scenario.scenario)
    for s in scenario.robots:
        if s.blocks is not None:
            assignment[s.agent_id] = Assignment(s.agent_id, tuple(sorted(s.cells)), s.blocks)
    return assignment


def initial_configuration(scenario: Scenario, robot_id: int) -> tuple[UR5Model, np.ndarray]:
    spec = next(s for s in scenario.robots if s.id == robot_id)
    model = robot_model(spec)
    rest = rest_position(spec, scenario.layout)
    try:
        q0 = model.inverse_kinematics(rest, home_configuration(model))
    except ConfigError as exc:
        raise ConfigError(f"robot[{robot_id}].hold", rest.round(3).tolist(),
                          "is out of the robot's reach") from exc
    return model, q0


def agent_body(scenario: Scenario, body: BodyParams | None) -> BodyParams:
    """The body model the agents' avoidance acts on: ``body``, else the scenario's (``[body]``,
    by default the fitted capsules); the paper profile's forces always on the 12 points (paper
    Sec. III-A)."""
    b = scenario.body if body is None else body
    if not isinstance(b, BodyParams):
        raise ConfigError("body", b, "must be a dvmc.body.BodyParams")
    if scenario.profile.name == "paper" and b.fitted_avoidance:
        b = BodyParams(b.figures, "points")
    return b


def build_interest(scenario: Scenario, robot_id: int, body: BodyParams | None = None) -> dict:
    """Whom robot ``robot_id`` listens to (:mod:`dvmc.interest`) and which hands its controller
    applies (:mod:`dvmc.neighbourhood`): the keyword arguments of :class:`RobotAgent` (empty
    when the scenario turns the broad phase off: ``run.broad_phase = false``, all pairs).

    Margin ``m`` (:class:`~dvmc.interest.InterestParams`): the robot springs' cut-off
    (:func:`~dvmc.neighbourhood.spring_cutoff` of the wider of robot avoidance and the priority
    safety spring; with the fitted avoidance widened by twice ``SURFACE_REACH_M``, and at least
    the closing damper's radius so widened), at least ``negotiation.proximity_m``. ``v_max``:
    :func:`~dvmc.neighbourhood.point_speed_bound` of the fastest robot's goal speed. ``T_lat``:
    the scenario's message latency plus 10 ms (delivery and the declaration of a new
    subscription; a LAN's latency is below 1 ms). Hands: their spring's cut-off plus
    ``(v_max + v_hand)·(T_eval + L)`` with ``L`` the claim-settle window (0.05 s, above the
    perception latency a fresh hand may have), plus the stale-hand shift, at least the damper's
    radius. Candidates: reach spheres of :func:`~dvmc.interest.reach_bound`
    within ``m`` (eq. 1); negotiation candidates: within ``2·local_radius_m`` with local rounds
    (a round's messages must reach every robot within twice its radius), every robot with
    global rounds.
    """
    if not scenario.run.broad_phase:
        return {}
    spec = next(s for s in scenario.robots if s.id == robot_id)
    p = spec.params
    dt = scenario.run.dt
    v = max(nbh.point_speed_bound(s.params.goal_speed) for s in scenario.robots)
    lat = CLAIM_SETTLE_S
    springs = [sp for sp in (p.robot_avoidance, p.priority_safety) if sp is not None]
    springs = springs or [ControllerParams().robot_avoidance]
    neg = scenario.negotiation_params
    bp = agent_body(scenario, body)
    fitted = bp.fitted_avoidance
    grow = 2.0 * SURFACE_REACH_M if fitted else 0.0
    # with the fitted avoidance the closing damper reaches to its radius on the surface gap
    damper = [bp.closing_radius + grow] if fitted and bp.closing_damping > 0 else []
    margin = max([nbh.spring_cutoff(sp.sigma, sp.f_max) + grow for sp in springs]
                 + damper + [neg.proximity_m])
    interest = InterestParams(margin_m=margin, max_point_speed_m_s=v,
                              latency_s=0.01 + scenario.run.bus_latency_s)
    horizon = interest.eval_period * dt
    h = p.human_avoidance
    floor = p.human_damper.radius if p.human_damper is not None else 0.0
    r_hand = nbh.Margin(h.sigma, h.f_max, v + nbh.HAND_SPEED_MPS, lat, horizon,
                        floor_m=floor).radius_m + MAX_STALE_SHIFT_M
    if fitted:
        r_hand += SURFACE_REACH_M + HAND_RADIUS_M
    model, _ = initial_configuration(scenario, robot_id)
    reach = reach_bound(model)   # every robot is a UR5 with the same tool: one bound for all
    bases = {s.id: s.base for s in scenario.robots}
    radii = {s.id: reach for s in scenario.robots}
    candidates = candidate_sets(bases, radii, margin)[robot_id]
    if neg.rounds == "local" and neg.local_radius_m is not None:
        negotiation = candidate_sets(bases, radii, max(margin, 2.0 * neg.local_radius_m))[
            robot_id]
    else:
        negotiation = tuple(s.id for s in scenario.robots if s.id != robot_id)
    return {"candidates": candidates, "interest": interest, "hand_radius_m": r_hand,
            "negotiation_candidates": negotiation}


def build_agent(scenario: Scenario, robot_id: int, transport, *,
                body: BodyParams | None = None) -> RobotAgent:
    """The agent of robot ``robot_id`` exactly as every runtime builds it (same code in-process
    and in the multi-process runtime; only ``transport`` differs); ``body``: the body model of
    its avoidance (:func:`agent_body`)."""
    spec = next((s for s in scenario.robots if s.id == robot_id), None)
    if spec is None:
        raise ConfigError("robot", robot_id, f"is not in the scenario (robots: "
                          f"{[s.id for s in scenario.robots]})")
    lay = scenario.layout
    assignment = build_assignment(scenario)
    model, q0 = initial_configuration(scenario, robot_id)
    rng = seeds.stream(scenario.seed, seeds.ROBOT_AGENT, robot_id)
    order = (list(spec.cells) if spec.cells is not None
             else scenario.cell_plan.placement_order(spec.base, assignment[spec.agent_id].cells,
                                                     rng))
    cfg = AgentConfig(robot_id=robot_id, controller=spec.params, task=scenario.task,
                      dt=scenario.run.dt)
    negotiator = (make_negotiator(robot_id, scenario.negotiation_params, seed=scenario.seed)
                  if scenario.negotiation else None)
    return RobotAgent(cfg, model, q0, lay, assignment[spec.agent_id], order, transport,
                      rest_position=rest_position(spec, lay), negotiator=negotiator,
                      body=agent_body(scenario, body),
                      **build_interest(scenario, robot_id, body))
