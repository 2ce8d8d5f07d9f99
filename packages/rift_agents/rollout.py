"""Closed-loop collection for RL fine-tuning (SPEC section 12, paper Algorithm 1).

The old policy (eval mode) drives every CBV of a :func:`rift_env.parallel_env`: at each CBV step it
outputs ``G = R x M`` candidates and their scores; all ``G`` are forward-simulated (SPEC section 7)
and their returns become group advantages; the greedy candidate is executed. Each transition keeps
what the scoring-head methods need: the frozen generator's decoder states (so the generator runs once
per sample), the old logits, the candidate mask, the returns and advantages, the executed index, the
env reward and whether the CBV's life ended.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
import torch

import rift_env
from rift_agents.batch import collate, to_actions
from rift_agents.losses import group_advantages
from rift_agents.planner.model import PlutoPolicy


@dataclass
class Transitions:
    """``N`` CBV steps.

    Attributes:
        hidden: ``(N, R, M, D)`` frozen decoder states.
        candidate_mask: ``(N, G)`` bool.
        old_logits: ``(N, G)`` scores of the collecting policy (``-inf`` where masked).
        returns: ``(N, G)`` forward-simulation returns of every candidate.
        advantages: ``(N, G)`` group advantages of those returns.
        executed: ``(N,)`` index of the executed (greedy) candidate.
        env_reward: ``(N,)`` dense reward of the real step.
        done: ``(N,)`` bool, the CBV's life ended with this step.
    """

    hidden: torch.Tensor
    candidate_mask: torch.Tensor
    old_logits: torch.Tensor
    returns: torch.Tensor
    advantages: torch.Tensor
    executed: torch.Tensor
    env_reward: torch.Tensor
    done: torch.Tensor

    def __len__(self) -> int:
        return self.hidden.shape[0]

    def index(self, idx) -> Transitions:
        return Transitions(**{f.name: getattr(self, f.name)[idx] for f in fields(self)})

    @property
    def executed_returns(self) -> torch.Tensor:
        """``(N,)`` forward-simulation return of the executed candidate."""
        return self.returns.gather(1, self.executed[:, None]).squeeze(1)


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


def collect(policy: PlutoPolicy, steps: int, seeds: list[int] | np.ndarray, config: CollectConfig | None = None,
            progress=None, recorder=None, whole_episodes: bool = False) -> tuple[Transitions, dict]:
    """Run scenarios from ``seeds`` (in order, as many as needed) until ``steps`` CBV steps are stored.

    Args:
        recorder: an optional :class:`rift_env.metrics.MetricsRecorder` fed by the env's simulation.
        whole_episodes: finish the running scenario after ``steps`` are reached (for evaluation), and
            run every seed when ``steps`` is 0 or less.

    Returns:
        The transitions and statistics (episodes used, mean executed return, mean env reward).
    """
    config = config or CollectConfig()
    policy.eval()
    env = rift_env.parallel_env(max_cbvs=config.max_cbvs, reward_style=config.reward_style)
    if recorder is not None:
        recorder.attach(env.sim)
    if whole_episodes and steps <= 0:
        steps = 1 << 62
    store: dict[str, list[torch.Tensor]] = {f.name: [] for f in fields(Transitions)}
    n, episodes = 0, 0
    seeds = list(seeds)
    while n < steps:
        if episodes >= len(seeds):
            if whole_episodes:
                break
            raise ValueError(f"{len(seeds)} seeds gave only {n} of {steps} CBV steps; pass more seeds")
        obs, _ = env.reset(seed=int(seeds[episodes]))
        episodes += 1
        while env.agents and (n < steps or whole_episodes):
            agents = list(env.agents)
            with torch.no_grad():
                out = policy(collate([obs[a] for a in agents], policy.config))
            b, r, m = out.trajectories.shape[:3]
            flat = out.trajectories.reshape(b, r * m, *out.trajectories.shape[-2:])
            line_of = torch.arange(r).repeat_interleave(m)
            returns = torch.zeros(b, r * m)
            actions = {}
            executed = out.logits.argmax(dim=1)
            for i, agent in enumerate(agents):
                valid_lines = obs[agent]["reference_lines_mask"] > 0
                lines = np.where(valid_lines[line_of.numpy()], line_of.numpy(), int(np.argmax(valid_lines)))
                rollout = env.forward_simulate(agent, to_actions(flat[i]), horizon=config.horizon,
                                               gamma=config.gamma, line_of=lines)
                returns[i] = torch.as_tensor(rollout.returns, dtype=torch.float32)
                actions[agent] = to_actions(flat[i, executed[i]])
            obs, rewards, terms, truncs, _ = env.step(actions)
            advantages = group_advantages(returns, out.candidate_mask)
            for key, value in (("hidden", out.hidden), ("candidate_mask", out.candidate_mask),
                               ("old_logits", out.logits), ("returns", returns), ("advantages", advantages),
                               ("executed", executed),
                               ("env_reward", torch.tensor([rewards[a] for a in agents], dtype=torch.float32)),
                               ("done", torch.tensor([terms[a] or truncs[a] for a in agents]))):
                store[key].append(value)
            n += b
            if progress is not None:
                progress.update(b)
    keep = n if whole_episodes else steps
    data = Transitions(**{k: torch.cat(v)[:keep] for k, v in store.items()})
    stats = {"episodes": episodes, "cbv_steps": len(data),
             "mean_executed_return": float(data.executed_returns.mean()),
             "mean_env_reward": float(data.env_reward.mean())}
    return data, stats
