"""Soak test of both APIs: many short episodes with random valid actions, looking for what breaks.

Episode ``i`` runs combination ``i mod C`` of every registered scenario x every action type
("trajectory", "candidates", "continuous") x both APIs (PettingZoo ``parallel_env``, Gymnasium), with a
fresh environment built from random settings drawn from ``np.random.default_rng([seed, i])``:

* ``episode_duration_s`` in {5, 10, 15, 20} s (few distinct values, so that the scenario caches stay
  warm), ``num_vehicles`` in [6, 30], ``max_cbvs`` in [1, 3], ``observation_layout``, ``reward_style``
  and, for trajectories, ``trajectory_channels`` at random;
* a quarter of the episodes drive the AV with ``av_policy=ReferenceLineFollower`` (trajectory or
  continuous) instead of the rule-based planner;
* actions (all valid): per episode one of "sample" (a seeded sample of the action space), "follower"
  (:class:`rift_env.ReferenceLineFollower` at a random speed on the agent's nested observation; for
  candidates, the valid candidate whose end lies nearest to the follower's) or "noisy" (the follower's
  trajectory or controls plus Gaussian noise, clipped to the space; a random valid candidate).

Every step is checked: observations finite and inside the declared observation space, rewards finite.
Reported (JSON, written atomically, and a summary on stdout):

* crashes: any exception from building, resetting or stepping (type, message, the last frames of the
  traceback, the episode's settings); a reset that raises
  :class:`rift_env.NoCBVSelectedError` (documented: 20 scenarios from the seed without a CBV) is
  counted separately;
* non-finite observations or rewards and observations outside the space (counts, first examples);
* episode lengths (steps: mean, min, max; per API and per combination), wall time;
* memory: resident set size (``/proc/self/statm``, after ``gc.collect()``) every ``--memory-every``
  episodes, and its least-squares slope in MB per 100 episodes after ``--warmup`` episodes.

Usage::

    nice python benchmarks/soak.py --episodes 1000 --seed 0 --out benchmarks/results/soak.json
"""

from __future__ import annotations

import gc
import json
import os
import resource
import sys
import tempfile
import time
import traceback
from collections import Counter, defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import tyro

import rift_env

ACTION_TYPES = ("trajectory", "candidates", "continuous")
APIS = ("parallel", "gymnasium")
DURATIONS_S = (5.0, 10.0, 15.0, 20.0)
NUM_VEHICLES = (6, 30)
POLICIES = ("sample", "follower", "noisy")
MAX_EXAMPLES = 5  # examples kept per kind of finding


# --- scenarios and environments --------------------------------------------------------------------------
def scenario_names() -> list[str]:
    """Names of the registered scenarios: ``rift_env.scenario.SCENARIOS`` (a registry mapping names to
    specs) when it exists, else ``rift_env.config.SCENARIOS`` (a tuple of names), else "intersection"."""
    try:
        from rift_env.scenario import SCENARIOS as registry
    except ImportError:
        registry = getattr(rift_env.config, "SCENARIOS", ("intersection",))
    names = list(registry.keys()) if isinstance(registry, dict) else list(registry)
    return [str(n) for n in names] or ["intersection"]


def gym_id(scenario: str) -> str | None:
    """The scenario's Gymnasium id, if registered."""
    import gymnasium as gym

    try:
        from rift_env.scenario import SCENARIOS as registry
        env_id = getattr(registry.get(scenario), "env_id", None) if isinstance(registry, dict) else None
    except ImportError:
        env_id = None
    if env_id is None:
        env_id = getattr(rift_env.envs.registration, "ENV_IDS", {}).get(scenario)
    return env_id if env_id in gym.registry else None


def make_env(api: str, scenario: str, overrides: dict):
    if api == "parallel":
        return rift_env.parallel_env(scenario=scenario, **overrides)
    import gymnasium as gym

    env_id = gym_id(scenario)
    if env_id is not None:
        return gym.make(env_id, **overrides)
    return rift_env.RiftGymEnv(scenario=scenario, **overrides)


# --- episode settings and actions ------------------------------------------------------------------------
@dataclass(frozen=True)
class EpisodeSpec:
    """What episode ``index`` runs."""

    index: int
    scenario: str
    api: str
    action_type: str
    policy: str
    overrides: dict
    seed: int

    def describe(self) -> dict:
        shown = {k: (type(v).__name__ if callable(v) else v) for k, v in self.overrides.items()}
        return {"episode": self.index, "scenario": self.scenario, "api": self.api, "action_type": self.action_type,
                "policy": self.policy, "seed": self.seed, "overrides": shown}


