"""The Pluto-style planner."""

from rift_agents.planner.model import Generator, PlannerOutput, PlutoPolicy, ScoringHead

__all__ = ["Generator", "PlannerOutput", "PlutoPolicy", "ScoringHead"]
