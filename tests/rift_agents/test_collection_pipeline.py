"""Pipelined collection (``CollectConfig.pipeline_groups``): groups of runners take turns, so that the
workers run one group's step while the main process plans the next group's."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from rift_agents import PlutoPolicy
from rift_agents.collection.collector import CollectConfig, collect, runner_group

SEEDS = list(range(20, 28))


@pytest.fixture(scope="module")
def policy() -> PlutoPolicy:
    torch.manual_seed(0)
    return PlutoPolicy.from_pretrained("scenarios")


def _collect(policy, groups: int, workers: int, **kwargs):
    """Every seed's whole 8 s episode (4 at once, forward simulations deferred), metrics recorded."""
    config = CollectConfig(horizon=8, scenarios=("mixed",), concurrent_scenarios=4, pipeline_groups=groups,
                           max_cbvs=2, record_teacher=False, env_overrides={"episode_duration_s": 8.0})
    return collect(policy, 0, SEEDS, config, workers=workers, record_metrics=True, whole_episodes=True, **kwargs)


def _rows(data) -> list[tuple]:
    """Every transition as a comparable tuple, without the track numbering (the order of first appearance)."""
    return sorted((float(data.env_reward[i]), int(data.executed[i]), bool(data.done[i]),
                   data.hidden[i].numpy().tobytes(), data.returns[i].numpy().tobytes(),
                   data.advantages[i].numpy().tobytes(), data.bootstrap_state[i].numpy().tobytes(),
                   bool(data.bootstrap[i])) for i in range(len(data)))


def _assert_same_records(a: list, b: list) -> None:
    """Episode records equal field by field (NaN where the other has NaN: a jerk before two accelerations)."""
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        for f in dataclasses.fields(x):
            u, v = getattr(x, f.name), getattr(y, f.name)
            if isinstance(u, np.ndarray):
                np.testing.assert_array_equal(u, v, err_msg=f.name)
            else:
                assert u == v, f.name


def test_groups_split_the_runners_into_contiguous_blocks():
    assert [runner_group(r, 16, 2) for r in range(16)] == [0] * 8 + [1] * 8
    assert [runner_group(r, 5, 2) for r in range(5)] == [0, 0, 0, 1, 1]
    assert [runner_group(r, 4, 1) for r in range(4)] == [0] * 4
    with pytest.raises(ValueError):
        runner_group(0, 2, 3)


def test_pipeline_groups_are_checked():
    with pytest.raises(ValueError, match="pipeline_groups"):
        CollectConfig(pipeline_groups=0)
    with pytest.raises(ValueError, match="more than the 4 concurrent scenarios"):
        CollectConfig(concurrent_scenarios=4, pipeline_groups=5)
    with pytest.raises(ValueError, match="needs concurrent_scenarios"):
        CollectConfig(concurrent_scenarios=None, pipeline_groups=2)


def test_planned_per_runner_the_groups_give_the_same_transitions_and_episodes(policy):
    """With one planner call per runner (batch_per_runner) the planner's inputs do not depend on which
    runners are planned together, so two groups taking turns must give the transitions of one group
    (in another order) and the same episodes, metric for metric."""
    one, one_stats = _collect(policy, 1, 2, batch_per_runner=True)
    two, two_stats = _collect(policy, 2, 2, batch_per_runner=True)
    assert len(one) == len(two) > 100
    assert _rows(one) == _rows(two)
    assert one_stats["episode_seeds"] == two_stats["episode_seeds"] == SEEDS
    _assert_same_records(one_stats["episode_records"], two_stats["episode_records"])


def test_pipelined_collection_does_not_depend_on_the_workers(policy):
    here, here_stats = _collect(policy, 2, 1)
    spread, spread_stats = _collect(policy, 2, 3)
    for name in ("hidden", "returns", "advantages", "executed", "track", "env_reward", "bootstrap_state"):
        np.testing.assert_array_equal(getattr(here, name).numpy(), getattr(spread, name).numpy(), err_msg=name)
    assert len(here_stats["episode_records"]) == len(SEEDS)
    _assert_same_records(here_stats["episode_records"], spread_stats["episode_records"])