def episode_spec(index: int, seed: int, combos: list[tuple[str, str, str]]) -> EpisodeSpec:
    scenario, api, action_type = combos[index % len(combos)]
    rng = np.random.default_rng([seed, index])
    overrides: dict[str, Any] = {
        "episode_duration_s": float(rng.choice(DURATIONS_S)),
        "num_vehicles": int(rng.integers(NUM_VEHICLES[0], NUM_VEHICLES[1] + 1)),
        "max_cbvs": int(rng.integers(1, 4)),
        "observation_layout": str(rng.choice(["nested", "flat"])),
        "reward_style": str(rng.choice(["normal", "aggressive"])),
        "action_type": action_type,
    }
    if action_type == "trajectory":
        overrides["trajectory_channels"] = int(rng.choice([2, 6]))
    if rng.random() < 0.25:
        av_type = str(rng.choice(["trajectory", "continuous"]))
        overrides["av_action_type"] = av_type
        overrides["av_policy"] = rift_env.ReferenceLineFollower(target_speed=float(rng.uniform(4.0, 12.0)),
                                                                action_type=av_type)
    return EpisodeSpec(index, scenario, api, action_type, str(rng.choice(POLICIES)), overrides,
                       int(rng.integers(2**31 - 1)))


class ActionMaker:
    """Random valid actions of one episode."""

    def __init__(self, spec: EpisodeSpec, sim, rng: np.random.Generator) -> None:
        self.spec, self.sim, self.rng = spec, sim, rng
        self.follower = rift_env.ReferenceLineFollower(
            target_speed=float(rng.uniform(0.0, 15.0)), line=int(rng.integers(0, 2)),
            action_type="continuous" if spec.action_type == "continuous" else "trajectory")

    def __call__(self, vehicle_id: int, space) -> Any:
        policy, kind = self.spec.policy, self.spec.action_type
        if policy == "sample":
            return space.sample()
        if kind == "candidates":
            trajectories, mask = self.sim.candidates(vehicle_id)
            valid = np.flatnonzero(mask > 0)
            if policy == "noisy":
                return int(self.rng.choice(valid))
            end = self.follower(self.sim.observe(vehicle_id))[-1, :2]  # the candidate ending nearest to it
            return int(valid[np.argmin(np.linalg.norm(trajectories[valid, -1, :2] - end, axis=1))])
        action = self.follower(self.sim.observe(vehicle_id))
        if policy == "noisy":
            action = np.clip(action + self.rng.normal(0.0, 0.2 if kind == "continuous" else 0.5, action.shape),
                             space.low[..., :action.shape[-1]], space.high[..., :action.shape[-1]])
        return action


# --- checks ----------------------------------------------------------------------------------------------
class Findings:
    """Counts and first examples of each kind of problem."""

    def __init__(self) -> None:
        self.counts: Counter = Counter()
        self.examples: dict[str, list] = defaultdict(list)

    def add(self, kind: str, example: dict) -> None:
        self.counts[kind] += 1
        if len(self.examples[kind]) < MAX_EXAMPLES:
            self.examples[kind].append(example)


def check_observation(findings: Findings, space, obs: dict, where: dict) -> None:
    bad = [k for k, v in obs.items() if not np.all(np.isfinite(v))]
    if bad:
        findings.add("non_finite_observation", {**where, "keys": bad})
    if not space.contains(obs):
        outside = [k for k, v in obs.items() if k in space.spaces and not space.spaces[k].contains(v)]
        missing = sorted(set(space.spaces) - set(obs))
        findings.add("observation_outside_space", {**where, "keys": outside, "missing": missing})


def check_reward(findings: Findings, reward: float, where: dict) -> None:
    if not np.isfinite(reward):
        findings.add("non_finite_reward", {**where, "reward": repr(reward)})


def traceback_summary(exc: BaseException, frames: int = 4) -> list[str]:
    tb = traceback.extract_tb(exc.__traceback__)[-frames:]
    return [f"{Path(f.filename).name}:{f.lineno} in {f.name}: {f.line}" for f in tb]


