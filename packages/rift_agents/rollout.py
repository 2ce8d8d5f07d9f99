"""Closed-loop collection for RL fine-tuning (SPEC section 12, paper Algorithm 1).

The old policy (eval mode) drives every CBV of one or more :func:`rift_env.parallel_env` scenarios
(:class:`~rift_agents.workers.RunnerPool`: in this process or in worker processes, one batched planner
call per step across all of them). :attr:`CollectConfig.scenarios` may name several scenarios: seed
``s`` then runs ``scenarios[s % len(scenarios)]`` (:func:`~rift_agents.scenarios.scenario_of`), so
consecutive seeds cycle through them and a collection stays deterministic. At each CBV step it outputs ``G = R x M`` candidates and their
scores; all ``G`` are forward-simulated (SPEC section 7) and their returns become group advantages;
the greedy candidate is executed. Each transition keeps what every fine-tuning method needs: the
frozen generator's decoder states (so the generator runs once per sample), the old logits, the
candidate mask, the returns and advantages, the executed index, the env reward, the step's collision
and off-road flags, the rule-based teacher's speed and the candidates' speeds, and which CBV life the
step belongs to.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch

from rift_agents.batch import PlannerBatch, collate, concat_batches, to_actions
from rift_agents.losses import group_advantages
from rift_agents.planner.model import PlutoPolicy
from rift_agents.returns import path_speed
from rift_agents.run_state import CorruptFileError, load_tensor_file, save_tensor_file
from rift_agents.workers import Plan, RunnerConfig, RunnerPool


@dataclass
class Transitions:
    """``N`` CBV steps, in collection order (the steps of one CBV life are in time order).

    Attributes:
        hidden: ``(N, R, M, D)`` frozen decoder states.
        candidate_mask: ``(N, G)`` bool.
        old_logits: ``(N, G)`` scores of the collecting policy (``-inf`` where masked).
        returns: ``(N, G)`` forward-simulation returns of every candidate.
        advantages: ``(N, G)`` group advantages of those returns.
        executed: ``(N,)`` index of the executed (greedy) candidate.
        env_reward: ``(N,)`` dense reward of the real step.
        done: ``(N,)`` bool, the CBV's life ended with this step (terminated or truncated).
        terminated: ``(N,)`` bool, it ended by a terminal event (collision, goal, release).
        collision: ``(N,)`` bool, the CBV collided in the real step.
        offroad: ``(N,)`` bool, the CBV was off-road after the real step.
        teacher_speed: ``(N,)`` the rule-based teacher's mean speed over the horizon [m/s].
        candidate_speed: ``(N, G)`` mean speed of every candidate over the horizon [m/s].
        track: ``(N,)`` long, id of the CBV life.
        observations: the planner inputs of every step (only when collected with
            ``store_observations``, for methods that train the generator too).
    """

    hidden: torch.Tensor
    candidate_mask: torch.Tensor
    old_logits: torch.Tensor
    returns: torch.Tensor
    advantages: torch.Tensor
    executed: torch.Tensor
    env_reward: torch.Tensor
    done: torch.Tensor
    terminated: torch.Tensor
    collision: torch.Tensor
    offroad: torch.Tensor
    teacher_speed: torch.Tensor
    candidate_speed: torch.Tensor
    track: torch.Tensor
    observations: PlannerBatch | None = None

    def __len__(self) -> int:
        return self.hidden.shape[0]

    def index(self, idx) -> Transitions:
        values = {f.name: getattr(self, f.name)[idx] for f in fields(self) if f.name != "observations"}
        return Transitions(**values, observations=None if self.observations is None else self.observations.index(idx))

    @property
    def executed_returns(self) -> torch.Tensor:
        """``(N,)`` forward-simulation return of the executed candidate."""
        return self.returns.gather(1, self.executed[:, None]).squeeze(1)


TRANSITIONS_KIND = "transitions"


def save_transitions(path: str | Path, data: Transitions) -> None:
    """Write ``data`` as a checksummed tensor file (:mod:`rift_agents.run_state`), atomically; the
    stored observations, when there are any, as ``observations/<field>``."""
    tensors = {f.name: getattr(data, f.name) for f in fields(Transitions) if f.name != "observations"}
    if data.observations is not None:
        tensors.update({f"observations/{f.name}": getattr(data.observations, f.name)
                        for f in fields(PlannerBatch)})
    save_tensor_file(path, TRANSITIONS_KIND, {"steps": len(data)}, tensors)


def load_transitions(path: str | Path) -> Transitions:
    """Read transitions written by :func:`save_transitions` (checksum verified, nothing unpickled).

    Raises:
        FileNotFoundError: no such file.
        CorruptFileError: (a ``ValueError``) the file is damaged, modified or holds other data.
    """
    meta, tensors = load_tensor_file(path, TRANSITIONS_KIND)
    names = [f.name for f in fields(Transitions) if f.name != "observations"]
    observation_names = [f"observations/{f.name}" for f in fields(PlannerBatch)]
    has_observations = any(k.startswith("observations/") for k in tensors)
    missing = [k for k in names + (observation_names if has_observations else []) if k not in tensors]
    if missing or any(tensors[k].shape[:1] != (meta.get("steps"),) for k in names if k in tensors):
        raise CorruptFileError(f"{path} does not hold complete transitions of {meta.get('steps')} steps "
                               f"(missing {missing})")
    observations = None
    if has_observations:
        observations = PlannerBatch(**{k.removeprefix("observations/"): tensors[k] for k in observation_names})
    return Transitions(**{k: tensors[k] for k in names}, observations=observations)


@dataclass(frozen=True)
class CollectConfig:
    """How transitions are collected."""

    horizon: int = 40
    """Forward-simulation steps (4 s)."""
    gamma: float = 0.98
    """Discount of the forward-simulation returns."""
    max_cbvs: int = 3
    """CBVs at a time (3 for training, 2 for evaluation)."""
    reward_style: str = "normal"
    """Driving style of the reward model."""
    teacher_speed: float | None = None
    """Target speed of the rule-based teacher of SFT, RTR and RS [m/s]; None: the ``cruise_speed`` of
    each step's scenario (10 m/s on the Intersection, 20 on the Highway)."""
    scenarios: tuple[str, ...] = ("intersection",)
    """Scenarios of the seeds, cycled (seed ``s`` runs ``scenarios[s % len(scenarios)]``)."""
    env_overrides: dict[str, Any] = field(default_factory=dict)
    """Further :class:`rift_env.EnvConfig` overrides for every scenario (e.g. ``av_policy``); not the
    scenario itself (``scenarios``)."""

    def runner_config(self, record_metrics: bool) -> RunnerConfig:
        env = {"max_cbvs": self.max_cbvs, "reward_style": self.reward_style, **self.env_overrides}
        return RunnerConfig(env=env, horizon=self.horizon, gamma=self.gamma, teacher_speed=self.teacher_speed,
                            record_metrics=record_metrics, scenarios=tuple(self.scenarios))


