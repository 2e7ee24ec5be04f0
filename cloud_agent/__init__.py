"""Cloud agent: RiskOcc risk occupancy map and the rule-constrained path planner."""
