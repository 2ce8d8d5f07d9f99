"""Train a CBV policy with Stable-Baselines3 PPO on the Gymnasium view of RIFT Intersection.

One Gymnasium episode is the life of one critical background vehicle (CBV); the agent drives it with
``continuous`` actions (normalised acceleration and steering) and is rewarded by the state-wise
reward model. ``MultiInputPolicy`` flattens each ``Box`` of the ``Dict`` observation and concatenates
them. After training, the policy is evaluated deterministically on seeded episodes and saved.

Usage::

    python examples/sb3_ppo.py --total-timesteps 20000 --seed 1
    tensorboard --logdir runs/sb3_ppo                 # when tensorboard is installed

Needs the ``agents`` extra (torch, stable-baselines3; tensorboard optional).
"""

from __future__ import annotations

import importlib.util
import time
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
import tyro
from stable_baselines3 import PPO
from stable_baselines3.common.monitor import Monitor

import rift_env  # noqa: F401  (registers RIFT-Intersection-v0)
from rift_agents.evaluation import EVAL_SEED_OFFSET
from rift_env.io import atomic_path

ENV_ID = "RIFT-Intersection-v0"


@dataclass(frozen=True)
class Args:
    total_timesteps: int = 20_000
    """total environment steps of training"""
    seed: int = 1
    """seed of PPO (torch, numpy) and of the training env's first reset"""
    n_steps: int = 512
    """steps collected per rollout before each PPO update"""
    batch_size: int = 64
    """minibatch size of the PPO updates"""
    eval_episodes: int = 5
    """deterministic evaluation episodes after training (the held-out seeds 1000000, 1000001, ...)"""
    output_dir: str = "runs/sb3_ppo"
    """folder of the saved model and of the TensorBoard logs"""
    device: str = "cpu"
    """torch device of the policy"""
    verbose: int = 1
    """Stable-Baselines3 verbosity (0: silent, 1: training statistics)"""


def parse_args(argv: list[str] | None = None) -> Args:
    """Command-line arguments from the fields of :class:`Args` (their docstrings are the help)."""
    return tyro.cli(Args, args=argv)


def make_env() -> gym.Env:
    # "flat": every observation entry is a 1-D box, as Stable-Baselines3 expects of Dict spaces.
    return gym.make(ENV_ID, action_type="continuous", observation_layout="flat")


def evaluate(model: PPO, episodes: int) -> tuple[list[float], list[int]]:
    """Deterministic returns and lengths of ``episodes`` episodes on the held-out seeds 1000000, 1000001, ..."""
    env = make_env()
    returns, lengths = [], []
    for i in range(episodes):
        obs, info = env.reset(seed=EVAL_SEED_OFFSET + i)
        episode_return, length, done = 0.0, 0, False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, info = env.step(action)
            episode_return += float(reward)
            length += 1
            done = terminated or truncated
        end = info.get("release_reason") or info.get("scenario_end_reason")
        print(f"eval episode {i} (seed {EVAL_SEED_OFFSET + i}): return {episode_return:.2f}, length {length}, "
              f"end {end}")
        returns.append(episode_return)
        lengths.append(length)
    env.close()
    return returns, lengths


def main(args: Args) -> dict:
    output_dir = Path(args.output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    tensorboard_log = str(output_dir) if importlib.util.find_spec("tensorboard") is not None else None
    if tensorboard_log is None:
        print("tensorboard is not installed: no TensorBoard logs")

    env = Monitor(make_env())
    model = PPO("MultiInputPolicy", env, n_steps=args.n_steps, batch_size=args.batch_size, seed=args.seed,
                device=args.device, tensorboard_log=tensorboard_log, verbose=args.verbose)
    start = time.time()
    model.learn(total_timesteps=args.total_timesteps, tb_log_name="ppo")
    train_time = time.time() - start
    model_path = output_dir / "ppo_rift_intersection.zip"
    with atomic_path(model_path) as temporary:
        model.save(temporary)
    env.close()
    print(f"trained {model.num_timesteps} steps in {train_time:.1f} s; saved {model_path}")

    returns, lengths = evaluate(model, args.eval_episodes)
    mean_return = float(np.mean(returns)) if returns else float("nan")
    mean_length = float(np.mean(lengths)) if lengths else float("nan")
    print(f"evaluation over {args.eval_episodes} episodes: mean return {mean_return:.2f}, "
          f"mean length {mean_length:.1f}")
    return {"model_path": str(model_path), "mean_return": mean_return, "mean_length": mean_length,
            "returns": returns, "lengths": lengths, "tensorboard_log": tensorboard_log}


if __name__ == "__main__":
    main(parse_args())