def _line_of(reference_lines_mask: np.ndarray, r: int, m: int) -> np.ndarray:
    """Reference line of every candidate; candidates of padded lines use the first valid line."""
    line = np.repeat(np.arange(r), m)
    valid = np.asarray(reference_lines_mask)[:r] > 0
    return np.where(valid[line], line, int(np.argmax(valid)))


def collect(policy: PlutoPolicy, steps: int, seeds: list[int] | np.ndarray, config: CollectConfig | None = None,
            progress=None, whole_episodes: bool = False, workers: int = 1, record_metrics: bool = False,
            store_observations: bool = False, in_process: bool = False,
            pool: RunnerPool | None = None, batch_per_runner: bool = False) -> tuple[Transitions, dict]:
    """Run scenarios from ``seeds`` until ``steps`` CBV steps are stored.

    Runner ``w`` of ``workers`` takes ``seeds[w::workers]`` in order; ``workers > 1`` runs each in its
    own process. With ``workers = 1`` everything runs in this process.

    Args:
        progress: an optional tqdm bar, advanced by the stored steps.
        whole_episodes: finish the running scenarios after ``steps`` are reached (for evaluation), and
            run every seed when ``steps`` is 0 or less.
        record_metrics: record the metrics suite of every scenario (``stats["episode_records"]``, in
            seed order, and their seeds ``stats["episode_seeds"]``).
        store_observations: keep the planner inputs (for methods that train the generator).
        in_process: run all ``workers`` runners in this process (same results as worker processes).
        pool: a :class:`~rift_agents.workers.RunnerPool` of ``workers`` runners to reuse (it stays
            open); by default a pool is made for this call and closed after it.
        batch_per_runner: one planner call per runner and step (the CBVs of one scenario) instead of
            one over all runners: the planner's inputs then do not depend on ``workers``, so neither do
            its outputs to the last bit (evaluation); one call over all runners is faster.

    Returns:
        The transitions and statistics (episodes used, stored CBV steps in all and per scenario, mean
        executed return, mean env reward).

    Raises:
        ValueError: when the seeds run out before ``steps`` are stored (``whole_episodes`` False).
    """
    config = config or CollectConfig()
    if workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    policy.eval()
    if whole_episodes and steps <= 0:
        steps = 1 << 62
    seeds = [int(s) for s in seeds]
    seed_lists = [seeds[w::workers] for w in range(workers)]
    own_pool = pool is None
    if own_pool:
        pool = RunnerPool(config.runner_config(record_metrics), seed_lists, processes=workers > 1 and not in_process)
    else:
        pool.configure(config.runner_config(record_metrics), seed_lists)
    store: dict[str, list] = {f.name: [] for f in fields(Transitions)}
    tracks: dict[tuple[int, int, str], int] = {}
    episode_of = [0] * workers
    scenario_rows: list[str] = []
    n = 0
    try:
        live = {w: o for w, o in pool.call("next_scenario", {w: () for w in range(workers)}).items() if o is not None}
        for w in live:
            episode_of[w] += 1
        while live and (whole_episodes or n < steps):
            keys = [(w, a) for w in sorted(live) for a in live[w]]
            if batch_per_runner:
                groups = [[live[w][a] for a in live[w]] for w in sorted(live)]
                batches = [collate(g, policy.config) for g in groups]
                with torch.no_grad():
                    outs = [policy(b) for b in batches]
                out = type(outs[0])(**{f.name: torch.cat([getattr(o, f.name) for o in outs])
                                       for f in fields(outs[0])})
                batch = concat_batches(batches) if store_observations else None
            else:
                batch = collate([live[w][a] for w, a in keys], policy.config)
                with torch.no_grad():
                    out = policy(batch)
            b, r, m = out.trajectories.shape[:3]
            candidates = to_actions(out.trajectories.reshape(b, r * m, *out.trajectories.shape[-2:]))
            executed = out.logits.argmax(dim=1)
            plans: dict[int, dict[str, Plan]] = {w: {} for w in live}
            for i, (w, a) in enumerate(keys):
                plans[w][a] = Plan(candidates=candidates[i], executed=int(executed[i]),
                                   line_of=_line_of(live[w][a]["reference_lines_mask"], r, m))
            results = pool.call("step", {w: (p,) for w, p in plans.items()})
            by_key = {(w, s.agent): s for w, (agent_steps, _) in results.items() for s in agent_steps}
            rows = [by_key[k] for k in keys]
            scenario_rows.extend(s.scenario for s in rows)
            returns = torch.as_tensor(np.stack([s.returns for s in rows]), dtype=torch.float32)
            store["hidden"].append(out.hidden)
            store["candidate_mask"].append(out.candidate_mask)
            store["old_logits"].append(out.logits)
            store["returns"].append(returns)
            store["advantages"].append(group_advantages(returns, out.candidate_mask))
            store["executed"].append(executed)
            store["env_reward"].append(torch.tensor([s.reward for s in rows], dtype=torch.float32))
            store["done"].append(torch.tensor([s.terminated or s.truncated for s in rows]))
            store["terminated"].append(torch.tensor([s.terminated for s in rows]))
            store["collision"].append(torch.tensor([s.collision for s in rows]))
            store["offroad"].append(torch.tensor([s.offroad for s in rows]))
            store["teacher_speed"].append(torch.tensor([s.teacher_speed for s in rows], dtype=torch.float32))
            store["candidate_speed"].append(torch.as_tensor(path_speed(candidates, max(config.horizon, 1)),
                                                            dtype=torch.float32))
            store["track"].append(torch.tensor([tracks.setdefault((w, episode_of[w], a), len(tracks))
                                                for w, a in keys], dtype=torch.long))
            if store_observations:
                store["observations"].append(batch)
            n += b
            if progress is not None:
                progress.update(min(b, max(steps - (n - b), 0)))
            live = {w: o for w, (_, o) in results.items() if o is not None}
            finished = [w for w, (_, o) in results.items() if o is None]
            if finished and n < steps:  # new scenarios only while steps are missing
                restarted = pool.call("next_scenario", {w: () for w in finished})
                for w, o in restarted.items():
                    if o is not None:
                        live[w] = o
                        episode_of[w] += 1
        if n < steps and not whole_episodes:
            raise ValueError(f"{len(seeds)} seeds gave only {n} of {steps} CBV steps; pass more seeds")
        records = [rec for recs in pool.call("episode_records", {w: () for w in range(workers)}).values()
                   for rec in recs] if record_metrics else []
    finally:
        if own_pool:
            pool.close()
    if n == 0:
        raise ValueError(f"the {len(seeds)} seeds gave no CBV step")
    keep = n if whole_episodes else steps
    observations = store.pop("observations")
    obs = concat_batches(observations).index(slice(0, keep)) if store_observations else None
    data = Transitions(**{k: torch.cat(v)[:keep] for k, v in store.items()}, observations=obs)
    kept = scenario_rows[:keep]
    stats = {"episodes": sum(episode_of), "cbv_steps": len(data),
             "cbv_steps_by_scenario": {name: kept.count(name) for name in config.scenarios if name in kept},
             "mean_executed_return": float(data.executed_returns.mean()) if len(data) else float("nan"),
             "mean_env_reward": float(data.env_reward.mean()) if len(data) else float("nan")}
    if record_metrics:
        ordered = sorted(records, key=lambda sr: sr[0])
        stats["episode_records"] = [rec for _, rec in ordered]
        stats["episode_seeds"] = [seed for seed, _ in ordered]
    return data, stats
