"""Which scenarios the planner is trained and evaluated on, and the speeds derived from them.

Nothing here imports torch. Every speed the agents need comes from the built scenario
(:class:`rift_env.scenario.Scenario`): the imitation targets span the candidate lattice's top speed
(:func:`top_speed_of`, ``1.25 x speed_limit``), the rule-based teacher of SFT, RTR and RS drives at
``cruise_speed``. A collection over several scenarios assigns each seed one of them
(:func:`scenario_of`), so a seed names the same scenario for any number of env workers.
"""

from __future__ import annotations

from collections.abc import Sequence

from rift_env.candidates import LatticeGenerator
from rift_env.scenario import Scenario, build_scenario, default_config, scenario_spec

BUILTIN_SCENARIOS = ("intersection", "roundabout", "merge", "highway", "town")
"""The scenarios rift_env registers itself (users' own registrations are not included)."""
MIXED = "mixed"
"""The name that :func:`parse_scenarios` reads as :data:`BUILTIN_SCENARIOS`."""


def top_speed_of(scenario: Scenario) -> float:
    """Top speed of the env's default candidate lattice on ``scenario`` [m/s]: the fastest target of
    :class:`rift_env.candidates.LatticeGenerator`, ``1.25 x speed_limit`` (17.375 m/s on the
    Intersection, Roundabout and Town, 31.25 m/s on the Merge and Highway)."""
    return float(LatticeGenerator(speed_limit=scenario.speed_limit).target_speeds[-1])


def scenario_top_speed(name: str) -> float:
    """:func:`top_speed_of` the scenario ``name`` with its default config [m/s]."""
    return top_speed_of(build_scenario(name, default_config(name)))


def scenario_cruise_speed(name: str) -> float:
    """``cruise_speed`` of the scenario ``name`` with its default config [m/s] (10 on the Intersection)."""
    return float(build_scenario(name, default_config(name)).cruise_speed)


def check_scenarios(scenarios: Sequence[str], what: str = "scenarios") -> tuple[str, ...]:
    """``scenarios`` as a tuple of distinct, known scenario names.

    Raises:
        ValueError: for an empty or repeating list, or an unknown name (the message lists the known ones).
    """
    if isinstance(scenarios, str) or not isinstance(scenarios, Sequence) or not scenarios:
        raise ValueError(f"{what} must be a non-empty sequence of scenario names, got {scenarios!r}")
    names = tuple(scenarios)
    if len(set(names)) != len(names):
        raise ValueError(f"{what} must not repeat a scenario, got {names!r}")
    for name in names:
        if not isinstance(name, str):
            raise ValueError(f"{what} must hold scenario names (str), got {name!r}")
        scenario_spec(name)  # raises for an unknown name, listing the registered ones
    return names


def parse_scenarios(text: str) -> tuple[str, ...]:
    """``"mixed"`` -> :data:`BUILTIN_SCENARIOS`; ``"merge"`` -> ``("merge",)``; ``"merge,town"`` -> both.

    Raises:
        ValueError: for an unknown or repeated name.
    """
    if text == MIXED:
        return BUILTIN_SCENARIOS
    return check_scenarios([part.strip() for part in text.split(",") if part.strip()] or [text], "--scenario")


def scenario_of(seed: int, scenarios: Sequence[str]) -> str:
    """The scenario of a seed in a collection over ``scenarios``: ``scenarios[seed % len(scenarios)]``,
    so consecutive seeds cycle through them and a seed always names the same one."""
    return scenarios[int(seed) % len(scenarios)]
