"""Built-in scenes: ``BUILTIN_SCENARIOS`` (name -> function returning a Scenario) and
``builtin_scenario(name)``; the shelf object ``ROBOT_2D`` and the drone ``DRONE_3D``.

They sit beside the scenario format, below the planner, so that :func:`retrieval.scenario.
load_scenario` resolves a built-in name without importing the planner.
"""

from retrieval.scenes._builtin import BUILTIN_SCENARIOS, DRONE_3D, ROBOT_2D, builtin_scenario

__all__ = ["BUILTIN_SCENARIOS", "builtin_scenario", "ROBOT_2D", "DRONE_3D"]
