"""Train one CBV policy shared by every CBV slot with SuperSuit vector envs and Stable-Baselines3 PPO.

The PettingZoo view with ``agent_ids="slots"`` has the fixed agents ``cbv_0 .. cbv_<max_cbvs - 1>``
from reset until the scenario ends (an empty slot observes zeros with its ``active`` flag 0, and its
action is ignored), and ``observation_layout="box"`` gives each one a single ``Box`` vector. SuperSuit
then turns the agents into the environments of a vector env (``pettingzoo_env_to_vec_env_v1``), stacks
copies of it (``concat_vec_envs_v1``) and hands it to Stable-Baselines3 as a ``VecEnv``; PPO trains one
``MlpPolicy`` on every slot's experience.

Usage::

    pip install -e ".[supersuit]"
    python examples/supersuit_sb3.py --total-timesteps 20000

Prints the training speed and the mean reward per slot step of a deterministic evaluation.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import supersuit as ss
import torch
import tyro
from stable_baselines3 import PPO
from stable_baselines3.common.utils import set_random_seed

import rift_env
from rift_env.io import atomic_path


@dataclass(frozen=True)
class Args:
    total_timesteps: int = 20_000
    """total slot steps of training (each env step gives max_cbvs * num_vec_envs of them)"""
    n_steps: int = 256
    """env steps per vector env between PPO updates"""
    batch_size: int = 128
    """minibatch size of the PPO updates"""
    num_vec_envs: int = 1
    """copies of the multi-agent env in the vector env"""
    num_cpus: int = 0
    """worker processes of concat_vec_envs_v1 (0: all in this process)"""
    scenario: str = "intersection"
    """RIFT scenario"""
    max_cbvs: int = 2
    """CBV slots"""
    seed: int = 1
    """seed of PPO and of the env"""
    eval_steps: int = 200
    """env steps of the deterministic evaluation after training"""
    output_dir: str = "runs/supersuit_sb3"
    """folder of the saved model"""
    verbose: int = 1
    """Stable-Baselines3 verbosity"""
    threads: int = 1
    """torch threads (one is the fastest for these small networks on a few shared cores)"""


def parse_args(argv: list[str] | None = None) -> Args:
    return tyro.cli(Args, args=argv)


def make_parallel_env(args: Args, **overrides):
    return rift_env.parallel_env(args.scenario, agent_ids="slots", observation_layout="box",
                                 action_type="continuous", max_cbvs=args.max_cbvs, **overrides)


def make_vec_env(args: Args):
    """The SuperSuit vector env of Stable-Baselines3 over the slots of ``num_vec_envs`` env copies."""
    vec = ss.pettingzoo_env_to_vec_env_v1(make_parallel_env(args))
    return ss.concat_vec_envs_v1(vec, args.num_vec_envs, num_cpus=args.num_cpus, base_class="stable_baselines3")


def evaluate(model: PPO, args: Args) -> dict:
    """Deterministic actions for ``eval_steps`` env steps on a fresh env (seeded), slot by slot."""
    env = make_parallel_env(args)
    obs, infos = env.reset(seed=args.seed + 10_000)
    rewards, active_steps, episodes = 0.0, 0, 0
    for _ in range(args.eval_steps):
        batch = np.stack([obs[a] for a in env.agents])
        actions, _ = model.predict(batch, deterministic=True)
        obs, reward, terms, truncs, infos = env.step(dict(zip(env.agents, actions, strict=True)))
        rewards += sum(reward.values())
        # slots whose CBV drove in this step: still active and not new, or just left
        active_steps += sum(1 for i in infos.values() if (i["active"] and not i["new_cbv"]) or "released" in i)
        if not env.agents:
            episodes += 1
            obs, infos = env.reset()
    env.close()
    return {"reward_per_cbv_step": rewards / max(active_steps, 1), "cbv_steps": active_steps,
            "episodes": episodes}


def main(args: Args) -> dict:
    output_dir = Path(args.output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    vec = make_vec_env(args)
    # SuperSuit's Stable-Baselines3 wrapper has no seed(), which PPO(seed=...) calls: seed torch and
    # numpy here, and the env copies (seed, seed + 1, ...) through the wrapped vector env; PPO's first
    # reset() then continues their seeded sequences of scenarios.
    torch.set_num_threads(args.threads)
    set_random_seed(args.seed)
    vec.venv.reset(seed=args.seed)
    model = PPO("MlpPolicy", vec, n_steps=args.n_steps, batch_size=args.batch_size, device="cpu",
                policy_kwargs={"net_arch": [64, 64]}, verbose=args.verbose)
    start = time.time()
    model.learn(total_timesteps=args.total_timesteps)
    seconds = time.time() - start
    vec.close()
    model_path = output_dir / "ppo_slots.zip"
    with atomic_path(model_path) as temporary:
        model.save(temporary)
    slot_steps_per_s = model.num_timesteps / seconds
    env_steps_per_s = slot_steps_per_s / (args.max_cbvs * args.num_vec_envs)
    print(f"trained {model.num_timesteps} slot steps in {seconds:.1f} s ({slot_steps_per_s:.1f} slot steps/s, "
          f"{env_steps_per_s:.1f} env steps/s); saved {model_path}")
    evaluation = evaluate(model, args)
    print(f"evaluation: {evaluation['cbv_steps']} CBV steps, mean reward per CBV step "
          f"{evaluation['reward_per_cbv_step']:.3f}, {evaluation['episodes']} scenarios ended")
    return {"model_path": str(model_path), "num_timesteps": int(model.num_timesteps), "seconds": seconds,
            "slot_steps_per_s": slot_steps_per_s, "env_steps_per_s": env_steps_per_s, **evaluation}


if __name__ == "__main__":
    main(parse_args())