# --- episodes --------------------------------------------------------------------------------------------
def run_parallel(env, spec: EpisodeSpec, findings: Findings, rng: np.random.Generator) -> int:
    sim = env.unwrapped.sim
    act = ActionMaker(spec, sim, rng)
    obs, _ = env.reset(seed=spec.seed)
    for agent in obs:
        check_observation(findings, env.observation_space(agent), obs[agent], {**spec.describe(), "step": 0})
    steps = 0
    while env.agents:
        actions = {}
        for agent in env.agents:
            space = env.action_space(agent)
            space.seed(int(rng.integers(2**31 - 1)))
            actions[agent] = act(int(agent.split("_")[1]), space)
        obs, rewards, terms, truncs, infos = env.step(actions)
        steps += 1
        where = {"episode": spec.index, "step": steps}
        for agent, o in obs.items():
            check_observation(findings, env.observation_space(agent), o, {**where, "agent": agent})
            check_reward(findings, rewards[agent], {**where, "agent": agent})
        if not (set(obs) == set(rewards) == set(terms) == set(truncs) == set(infos)):
            findings.add("inconsistent_dict_keys", where)
    return steps


def run_gymnasium(env, spec: EpisodeSpec, findings: Findings, rng: np.random.Generator) -> int:
    sim = env.unwrapped.sim
    act = ActionMaker(spec, sim, rng)
    obs, _ = env.reset(seed=spec.seed)
    env.action_space.seed(int(rng.integers(2**31 - 1)))
    check_observation(findings, env.observation_space, obs, {"episode": spec.index, "step": 0})
    steps, done = 0, False
    while not done:
        obs, reward, term, trunc, _ = env.step(act(env.unwrapped.ego, env.action_space))
        steps += 1
        where = {"episode": spec.index, "step": steps}
        check_observation(findings, env.observation_space, obs, where)
        check_reward(findings, reward, where)
        done = term or trunc
    return steps


