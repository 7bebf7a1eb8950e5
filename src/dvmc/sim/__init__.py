"""The simulated workcell: scenarios, the world that steps every agent, run outputs."""

from dvmc.sim.interface import WORLDS, make_world
from dvmc.sim.output import summary_dict, write_outputs
from dvmc.sim.scenario import (
    RobotSpec,
    RunSettings,
    Scenario,
    default_scenario,
    load_scenario,
    paper_tables,
    scenario_from_dict,
)
from dvmc.sim.world import RunResult, World, segment_distances

__all__ = [
    "WORLDS", "RobotSpec", "RunResult", "RunSettings", "Scenario", "World", "default_scenario",
    "make_world",
    "load_scenario", "paper_tables", "scenario_from_dict", "segment_distances", "summary_dict",
    "write_outputs",
]
