"""fbmm scenarios, the paper's studies and the ``fbmm`` command (the composition layer, DESIGN §2)."""

from sims.scenario import SCENARIO_PARAMS, Scenario, load_scenario, register_scenario, run, scenario_names

__all__ = ["SCENARIO_PARAMS", "Scenario", "load_scenario", "register_scenario", "run", "scenario_names"]
