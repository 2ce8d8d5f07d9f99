"""Measure every registered scenario for docs/scenarios.md.

Per scenario: lanes, road length, the AV's route lengths, CBV selection (a CBV after the first reset
attempt), mean CBVs per step, the share of CBV steps with 1/2/3/4 reference lines, rule-based BV
collisions per vehicle-km, BV mean speed, flow (Edie's definition: BV-kilometres travelled per
lane-kilometre per hour, i.e. vehicles per hour and lane, over the whole network; rule-based traffic
alone), and env steps per second (PettingZoo, continuous zero
actions, i.e. the CBVs keep their speed and steering straight). Results are written as JSON and printed
as a Markdown table.

Usage::

    python benchmarks/scenario_table.py --episodes 10 --out docs/data/scenarios.json
"""

from __future__ import annotations

import json
import time
from collections import Counter
from dataclasses import dataclass

import numpy as np
import tyro

import rift_env
from rift_env.io import atomic_write_json
from rift_env.scenario import SCENARIOS, build_scenario, default_config


@dataclass(frozen=True)
class Args:
    """Measure every registered scenario for docs/scenarios.md."""

    episodes: int = 10
    """episodes (seeds 0 .. episodes - 1) per scenario, with CBVs and of the traffic alone"""
    scenarios: tuple[str, ...] = tuple(sorted(SCENARIOS))
    """the scenarios to measure (default: every registered one)"""
    out: str = "docs/data/scenarios.json"
    """JSON file for the rows (written atomically)"""


def parse_args(argv: list[str] | None = None) -> Args:
    """Command-line arguments from the fields of :class:`Args` (their docstrings are the help)."""
    return tyro.cli(Args, args=argv)


def measure(name: str, episodes: int) -> dict:
    scenario = build_scenario(name, default_config(name))
    graph = scenario.graph
    env = rift_env.parallel_env(scenario=name, action_type="continuous")
    lines, cbvs_per_step, route_lengths, first_try = Counter(), [], [], 0
    steps, wall, km, speeds = 0, 0.0, 0.0, []
    for seed in range(episodes):
        start = time.perf_counter()
        obs, _ = env.reset(seed=seed)
        wall += time.perf_counter() - start
        world = env.sim.world
        first_try += env.sim.reset_attempts == 1
        route_lengths.append(world.av.route_remaining())
        while env.agents:
            for agent in env.agents:
                lines[int(obs[agent]["reference_lines_mask"].sum())] += 1
            cbvs_per_step.append(len(env.agents))
            start = time.perf_counter()
            obs, _, _, _, _ = env.step({a: np.zeros(2, np.float32) for a in env.agents})
            wall += time.perf_counter() - start
            steps += 1
            for v in world.road.vehicles:
                if v.role == "bv":
                    km += abs(v.speed) * env.config.episode.dt / 1000.0
                    speeds.append(abs(v.speed))
    total_lines = sum(lines.values()) or 1
    return {
        "scenario": name,
        "lanes": len(graph.lane_indices),
        "road_length_m": round(sum(graph.lengths.values()), 1),
        "av_route_m": [round(float(np.min(route_lengths)), 1), round(float(np.max(route_lengths)), 1)],
        "cbv_after_first_reset": first_try / episodes,
        "mean_cbvs": float(np.mean(cbvs_per_step)) if cbvs_per_step else 0.0,
        "line_share": {k: lines[k] / total_lines for k in (1, 2, 3, 4)},
        "bv_mean_speed": float(np.mean(speeds)) if speeds else 0.0,
        "bv_km": round(km, 2),
        "steps_per_s": steps / wall if wall else 0.0,
        "episodes": episodes,
    }


def traffic_collisions(name: str, episodes: int) -> dict:
    """Rule-based traffic alone (no CBV): BV-BV collisions per vehicle-km, and Edie's flow: BV distance
    travelled over the space-time area of the network (total lane length x simulated time), in
    vehicles per hour and lane."""
    from rift_env.config import make_config
    from rift_env.envs.core import RiftSimulation

    sim = RiftSimulation(make_config(scenario=name, cbv_warmup_s=1e5))
    lane_km = sum(sim.graph.lengths.values()) / 1000.0
    collisions, km, hours = 0, 0.0, 0.0
    for seed in range(episodes):
        sim.reset_traffic(seed)
        while not sim.world.scenario_over:
            events = sim.advance({})
            collisions += sum(1 for a, b in events.collisions if 0 not in (a, b))
            km += sum(abs(v.speed) for v in sim.world.road.vehicles if v.role == "bv") * sim.config.episode.dt / 1000.0
            hours += sim.config.episode.dt / 3600.0
    return {"bv_collisions": collisions, "traffic_km": round(km, 2), "collisions_per_km": collisions / max(km, 1e-9),
            "traffic_hours": hours, "flow_veh_per_h_lane": km / max(lane_km * hours, 1e-9)}


def markdown(rows: list[dict]) -> str:
    head = ("| scenario | lanes | road [km] | AV route [m] | CBV after 1st reset | mean CBVs | lines 1/2/3/4 [%] "
            "| BV collisions / km | BV mean speed [m/s] | flow [veh/h/lane] | env steps/s |")
    out = [head, "|" + "---|" * 11]
    for r in rows:
        shares = {int(k): v for k, v in r["line_share"].items()}  # int keys, or str ones read from JSON
        share = "/".join(f"{100 * shares[k]:.0f}" for k in (1, 2, 3, 4))
        out.append(f"| {r['scenario']} | {r['lanes']} | {r['road_length_m'] / 1000:.2f} | {r['av_route_m'][0]:.0f}-"
                   f"{r['av_route_m'][1]:.0f} | {100 * r['cbv_after_first_reset']:.0f} % | {r['mean_cbvs']:.2f} | "
                   f"{share} | {r['collisions_per_km']:.3f} ({r['bv_collisions']} in {r['traffic_km']:.0f} km) | "
                   f"{r['bv_mean_speed']:.1f} | {r['flow_veh_per_h_lane']:.0f} | {r['steps_per_s']:.0f} |")
    return "\n".join(out)


def main(args: Args) -> None:
    rows = []
    for name in args.scenarios:
        row = {**measure(name, args.episodes), **traffic_collisions(name, args.episodes)}
        rows.append(row)
        print(json.dumps(row), flush=True)
    atomic_write_json(args.out, rows)
    print(markdown(rows))


if __name__ == "__main__":
    main(parse_args())
