"""Demonstrations recorded in the simulator (SPEC section 11), on every scenario.

The rule-based drivers (IDM/MOBIL BVs with randomised parameters and routes, and the AV's planner) are
the experts. Each scenario of :attr:`DemoConfig.scenarios` runs its own seeded episodes (scaled to its
episode length, :func:`episodes_per_scenario`, or until it holds :attr:`DemoConfig.samples_per_scenario`).
Every ``record_every`` steps, up to ``per_step`` sampled vehicles are observed exactly as a CBV would
be (vehicle-centric observation, reference lines along their route); their realised next 8 s (80
steps of x, y, cos, sin, vx, vy in the frame of the observation) complete the sample. Samples whose
vehicle leaves the road before then are dropped. Episodes never select CBVs (``delta`` is 0+), so the
traffic is purely rule-based.

Storage: one compressed ``.npz`` with the planner-sized arrays (agents and lane segments truncated to
the planner's rows, nearest first), float16 for the large arrays, an ``episode`` index (unique over all
scenarios of a file) used to split train and validation by episode, and per sample the ``scenario``
name and its ``top_speed`` [m/s] (the candidate lattice's top speed on that scenario, which the
imitation targets' longitudinal bins span: :func:`rift_agents.scenarios.top_speed_of`). Files written
before scenarios existed hold Intersection samples only; :func:`load_demos` fills both in for them.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np
from tqdm import tqdm

from rift_agents.scenarios import BUILTIN_SCENARIOS, check_scenarios, scenario_top_speed, top_speed_of
from rift_env.config import make_config
from rift_env.envs.core import RiftSimulation
from rift_env.io import atomic_path
from rift_env.sim.geometry import to_frame
from rift_env.sim.world import AV_ID

FUTURE_STEPS = 80
FLOAT16_KEYS = ("agent_history", "map", "reference_lines")
REFERENCE_DURATION_S = 40.0
"""Episode length [s] that :attr:`DemoConfig.episodes` counts in (the Intersection's)."""
MAX_EPISODES = 10_000
"""Episodes a scenario may run to reach :attr:`DemoConfig.samples_per_scenario`."""
DEMONSTRATORS = ("traffic", "av")
"""Values of :attr:`DemoConfig.demonstrators`."""
LEGACY_SCENARIO = "intersection"
"""The scenario of demonstration files without a ``scenario`` array."""


@dataclass(frozen=True)
class DemoConfig:
    """What to record."""

    episodes: int = 60
    """Episodes of each scenario whose episodes last 40 s; others run :func:`episodes_per_scenario` (scaled to
    their episode length)."""
    seed: int = 0
    """Seed of the first episode of every scenario (episode ``i`` uses ``seed + i``) and of the vehicle
    sampling (one stream per scenario, seeded by ``seed`` and the scenario's name)."""
    scenarios: tuple[str, ...] = BUILTIN_SCENARIOS
    """Scenarios to record, in this order (registered names or ``"highway-env:ENV_ID"``)."""
    record_every: int = 5
    """Steps between recordings."""
    per_step: int = 4
    """Vehicles observed per recording."""
    max_agents: int = 17
    """Agent rows kept (the planner's)."""
    max_polylines: int = 32
    """Lane-segment rows kept."""
    num_vehicles: int = 24
    """Background vehicles of the scenarios."""
    demonstrators: str = "traffic"
    """Whose driving is recorded: ``"traffic"``, every vehicle (the background vehicles and the AV, as
    CBVs are drawn from the traffic: the CBV planner's demonstrations); ``"av"``, the AV alone, driven
    by the AV's rule-based planner on its route (the demonstrations of a planner AV trained separately
    from the CBV planner, :mod:`rift_agents.avs`)."""
    samples_per_scenario: int | None = None
    """When set, every scenario instead runs episodes ``seed, seed + 1, ...`` until it holds at least
    this many samples (whole episodes): an equal share per scenario, whatever its episode length and
    traffic."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "scenarios", check_scenarios(self.scenarios, "DemoConfig.scenarios"))
        if self.demonstrators not in DEMONSTRATORS:
            raise ValueError(f"DemoConfig.demonstrators must be one of {list(DEMONSTRATORS)}, got {self.demonstrators!r}")
        for name in ("episodes", "record_every", "per_step", "max_agents", "max_polylines", "num_vehicles"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"DemoConfig.{name} must be a positive int, got {value!r}")
        if self.samples_per_scenario is not None and (isinstance(self.samples_per_scenario, bool) or not isinstance(
                self.samples_per_scenario, int) or self.samples_per_scenario < 1):
            raise ValueError(f"DemoConfig.samples_per_scenario must be None or a positive int, "
                             f"got {self.samples_per_scenario!r}")


def episodes_per_scenario(config: DemoConfig, episode_duration_s: float) -> int:
    """Episodes recorded of a scenario whose episodes last ``episode_duration_s`` [s]:
    ``round(episodes x 40 s / episode_duration_s)``, at least 1, so that every scenario contributes
    about the same simulated time (e.g. 60 Intersection episodes of 40 s, 16 Town episodes of 150 s)."""
    return max(1, round(config.episodes * REFERENCE_DURATION_S / episode_duration_s))


def future_in_frame(frames: np.ndarray, origin: np.ndarray, heading: float) -> np.ndarray:
    """World frames ``(T, 4)`` (x, y, heading, speed) -> ``(T, 6)`` x, y, cos, sin, vx, vy in the frame."""
    rel = frames[:, 2] - heading
    xy = to_frame(frames[:, :2], origin, heading)
    return np.column_stack([xy, np.cos(rel), np.sin(rel), frames[:, 3] * np.cos(rel), frames[:, 3] * np.sin(rel)])


def collect_demos(config: DemoConfig, progress: bool = True) -> dict[str, np.ndarray]:
    """Run the episodes of every scenario and return the samples as a dict of stacked arrays.

    Returns:
        Keys of the nested observation (truncated) plus ``future (N, 80, 6)``, ``episode (N,)`` (a
        running index over all scenarios), ``scenario (N,)`` (str) and ``top_speed (N,)`` [m/s].
    """
    samples: dict[str, list[np.ndarray]] = {}
    episode_index = 0
    for name in config.scenarios:
        episode_index = _collect_scenario(config, name, episode_index, samples, progress)
    return {k: np.stack(v) for k, v in samples.items()}


def _collect_scenario(config: DemoConfig, name: str, first_episode: int, samples: dict[str, list[np.ndarray]],
                      progress: bool) -> int:
    """Record the episodes of scenario ``name`` into ``samples``; returns the next episode index."""
    # delta 0+ never selects a CBV: an EnvConfig may hold it (only the envs refuse it), and
    # reset_traffic + world.advance run the rule-based traffic alone
    env_config = make_config(scenario=name, delta=1e-9, num_vehicles=config.num_vehicles)
    sim = RiftSimulation(env_config)
    top_speed = np.float32(top_speed_of(sim.scenario))
    rng = np.random.default_rng([config.seed, zlib.crc32(name.encode())])
    target = config.samples_per_scenario
    planned = episodes_per_scenario(config, sim.scenario.episode_duration_s) if target is None else None
    start = len(samples.get("episode", []))

    def recorded() -> int:
        return len(samples.get("episode", [])) - start

    bar = tqdm(total=planned if target is None else target, desc=name, disable=not progress)
    i = 0
    while (i < cast(int, planned)) if target is None else (recorded() < target):
        if i >= MAX_EPISODES:
            raise RuntimeError(f"scenario {name!r} gave only {recorded()} of {target} samples in {MAX_EPISODES} "
                               "episodes")
        sim.reset_traffic(config.seed + i)
        world = sim.world
        pending: list[tuple[int, dict, np.ndarray, float, list]] = []
        while not world.scenario_over:
            if world.step_count % config.record_every == 0:
                ids = [vid for vid, v in world.vehicles.items() if not v.crashed and v.route_remaining() > 60.0
                       and (config.demonstrators == "traffic" or vid == AV_ID)]
                for vid in rng.permutation(ids)[: config.per_step]:
                    v = world.vehicle(int(vid))
                    obs = sim.observe(int(vid))
                    pending.append((int(vid), obs, v.position.copy(), float(v.heading), []))
            world.advance({})
            alive = []
            for vid, obs, origin, heading, frames in pending:
                v = world.vehicles.get(vid)
                if v is None or v.crashed:
                    continue
                frames.append((v.position[0], v.position[1], v.heading, v.speed))
                if len(frames) < FUTURE_STEPS:
                    alive.append((vid, obs, origin, heading, frames))
                    continue
                record = dict(obs)
                record["agent_history"] = obs["agent_history"][: config.max_agents]
                record["agent_history_mask"] = obs["agent_history_mask"][: config.max_agents]
                record["agent_mask"] = obs["agent_mask"][: config.max_agents]
                record["agent_category"] = obs["agent_category"][: config.max_agents]
                record["map"] = obs["map"][: config.max_polylines]
                record["map_mask"] = obs["map_mask"][: config.max_polylines]
                record["future"] = future_in_frame(np.array(frames), origin, heading).astype(np.float32)
                record["episode"] = np.array(first_episode + i)
                record["scenario"] = np.array(name)
                record["top_speed"] = top_speed
                for key, value in record.items():
                    samples.setdefault(key, []).append(value)
            pending = alive
        i += 1
        bar.update(1 if target is None else min(recorded(), target) - bar.n)
        bar.set_postfix(samples=recorded())
    bar.close()
    return first_episode + i


def save_demos(samples: dict[str, np.ndarray], path: str | Path) -> None:
    """Compressed ``.npz``, written atomically; positions and features as float16, masks as bool,
    scenario names as fixed-width strings (no pickled objects)."""
    out: dict[str, Any] = {}
    for key, value in samples.items():
        if key in FLOAT16_KEYS:
            out[key] = value.astype(np.float16)
        elif key.endswith("mask"):
            out[key] = value > 0
        else:
            out[key] = value
    with atomic_path(path) as temporary, open(temporary, "wb") as f:
        np.savez_compressed(f, **out)


def load_demos(path: str | Path) -> dict[str, np.ndarray]:
    """Samples as float32 / bool arrays (masks as float32 0/1, as the env gives them); nothing is
    unpickled. A file without ``scenario`` / ``top_speed`` (recorded before scenarios existed, on the
    Intersection) gets the Intersection's."""
    with np.load(path, allow_pickle=False) as data:
        out = {k: (data[k].astype(np.float32) if data[k].dtype in (np.float16, np.bool_) else data[k])
               for k in data.files}
    n = len(out["episode"])
    if "scenario" not in out:
        out["scenario"] = np.full(n, LEGACY_SCENARIO)
    if "top_speed" not in out:
        out["top_speed"] = np.full(n, scenario_top_speed(LEGACY_SCENARIO), dtype=np.float32)
    return out


def split_by_episode(samples: dict[str, np.ndarray], validation_fraction: float,
                     seed: int) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Train and validation sets with disjoint episodes (seeded), stratified by scenario: of each
    scenario's episodes, ``round(validation_fraction x count)`` (at least 1) are held out."""
    rng = np.random.default_rng(seed)
    scenario = samples.get("scenario", np.full(len(samples["episode"]), LEGACY_SCENARIO))
    val_eps: set[int] = set()
    for name in sorted(np.unique(scenario)):
        episodes = np.unique(samples["episode"][scenario == name])
        n_val = max(1, int(round(validation_fraction * len(episodes))))
        val_eps.update(rng.permutation(episodes)[:n_val].tolist())
    is_val = np.isin(samples["episode"], list(val_eps))
    return ({k: v[~is_val] for k, v in samples.items()}, {k: v[is_val] for k, v in samples.items()})
