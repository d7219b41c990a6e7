"""Simulated scenarios with ground truth (docs/scenarios.md): ``navscope simulate NAME``."""

from navscope.scenarios.build import SECTIONS, Scenario, ScenarioSettings
from navscope.scenarios.plans import PLANS

NAMES = tuple(PLANS)

__all__ = ["NAMES", "PLANS", "SECTIONS", "Scenario", "ScenarioSettings"]
