"""Roll out RIFT in TorchRL: the Gymnasium view through ``GymEnv`` and the PettingZoo view through
``PettingZooWrapper``, each checked with ``check_env_specs``.

* ``GymEnv("RIFT-Intersection-v0", ...)``: one CBV's life per episode; TorchRL's ``frameskip``
  probe is refused with a ``TypeError`` and dropped, as for any env without that option.
* ``PettingZooWrapper`` on ``agent_ids="slots"``: the CBV slots form the group ``"cbv"`` (one row per
  slot); :class:`rift_env.integrations.pettingzoo.NumericInfoWrapper` gives every slot the same float
  infos at reset and at each step, which TorchRL stores in its specs.

Both use ``observation_layout="box"`` and ``continuous`` actions, and are driven by a small MLP
policy (untrained) as a ``TensorDictModule``.

Usage::

    pip install -e ".[torchrl]"
    python examples/torchrl_rollout.py --steps 300
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import torch
import tyro
from tensordict.nn import TensorDictModule
from torchrl.envs import GymEnv, PettingZooWrapper
from torchrl.envs.utils import check_env_specs
from torchrl.modules import MLP

import rift_env
from rift_env.envs.registration import env_ids
from rift_env.integrations.pettingzoo import NumericInfoWrapper

OPTIONS = {"action_type": "continuous", "observation_layout": "box"}


@dataclass(frozen=True)
class Args:
    steps: int = 300
    """env steps of each rollout"""
    scenario: str = "intersection"
    """RIFT scenario (its Gymnasium id is used for GymEnv)"""
    max_cbvs: int = 2
    """CBV slots of the PettingZoo view"""
    seed: int = 0
    """seed of torch and of the envs"""
    threads: int = 1
    """torch threads (one is the fastest for these small networks on a few shared cores)"""


def parse_args(argv: list[str] | None = None) -> Args:
    return tyro.cli(Args, args=argv)


def policy(in_key, out_key, observation_size: int) -> TensorDictModule:
    """An MLP from the box observation to a continuous action in [-1, 1]."""
    net = torch.nn.Sequential(MLP(in_features=observation_size, out_features=2, num_cells=[64]), torch.nn.Tanh())
    return TensorDictModule(net, in_keys=[in_key], out_keys=[out_key])


def gym_env(args: Args) -> GymEnv:
    env_id = env_ids()[args.scenario]
    return GymEnv(env_id, **OPTIONS)


def pettingzoo_env(args: Args) -> PettingZooWrapper:
    env = rift_env.parallel_env(args.scenario, agent_ids="slots", max_cbvs=args.max_cbvs, **OPTIONS)
    return PettingZooWrapper(NumericInfoWrapper(env), seed=args.seed)


def rollout(env, actor, steps: int) -> dict:
    start = time.time()
    with torch.no_grad():
        data = env.rollout(steps, actor, break_when_any_done=False)
    seconds = time.time() - start
    return {"steps": int(data.numel()), "seconds": seconds, "steps_per_s": data.numel() / seconds,
            "episodes_ended": int(data["next", "done"].sum()), "data": data}


def main(args: Args) -> dict:
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    results = {}

    env = gym_env(args)
    check_env_specs(env, seed=args.seed)
    size = env.observation_spec["observation"].shape[-1]
    out = rollout(env, policy("observation", "action", size), args.steps)
    out["reward_sum"] = float(out["data"]["next", "reward"].sum())
    results["gym"] = out
    env.close()
    print(f"GymEnv: {out['steps']} steps in {out['seconds']:.1f} s ({out['steps_per_s']:.1f} steps/s), "
          f"{out['episodes_ended']} CBV lives ended")

    env = pettingzoo_env(args)
    check_env_specs(env, seed=args.seed)
    size = env.observation_spec["cbv", "observation"].shape[-1]
    out = rollout(env, policy(("cbv", "observation"), ("cbv", "action"), size), args.steps)
    data = out["data"]
    out["active_fraction"] = float(data["next", "cbv", "info", "active"].mean())
    out["reward_sum"] = float(data["next", "cbv", "reward"].sum())
    results["pettingzoo"] = out
    env.close()
    print(f"PettingZooWrapper (slots): {out['steps']} steps in {out['seconds']:.1f} s "
          f"({out['steps_per_s']:.1f} steps/s), {out['episodes_ended']} scenarios ended, "
          f"slots active {100 * out['active_fraction']:.0f}% of the time")
    return results


if __name__ == "__main__":
    main(parse_args())