def resident_mb() -> float:
    """Current resident set size [MB] (``/proc/self/statm``; peak RSS where that is missing)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError, IndexError):
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def slope_per_100(samples: list[tuple[int, float]], warmup: int) -> float | None:
    """Least-squares slope of RSS [MB] against episodes after ``warmup``, per 100 episodes."""
    pts = [(e, m) for e, m in samples if e >= warmup]
    if len(pts) < 3:
        return None
    e, m = np.array(pts, dtype=np.float64).T
    return float(np.polyfit(e, m, 1)[0] * 100.0)


def write_json(path: Path, obj: Any) -> None:
    """Write JSON atomically: ``rift_env.io.atomic_write_json`` when it exists, else a temporary file in
    the same folder, fsync, ``os.replace``."""
    try:
        from rift_env.io import atomic_write_json
    except ImportError:
        atomic_write_json = None
    if atomic_write_json is not None:
        atomic_write_json(path, obj, indent=2)
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(obj, f, indent=2)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def summarise_lengths(lengths: list[int]) -> dict:
    if not lengths:
        return {"episodes": 0}
    a = np.array(lengths)
    return {"episodes": int(a.size), "mean": round(float(a.mean()), 2), "min": int(a.min()), "max": int(a.max())}


def soak(episodes: int, seed: int, memory_every: int, warmup: int, scenarios: list[str] | None = None,
         progress: bool = True) -> dict:
    names = scenarios or scenario_names()
    combos = [(s, api, a) for s in names for a in ACTION_TYPES for api in APIS]
    findings = Findings()
    crashes, no_cbv = [], []
    lengths: dict[str, list[int]] = defaultdict(list)
    end_reasons: Counter = Counter()
    memory: list[tuple[int, float]] = [(0, resident_mb())]
    start = time.perf_counter()
    total_steps = 0
    for i in range(episodes):
        spec = episode_spec(i, seed, combos)
        rng = np.random.default_rng([seed, i, 1])
        env = None
        try:
            env = make_env(spec.api, spec.scenario, spec.overrides)
            run = run_parallel if spec.api == "parallel" else run_gymnasium
            steps = run(env, spec, findings, rng)
            total_steps += steps
            key = f"{spec.scenario}/{spec.api}/{spec.action_type}"
            lengths[key].append(steps)
            world = env.unwrapped.sim.world  # a Gymnasium episode may end with its CBV, before the scenario
            end_reasons[world.end_reason if world.scenario_over else "cbv_released_first"] += 1
        except rift_env.NoCBVSelectedError as exc:
            no_cbv.append({**spec.describe(), "message": str(exc)})
        except Exception as exc:  # noqa: BLE001 - a soak reports every failure and goes on
            crashes.append({**spec.describe(), "type": type(exc).__name__, "message": str(exc)[:500],
                            "traceback": traceback_summary(exc)})
        finally:
            if env is not None:
                env.close()
            del env
        if (i + 1) % memory_every == 0 or i + 1 == episodes:
            gc.collect()
            memory.append((i + 1, resident_mb()))
        if progress and ((i + 1) % 50 == 0 or i + 1 == episodes):
            elapsed = time.perf_counter() - start
            print(f"[soak] {i + 1}/{episodes} episodes, {elapsed:.0f} s, crashes {len(crashes)}, "
                  f"no-CBV resets {len(no_cbv)}, findings {dict(findings.counts)}, RSS {memory[-1][1]:.0f} MB",
                  file=sys.stderr, flush=True)
    wall = time.perf_counter() - start
    by_api = {api: [n for key, v in lengths.items() if f"/{api}/" in key for n in v] for api in APIS}
    all_lengths = [n for v in lengths.values() for n in v]
    rss = [m for _, m in memory]
    return {
        "settings": {"episodes": episodes, "seed": seed, "memory_every": memory_every, "warmup": warmup,
                     "scenarios": names, "action_types": list(ACTION_TYPES), "apis": list(APIS),
                     "durations_s": list(DURATIONS_S), "num_vehicles": list(NUM_VEHICLES),
                     "python": sys.version.split()[0], "numpy": np.__version__,
                     "rift_env": getattr(rift_env, "__version__", "?")},
        "crashes": len(crashes),
        "crash_details": crashes,
        "no_cbv_resets": len(no_cbv),
        "no_cbv_details": no_cbv[:MAX_EXAMPLES],
        "findings": dict(findings.counts),
        "finding_examples": dict(findings.examples),
        "episode_steps": summarise_lengths(all_lengths),
        "episode_steps_by_api": {api: summarise_lengths(v) for api, v in by_api.items()},
        "episode_steps_by_combination": {k: summarise_lengths(v) for k, v in sorted(lengths.items())},
        "end_reasons": dict(end_reasons),
        "wall_time_s": round(wall, 1),
        "steps": total_steps,
        "steps_per_s": round(total_steps / wall, 1) if wall > 0 else None,
        "memory": {"samples": [[e, round(m, 1)] for e, m in memory],
                   "start_mb": round(rss[0], 1), "end_mb": round(rss[-1], 1), "max_mb": round(max(rss), 1),
                   "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1),
                   "slope_mb_per_100_episodes_after_warmup": slope_per_100(memory, warmup)},
    }


@dataclass(frozen=True)
class Args:
    """Soak test of both APIs: many short episodes with random valid actions, looking for what breaks."""

    episodes: int = 1000
    """episodes to run"""
    seed: int = 0
    """seed of the settings, seeds and actions"""
    out: Path = Path("soak_results.json")
    """JSON report (written atomically)"""
    memory_every: int = 10
    """sample RSS every this many episodes"""
    warmup: int | None = None
    """episodes before the memory slope is fitted (None: a fifth of --episodes)"""
    scenarios: tuple[str, ...] | None = None
    """subset of scenario names (None: all)"""
    quiet: bool = False
    """no progress lines on stderr"""


def parse_args(argv: list[str] | None = None) -> Args:
    """Command-line arguments from the fields of :class:`Args` (their docstrings are the help)."""
    return tyro.cli(Args, args=argv)


def main(args: Args) -> int:
    if args.episodes < 1 or args.memory_every < 1:
        raise ValueError("--episodes and --memory-every must be >= 1")
    warmup = args.warmup if args.warmup is not None else args.episodes // 5
    scenarios = list(args.scenarios) if args.scenarios is not None else None
    report = soak(args.episodes, args.seed, args.memory_every, warmup, scenarios, progress=not args.quiet)
    write_json(args.out, report)
    steps, mem = report["episode_steps"], report["memory"]
    print(f"episodes {args.episodes} over {report['settings']['scenarios']} x {list(ACTION_TYPES)} x {list(APIS)}")
    print(f"crashes {report['crashes']}, no-CBV resets {report['no_cbv_resets']}, findings {report['findings']}")
    print(f"episode steps mean {steps.get('mean')} min {steps.get('min')} max {steps.get('max')}; "
          f"wall {report['wall_time_s']} s, {report['steps_per_s']} steps/s")
    print(f"RSS {mem['start_mb']} -> {mem['end_mb']} MB (max {mem['max_mb']}), slope after warm-up "
          f"{mem['slope_mb_per_100_episodes_after_warmup']} MB / 100 episodes; report in {args.out}")
    return 1 if report["crashes"] or report["findings"] else 0


if __name__ == "__main__":
    sys.exit(main(parse_args()))
