"""TorchRL: GymEnv on the registered ids and PettingZooWrapper on the slots (examples/torchrl_rollout.py)."""

from __future__ import annotations

import pytest
from example_loader import load_example

pytest.importorskip("torchrl")

from torchrl.envs import GymEnv  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402


def test_gym_env_builds_with_the_default_options():
    # TorchRL passes frameskip first and retries without it on a TypeError about that keyword.
    env = GymEnv("RIFT-Intersection-v0")
    check_env_specs(env, seed=0)
    assert set(env.observation_spec.keys()) >= {"agent_history", "reference_lines"}
    env.close()


def test_torchrl_example_checks_specs_and_rolls_out_both_views():
    example = load_example("torchrl_rollout")
    result = example.main(example.Args(steps=40, max_cbvs=2))
    gym_out, pz_out = result["gym"], result["pettingzoo"]
    assert gym_out["steps"] == 40 and pz_out["steps"] == 40
    data = pz_out["data"]
    assert data["next", "cbv", "reward"].shape == (40, 2, 1)
    assert data["next", "cbv", "info", "vehicle_id"].shape == (40, 2)
    assert 0.0 < pz_out["active_fraction"] <= 1.0
