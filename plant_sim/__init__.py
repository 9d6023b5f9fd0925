"""Simulated differential-drive robot base: physics and sensors (``physics``, ``sensors``), worlds
(``scenario``). Knows nothing of the controller; its CAN node is separate."""

from plant_sim.physics import Plant, PlantParams, PlantState
from plant_sim.scenario import Scenario, ScenarioError, load_scenario, parse_scenario

__all__ = ["Plant", "PlantParams", "PlantState", "Scenario", "ScenarioError", "load_scenario", "parse_scenario"]
