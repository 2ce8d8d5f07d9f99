"""RLlib: the MultiAgentEnv adapter's rules and two PPO iterations on the new API stack
(examples/rllib_ppo.py)."""

from __future__ import annotations

import numpy as np
import pytest
from example_loader import load_example

pytest.importorskip("ray.rllib")

from ray.rllib.env.multi_agent_episode import MultiAgentEpisode  # noqa: E402

import rift_env  # noqa: E402
from rift_env.integrations.rllib import RiftMultiAgentEnv  # noqa: E402


def _run_episodes(env, policy, count: int, seed: int) -> tuple[int, int]:
    """Run ``count`` RLlib episodes through ``MultiAgentEpisode`` (which raises on invalid data);
    return how many ended with the scenario and how many continued it."""
    continued = ended = 0
    obs, infos = env.reset(seed=seed)
    for _ in range(count):
        episode = MultiAgentEpisode(observation_space=env.observation_spaces, action_space=env.action_spaces)
        episode.add_env_reset(observations=obs, infos=infos)
        while True:
            actions = {a: policy(a, obs[a]) for a in episode.get_agents_to_act()}
            assert set(actions) == set(env.env.agents)
            obs, rewards, terms, truncs, infos = env.step(actions)
            assert set(rewards) == set(actions)
            episode.add_env_step(obs, actions, rewards, infos, terminateds=terms, truncateds=truncs)
            if terms["__all__"] or truncs["__all__"]:
                break
        assert episode.is_done and terms["__all__"] != truncs["__all__"]
        if env.env.agents:  # all CBVs left while the scenario runs on: the next reset continues it
            continued += 1
            assert all(i["scenario_continues"] for i in infos.values())
            before = env.env.sim.world.step_count
            obs, infos = env.reset()
            assert env.env.sim.world.step_count == before and set(obs) == set(env.env.agents)
            assert all(i["continues_scenario"] for i in infos.values())
        else:
            ended += 1
            assert env.env.sim.world.scenario_over
            obs, infos = env.reset()
    return ended, continued


def test_adapter_episodes_are_valid_rllib_episodes():
    env = RiftMultiAgentEnv({"action_type": "continuous", "max_cbvs": 3, "num_vehicles": 16})
    assert env.env.config.observation.observation_layout == "box"
    ended, continued = _run_episodes(env, lambda agent, obs: env.get_action_space(agent).sample(), 2, seed=5)
    assert ended + continued == 2
    with pytest.raises(ValueError, match="agent_ids"):
        RiftMultiAgentEnv({"agent_ids": "slots"})


def test_adapter_continues_a_scenario_whose_cbvs_all_left():
    # Town: one CBV at a time, and new ones selected after the first left (seed 1)
    follower = rift_env.ReferenceLineFollower(action_type="continuous")
    env = RiftMultiAgentEnv({"scenario": "town", "action_type": "continuous", "max_cbvs": 1,
                             "observation_layout": "nested"})
    ended, continued = _run_episodes(env, lambda agent, obs: follower(obs), 3, seed=1)
    assert continued >= 1 and ended >= 1


def test_rllib_example_trains_two_iterations():
    example = load_example("rllib_ppo")
    result = example.main(example.Args(iterations=2, train_batch_size=200, minibatch_size=50))
    history = result["history"]
    assert [row["iteration"] for row in history] == [1, 2]
    assert all(row["env_steps"] >= 200 for row in history)
    assert result["module_parameters"] > 0
    assert any(np.isfinite(row["episode_return_mean"]) for row in history)
