"""The PPO AV's agent-set encoder (rift_agents.av_encoders)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from gymnasium import spaces

from rift_agents.av_encoders import AgentSetEncoder, policy_kwargs

A, T = 5, 2


def _space() -> spaces.Dict:
    return spaces.Dict({"agent_history": spaces.Box(-1e3, 1e3, (A * T * 8,)),
                        "agent_history_mask": spaces.Box(0, 1, (A * T,)), "agent_mask": spaces.Box(0, 1, (A,)),
                        "current_state": spaces.Box(-1e3, 1e3, (5,)), "reference_lines": spaces.Box(-1e3, 1e3, (2 * 10 * 4,))})


def _batch(space: spaces.Dict, seed: int) -> dict[str, torch.Tensor]:
    rng = np.random.default_rng(seed)
    return {k: torch.as_tensor(rng.normal(size=(3, *s.shape)), dtype=torch.float32) for k, s in space.spaces.items()}


def test_the_features_do_not_depend_on_the_neighbours_order_but_on_the_av_row():
    torch.manual_seed(0)
    space = _space()
    encoder = AgentSetEncoder(space, max_agents=A, hidden=16)
    obs = _batch(space, 1)
    features = encoder(obs)
    assert features.shape == (3, 32)
    order = [0, 3, 1, 4, 2]  # the AV's row stays first, the neighbours are shuffled

    def permuted(key: str, per_agent: int) -> torch.Tensor:
        return obs[key].reshape(3, A, per_agent)[:, order].reshape(3, -1)

    shuffled = {**obs, "agent_history": permuted("agent_history", T * 8),
                "agent_history_mask": permuted("agent_history_mask", T), "agent_mask": permuted("agent_mask", 1)}
    assert torch.allclose(encoder(shuffled), features, atol=1e-6)
    swapped = {**obs, "agent_history": obs["agent_history"].reshape(3, A, -1)[:, [1, 0, 2, 3, 4]].reshape(3, -1)}
    assert not torch.allclose(encoder(swapped), features)  # the AV's row is not one of the set
    with torch.no_grad():  # one neighbour alone changes the pooled half only through its row code
        single = encoder.rows(torch.cat([obs["agent_history"].reshape(3, A, -1)[:, 1:],
                                         obs["agent_history_mask"].reshape(3, A, -1)[:, 1:],
                                         obs["agent_mask"].reshape(3, A, -1)[:, 1:],
                                         features[:, None, :16].expand(-1, A - 1, -1)], dim=-1))
    assert torch.allclose(features[:, 16:], single.max(dim=1).values, atol=1e-6)


def test_bad_spaces_and_names_are_refused():
    space = _space()
    with pytest.raises(ValueError, match="agent_mask"):
        AgentSetEncoder(spaces.Dict({"agent_history": space["agent_history"]}), max_agents=A)
    with pytest.raises(ValueError, match="multiple of max_agents"):
        AgentSetEncoder(space, max_agents=3)
    with pytest.raises(ValueError, match="unknown encoder"):
        policy_kwargs("transformer", [64], {"max_agents": A})
    assert policy_kwargs("mlp", (64, 64), {}) == {"net_arch": [64, 64]}
    assert policy_kwargs("agent_set", [8], {"max_agents": A})["features_extractor_kwargs"] == {"max_agents": A}
