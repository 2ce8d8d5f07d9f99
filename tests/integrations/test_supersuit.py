"""SuperSuit vector envs over the slots, and the SB3 PPO recipe (examples/supersuit_sb3.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from example_loader import load_example

ss = pytest.importorskip("supersuit")
pytest.importorskip("stable_baselines3")

import rift_env  # noqa: E402


def test_slots_make_a_markov_vector_env_that_resets_at_the_scenario_end():
    env = rift_env.parallel_env(agent_ids="slots", observation_layout="box", action_type="continuous",
                                max_cbvs=3, max_cycles=6)
    vec = ss.pettingzoo_env_to_vec_env_v1(env)
    assert vec.num_envs == 3
    obs, infos = vec.reset(seed=0)
    assert obs.shape == (3, *env.observation_space("cbv_0").shape) and len(infos) == 3
    for step in range(1, 14):
        obs, rewards, terms, truncs, infos = vec.step(np.zeros((3, 2), np.float32))
        assert obs.shape[0] == 3 and np.all(np.isfinite(rewards)) and not terms.any()
        # the scenario ends after max_cycles steps: every slot truncated, then the vector env resets
        assert truncs.all() == (step % 6 == 0) and truncs.any() == (step % 6 == 0)
        if step % 6 == 0:
            assert all("terminal_observation" in i for i in infos)
            assert all(i["scenario_end_reason"] == "max_cycles" for i in infos)
    assert env.agents == env.possible_agents


def test_supersuit_sb3_example_trains_saves_and_evaluates(tmp_path):
    example = load_example("supersuit_sb3")
    args = example.Args(total_timesteps=256, n_steps=64, batch_size=64, eval_steps=40,
                        output_dir=str(tmp_path / "out"), verbose=0)
    result = example.main(args)
    assert result["num_timesteps"] >= 256
    assert Path(result["model_path"]).is_file()
    assert result["cbv_steps"] > 0 and np.isfinite(result["reward_per_cbv_step"])
    assert result["env_steps_per_s"] > 0

    from stable_baselines3 import PPO

    model = PPO.load(result["model_path"], device="cpu")
    assert model.observation_space.shape == example.make_parallel_env(args).observation_space("cbv_0").shape
