"""Demonstrations recorded in the simulator (SPEC section 11).

The rule-based drivers (IDM/MOBIL BVs with randomised parameters and routes, and the AV's planner) are
the experts. Every ``record_every`` steps, up to ``per_step`` sampled vehicles are observed exactly as
a CBV would be (vehicle-centric observation, reference lines along their route); their realised next
8 s (80 steps of x, y, cos, sin, vx, vy in the frame of the observation) complete the sample. Samples
whose vehicle leaves the road before then are dropped. Episodes never select CBVs (``delta`` is 0+),
so the traffic is purely rule-based.

Storage: one compressed ``.npz`` with the planner-sized arrays (agents and lane segments truncated to
the planner's rows, nearest first), float16 for the large arrays, and an ``episode`` index used to split
train and validation by episode.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from rift_env.config import make_config
from rift_env.envs.core import RiftSimulation

FUTURE_STEPS = 80
FLOAT16_KEYS = ("agent_history", "map", "reference_lines")


@dataclass(frozen=True)
class DemoConfig:
    """What to record."""

    episodes: int = 60
    """Scenarios to run."""
    seed: int = 0
    """Seed of the first scenario (scenario ``i`` uses ``seed + i``) and of the vehicle sampling."""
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


def _to_frame(xy: np.ndarray, origin: np.ndarray, heading: float) -> np.ndarray:
    c, s = np.cos(heading), np.sin(heading)
    d = xy - origin
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)


def future_in_frame(frames: np.ndarray, origin: np.ndarray, heading: float) -> np.ndarray:
    """World frames ``(T, 4)`` (x, y, heading, speed) -> ``(T, 6)`` x, y, cos, sin, vx, vy in the frame."""
    rel = frames[:, 2] - heading
    xy = _to_frame(frames[:, :2], origin, heading)
    return np.column_stack([xy, np.cos(rel), np.sin(rel), frames[:, 3] * np.cos(rel), frames[:, 3] * np.sin(rel)])


def collect(config: DemoConfig, progress: bool = True) -> dict[str, np.ndarray]:
    """Run the scenarios and return the samples as a dict of stacked arrays.

    Returns:
        Keys of the nested observation (truncated) plus ``future (N, 80, 6)`` and ``episode (N,)``.
    """
    env_config = make_config(delta=1e-9, num_vehicles=config.num_vehicles)
    sim = RiftSimulation(env_config)
    rng = np.random.default_rng(config.seed)
    samples: dict[str, list[np.ndarray]] = {}
    bar = tqdm(range(config.episodes), desc="episodes", disable=not progress)
    for episode in bar:
        sim.reset_traffic(config.seed + episode)
        world = sim.world
        pending: list[tuple[int, dict, np.ndarray, float, list]] = []
        while not world.scenario_over:
            if world.step_count % config.record_every == 0:
                ids = [vid for vid, v in world.vehicles.items() if not v.crashed and v.route_remaining() > 60.0]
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
                record["episode"] = np.array(episode)
                for key, value in record.items():
                    samples.setdefault(key, []).append(value)
            pending = alive
        bar.set_postfix(samples=len(samples.get("episode", [])))
    return {k: np.stack(v) for k, v in samples.items()}


def save(samples: dict[str, np.ndarray], path: str | Path) -> None:
    """Compressed ``.npz``; positions and features as float16, masks as bool."""
    out = {}
    for key, value in samples.items():
        if key in FLOAT16_KEYS:
            out[key] = value.astype(np.float16)
        elif key.endswith("mask"):
            out[key] = value > 0
        else:
            out[key] = value
    np.savez_compressed(path, **out)


def load(path: str | Path) -> dict[str, np.ndarray]:
    """Samples as float32 / bool arrays (masks as float32 0/1, as the env gives them)."""
    with np.load(path) as data:
        return {k: (data[k].astype(np.float32) if data[k].dtype in (np.float16, np.bool_) else data[k])
                for k in data.files}


def split_by_episode(samples: dict[str, np.ndarray], validation_fraction: float,
                     seed: int) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Train and validation sets with disjoint episodes (seeded)."""
    episodes = np.unique(samples["episode"])
    rng = np.random.default_rng(seed)
    n_val = max(1, int(round(validation_fraction * len(episodes))))
    val_eps = set(rng.permutation(episodes)[:n_val].tolist())
    is_val = np.array([e in val_eps for e in samples["episode"]])
    return ({k: v[~is_val] for k, v in samples.items()}, {k: v[is_val] for k, v in samples.items()})
