"""Train one CBV policy shared by every CBV with RLlib PPO (new API stack) on RIFT Intersection.

:class:`rift_env.integrations.rllib.RiftMultiAgentEnv` turns the PettingZoo view into an RLlib
``MultiAgentEnv``: each CBV is an RLlib agent from its selection until it leaves, and every agent maps
to the one module ``"cbv"``. The observation is the ``"box"`` layout (one vector), so RLlib's default
MLP encoder applies; actions are ``continuous`` (normalised acceleration and steering).

Usage::

    pip install -e ".[rllib]"
    python examples/rllib_ppo.py --iterations 20 --train-batch-size 2000

Prints each iteration's sampled steps, steps per second and mean episode return.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import tyro


@dataclass(frozen=True)
class Args:
    iterations: int = 2
    """training iterations (each samples train_batch_size env steps, then updates)"""
    train_batch_size: int = 400
    """agent steps per training iteration"""
    minibatch_size: int = 100
    """minibatch size of the PPO updates"""
    num_epochs: int = 1
    """passes over each training batch"""
    hidden: tuple[int, ...] = (64, 64)
    """hidden layer sizes of the policy and value networks"""
    scenario: str = "intersection"
    """RIFT scenario"""
    max_cbvs: int = 2
    """CBVs at a time"""
    seed: int = 0
    """seed of RLlib (torch, numpy) and of the env"""
    env_options: dict[str, str] = field(default_factory=dict)
    """further rift_env.EnvConfig options as strings, e.g. reward_style aggressive"""
    threads: int = 1
    """torch threads (one is the fastest for these small networks on a few shared cores)"""


def parse_args(argv: list[str] | None = None) -> Args:
    return tyro.cli(Args, args=argv)


def make_config(args: Args):
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
    from ray.tune.registry import register_env

    from rift_env.integrations.rllib import RiftMultiAgentEnv

    register_env("rift", lambda env_config: RiftMultiAgentEnv(env_config))
    env_config = {"scenario": args.scenario, "action_type": "continuous", "max_cbvs": args.max_cbvs,
                  **args.env_options}
    return (
        PPOConfig()
        .environment("rift", env_config=env_config)
        .env_runners(num_env_runners=0, num_envs_per_env_runner=1, rollout_fragment_length="auto")
        .multi_agent(policies={"cbv"}, policy_mapping_fn=lambda agent_id, episode, **kwargs: "cbv")
        .training(train_batch_size_per_learner=args.train_batch_size, minibatch_size=args.minibatch_size,
                  num_epochs=args.num_epochs, lr=3e-4)
        .rl_module(model_config=DefaultModelConfig(fcnet_hiddens=list(args.hidden)))
        .debugging(seed=args.seed)
    )


def _count(value) -> int:
    """A count from RLlib's metrics: absent or NaN (no episode ended in the window) is 0."""
    if value is None or not math.isfinite(float(value)):
        return 0
    return int(value)


def main(args: Args) -> dict:
    import ray
    import torch

    torch.set_num_threads(args.threads)
    ray.init(num_cpus=1, include_dashboard=False, ignore_reinit_error=True, log_to_driver=False)
    algo = make_config(args).build_algo()
    history = []
    try:
        for i in range(args.iterations):
            start = time.time()
            result = algo.train()
            seconds = time.time() - start
            runners = result["env_runners"]
            steps = _count(runners.get("num_env_steps_sampled"))
            row = {"iteration": i + 1, "env_steps": steps, "seconds": seconds,
                   "env_steps_per_s": steps / seconds if seconds > 0 else float("nan"),
                   "episode_return_mean": float(runners.get("episode_return_mean", float("nan"))),
                   "episodes": _count(runners.get("num_episodes"))}
            history.append(row)
            print(f"iteration {row['iteration']}: {row['env_steps']} env steps in {seconds:.1f} s "
                  f"({row['env_steps_per_s']:.1f} steps/s), {row['episodes']} episodes done, "
                  f"mean return {row['episode_return_mean']:.2f}")
        module = algo.get_module("cbv")
        parameters = sum(p.numel() for p in module.parameters())
    finally:
        algo.stop()
        ray.shutdown()
    return {"history": history, "module_parameters": int(parameters)}


if __name__ == "__main__":
    main(parse_args())
