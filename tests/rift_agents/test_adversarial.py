"""The adversarial CBV baselines: rewards by hand, the feasibility value, the AV context, tiny runs."""

import dataclasses
import math

import numpy as np
import pytest
import torch

from rift_agents import PlannerConfig, PlutoPolicy
from rift_agents.adversarial import (
    AdversarialConfig,
    FeasibilityConfig,
    adversarial_reward,
    constraint,
    feasibility_advantages,
    feasibility_shaping,
    fit_feasibility,
    frea_advantages,
    load_feasibility,
    reachability_targets,
    save_feasibility,
    standardize,
)
from rift_agents.collection import CollectConfig, collect, load_transitions, save_transitions
from rift_agents.evaluation import EVAL_SEED_OFFSET
from rift_agents.finetune import (
    FEASIBILITY_FILE,
    FinetuneConfig,
    feasibility_seeds,
    finetune,
    training_seeds,
)
from rift_agents.methods import ADVERSARIAL, METHODS, MethodConfig, get_method
from rift_agents.planner import ValueHead
from rift_agents.run_state import CorruptFileError, load_run_state
from rift_agents.targets import successor_index
from rift_agents.update import TrainConfig, trainable_parameters, update
from rift_env.av_context import FEATURE_SIZE, RADIUS

SMALL = PlannerConfig(dim=32, heads=2, encoder_layers=1, decoder_layers=1, max_agents=9, max_polylines=16,
                      fourier_frequencies=8)
TINY_TRAIN = TrainConfig(epochs=2, batch_size=16, warmup_epochs=1, lr=1e-3)


# --- the rewards and advantages, by hand -----------------------------------------------------------------
def test_adversarial_reward_by_hand():
    nan = float("nan")
    reward = adversarial_reward(distance=np.array([10.0, 10.0, 5.0, nan, 8.0]),
                                next_distance=np.array([9.5, 12.0, 4.0, 3.0, np.inf]),
                                av_collision=np.array([False, False, True, False, False]),
                                collision=np.array([False, False, True, True, False]),
                                offroad=np.array([False, False, False, True, True]), config=AdversarialConfig())
    # closing 0.5 m; moving away 2 m, clipped to 1; closing 1 m and hitting the AV (+15); no distance before,
    # hitting another vehicle (-15) off-road (-1); gone after the step, off-road
    np.testing.assert_allclose(reward, [0.5, -1.0, 16.0, -16.0, -1.0])
    weighted = AdversarialConfig(approach_weight=2.0, approach_clip=3.0, av_collision_reward=5.0,
                                 other_collision_penalty=1.0, offroad_penalty=0.0)
    np.testing.assert_allclose(adversarial_reward(np.array([10.0, 10.0]), np.array([9.5, 12.0]), np.array([True, False]),
                                                  np.array([True, True]), np.array([True, False]), weighted),
                               [2 * 0.5 + 5.0, 2 * -2.0 - 1.0])


def test_constraint_targets_and_shaping_by_hand():
    cfg = FeasibilityConfig(threshold=0.5, violation_value=2.0, safe_value=-1.0)
    np.testing.assert_array_equal(constraint(np.array([0.0, 0.5, 0.51, float("nan")]), cfg), [2.0, 2.0, -1.0, -1.0])
    targets = reachability_targets(h=np.array([-1.0, 2.0, -1.0, -1.0]), next_value=np.array([-1.0, 0.0, 2.0, 5.0]),
                                   done=np.array([False, False, False, True]), gamma=0.9)
    # (0.1)(-1) + 0.9 max(-1, -1); 0.2 + 0.9 max(2, 0); -0.1 + 0.9 max(-1, 2); done: h alone
    np.testing.assert_allclose(targets, [-1.0, 2.0, 1.7, -1.0])
    shaping = feasibility_shaping(np.array([-1.0, 0.0, 1.0, 3.0]), AdversarialConfig(mode="shaped", feasibility=cfg))
    np.testing.assert_allclose(shaping, [0.0, 0.0, -0.5, -1.0])


def test_feasibility_advantages_and_freas_choice_by_hand():
    track = np.array([0, 0, 1, 0])
    value = np.array([0.5, -0.2, 1.0, -1.0])
    next_value = np.array([-0.2, -1.0, 0.5, -1.0])
    h = np.array([-1.0, -1.0, 2.0, -1.0])
    adv = feasibility_advantages(value, next_value, h, successor_index(track), gamma=0.5, lam=1.0)
    # deltas V - max(h, V'): 0.7, 0.8, 1 - 2 = -1, 0; GAE along life 0 (rows 0, 1, 3): 0.7 + 0.5 * 0.8, 0.8 + 0
    np.testing.assert_allclose(adv, [1.1, 0.8, -1.0, 0.0])
    chosen = frea_advantages(np.array([1.0, 2.0, 3.0, 4.0]), np.array([10.0, 20.0, 30.0, 40.0]),
                             value=np.array([-1.0, -1.0, 0.5, 0.0]), next_value=np.array([-1.0, 0.1, -1.0, 0.0]))
    # feasible now and after: the adversarial advantage; leaving the region or infeasible: the feasibility one
    np.testing.assert_array_equal(chosen, [1.0, 20.0, 30.0, 4.0])
    np.testing.assert_allclose(standardize(np.array([1.0, 3.0])), [-1.0, 1.0], atol=1e-6)
    assert standardize(np.array([5.0])).tolist() == [0.0]


# --- the feasibility value ---------------------------------------------------------------------------------
def _chain_problem(length: int = 30, repeats: int = 8):
    """A chain ``s_k -> s_{k-1}`` whose ``s_0`` violates the constraint and ends the life, and safe states
    that loop onto themselves. Feature: ``(k / length, in chain)``."""
    k = np.arange(length + 1)
    chain = np.stack([k / length, np.ones_like(k)], axis=1)
    chain_next = np.stack([np.maximum(k - 1, 0) / length, np.ones_like(k)], axis=1)
    safe = np.stack([k / length, np.zeros_like(k)], axis=1)
    features = np.concatenate([chain, safe])
    next_features = np.concatenate([chain_next, safe])
    gap = np.where(np.concatenate([k == 0, np.zeros_like(k, dtype=bool)]), 0.0, 10.0)
    done = np.concatenate([k == 0, np.zeros_like(k, dtype=bool)])

    def rep(a):
        return torch.as_tensor(np.tile(a, (repeats,) + (1,) * (a.ndim - 1)))

    return k, rep(features).float(), rep(next_features).float(), rep(gap).float(), rep(done)


def test_the_feasibility_value_learns_the_reachability_value_of_a_chain():
    cfg = FeasibilityConfig(gamma=0.95, violation_value=2.0, safe_value=-1.0, hidden=(32, 32), sweeps=45,
                            epochs_per_sweep=8, batch_size=64, lr=3e-3)
    k, x, x1, gap, done = _chain_problem()
    model, stats = fit_feasibility(x, x1, gap, done, cfg, torch.Generator().manual_seed(0))
    n = len(k)
    values = model.values(x[:2 * n])
    expected = -1.0 + 0.95 ** k * 3.0  # a violation k steps ahead: safe + gamma^k (M - safe)
    np.testing.assert_allclose(values[:n], expected, atol=0.2)
    np.testing.assert_allclose(values[n:], -1.0, atol=0.1)  # safe forever
    # the infeasible part of the chain: k < ln 3 / ln(1 / 0.95) = 21.4 (away from the boundary)
    assert np.all(values[:n][k <= 17] > 0) and np.all(values[:n][k >= 26] < 0)
    assert stats["violation_share"] == pytest.approx(1 / (2 * n))
    assert math.isfinite(stats["feasibility_loss"])


def test_the_feasibility_value_round_trips_and_damage_is_detected(tmp_path):
    k, x, x1, gap, done = _chain_problem(length=5, repeats=2)
    model, stats = fit_feasibility(x, x1, gap, done, FeasibilityConfig(sweeps=2, epochs_per_sweep=1, hidden=(8,)))
    save_feasibility(tmp_path / "v.pt", model, stats)
    loaded, loaded_stats = load_feasibility(tmp_path / "v.pt")
    np.testing.assert_array_equal(loaded.values(x), model.values(x))
    assert loaded.config == model.config and loaded_stats == pytest.approx(stats)
    stored = torch.load(tmp_path / "v.pt", weights_only=True)
    name = sorted(stored["tensors"])[0]
    stored["tensors"][name] = stored["tensors"][name] + 1.0  # a modified weight fails the checksum
    torch.save(stored, tmp_path / "v.pt")
    with pytest.raises(CorruptFileError, match="checksum"):
        load_feasibility(tmp_path / "v.pt")
    (tmp_path / "v.pt").write_bytes(b"not a tensor file")
    with pytest.raises(CorruptFileError):
        load_feasibility(tmp_path / "v.pt")


def test_the_feasibility_fit_rejects_data_without_an_av_context():
    with pytest.raises(ValueError, match="AV context"):
        fit_feasibility(torch.zeros(4, 0), torch.zeros(4, 0), torch.zeros(4), torch.zeros(4, dtype=torch.bool))
    with pytest.raises(ValueError, match="same rows"):
        fit_feasibility(torch.zeros(4, 3), torch.zeros(4, 3), torch.zeros(3), torch.zeros(4, dtype=torch.bool))


def test_the_feasibility_seeds_are_their_own():
    seeds = set(feasibility_seeds(0)) | set(feasibility_seeds(9))
    training = {s for seed in range(10) for r in (0, 99) for s in training_seeds(seed, r)}
    assert min(seeds) > EVAL_SEED_OFFSET + 100_000 and not seeds & training
    assert not set(feasibility_seeds(0)) & set(feasibility_seeds(1))
    with pytest.raises(ValueError):
        feasibility_seeds(10)


# --- configuration ------------------------------------------------------------------------------------------
def test_the_methods_are_registered_and_bad_configs_are_named():
    assert set(ADVERSARIAL) <= set(METHODS)
    assert [get_method(m).adversarial.mode for m in ADVERSARIAL] == ["pure", "shaped", "frea"]
    assert [get_method(m).uses_feasibility for m in ADVERSARIAL] == [False, True, True]
    assert all(get_method(m).objective == "ppo" and get_method(m).exploration == "sample" for m in ADVERSARIAL)
    assert not get_method("frea").normalizes_advantages and get_method("ppo-adv").normalizes_advantages
    with pytest.raises(ValueError, match="objective 'ppo'"):
        MethodConfig(objective="rift", adversarial=AdversarialConfig())
    with pytest.raises(ValueError, match="AdversarialConfig"):
        MethodConfig(objective="ppo", exploration="sample", adversarial="frea")
    with pytest.raises(ValueError, match="mode"):
        AdversarialConfig(mode="reckless")
    with pytest.raises(ValueError, match="approach_clip"):
        AdversarialConfig(approach_clip=0.0)
    with pytest.raises(ValueError, match="av_collision_reward"):
        AdversarialConfig(av_collision_reward=float("nan"))
    with pytest.raises(ValueError, match="gamma"):
        FeasibilityConfig(gamma=1.0)
    with pytest.raises(ValueError, match="safe_value"):
        FeasibilityConfig(safe_value=0.5)
    with pytest.raises(ValueError, match="hidden"):
        FeasibilityConfig(hidden=())
    with pytest.raises(ValueError, match="sweeps"):
        FeasibilityConfig(sweeps=0)
    with pytest.raises(ValueError, match="steps"):
        FeasibilityConfig(steps=-1)


# --- the AV context of a collection ------------------------------------------------------------------------
@pytest.fixture(scope="module")
def collected():
    torch.manual_seed(0)
    policy = PlutoPolicy(SMALL)
    data, _ = collect(policy, 64, seeds=[3, 4, 5, 6], config=CollectConfig(record_av_context=True))
    return policy, data


def test_a_collection_records_the_av_context(collected, tmp_path):
    _, data = collected
    n = len(data)
    assert data.has_av_context and data.av_features.shape == (n, FEATURE_SIZE) == data.av_next_features.shape
    assert torch.all(torch.isfinite(data.av_features)) and torch.all(torch.isfinite(data.av_distance))
    assert torch.all((data.av_gap >= 0) & (data.av_gap <= RADIUS))
    assert not torch.any(data.av_collision & ~data.collision)  # hitting the AV is a collision
    # within a life the state after a step is the state before the next one
    successor = torch.as_tensor(successor_index(data.track.numpy()))
    linked = successor >= 0
    torch.testing.assert_close(data.av_next_distance[linked], data.av_distance[successor[linked]])
    torch.testing.assert_close(data.av_next_features[linked], data.av_features[successor[linked]])
    # the first slot is the CBV of the row: present, at its centre distance from the AV
    assert torch.all(data.av_features[:, 3] == 1.0)
    torch.testing.assert_close(torch.hypot(data.av_features[:, 4], data.av_features[:, 5]) * RADIUS, data.av_distance,
                               atol=1e-3, rtol=1e-4)
    save_transitions(tmp_path / "t.pt", data)
    loaded = load_transitions(tmp_path / "t.pt")
    for name in ("av_features", "av_next_features", "av_distance", "av_next_distance", "av_collision", "av_gap",
                 "av_next_gap"):
        assert torch.equal(getattr(loaded, name), getattr(data, name)), name


def test_only_a_collection_that_asks_records_the_av_context(collected):
    policy, data = collected
    plain, _ = collect(policy, 8, seeds=[3, 4, 5, 6])
    assert not plain.has_av_context and torch.all(torch.isinf(plain.av_distance))
    # the same steps as the recording collection: the recording changes nothing else
    assert torch.equal(plain.env_reward, data.env_reward[:len(plain)])
    assert torch.equal(plain.returns, data.returns[:len(plain)])


def test_transitions_without_an_av_context_are_refused(collected):
    policy, data = collected
    bare = dataclasses.replace(data, av_features=None, av_next_features=None, av_distance=None,
                               av_next_distance=None, av_collision=None, av_gap=None, av_next_gap=None)
    assert not bare.has_av_context and bare.av_features.shape == (len(data), 0)
    method = get_method("ppo-adv")
    value_head = ValueHead(SMALL.dim, (16,))
    optimizer = torch.optim.AdamW(trainable_parameters(policy, method, value_head), lr=1e-3)
    with pytest.raises(ValueError, match="AV context"):
        update(policy, bare, optimizer, TINY_TRAIN, method, 0, torch.Generator().manual_seed(0), value_head)


@pytest.mark.parametrize("name", ADVERSARIAL)
def test_an_update_moves_the_scoring_head_and_logs_the_adversarial_terms(collected, name):
    policy0, data = collected
    policy = PlutoPolicy(SMALL)
    policy.load_state_dict(policy0.state_dict())
    method = get_method(name)
    value_head = ValueHead(SMALL.dim, (16,))
    optimizer = torch.optim.AdamW(trainable_parameters(policy, method, value_head), lr=1e-3)
    before = {k: v.clone() for k, v in policy.scorer.state_dict().items()}
    log = update(policy, data, optimizer, TINY_TRAIN, method, 0, torch.Generator().manual_seed(0), value_head)
    assert all(math.isfinite(v) for v in log.values()), log
    assert any(not torch.equal(v, policy.scorer.state_dict()[k]) for k, v in before.items())
    assert "adversarial_reward" in log and "av_collision_rate" in log
    assert ("feasibility_loss" in log) == method.uses_feasibility  # fitted on the round when none is given
    assert ("infeasible_share" in log) == method.uses_feasibility
    assert ("feasibility_shaping" in log) == (name == "fppo-rs")


# --- tiny fine-tuning runs ------------------------------------------------------------------------------------
@pytest.fixture
def small_feasibility_data(monkeypatch):
    """The registered methods with an offline feasibility dataset of 16 CBV steps (4096 by default)."""
    for name in ADVERSARIAL:
        method = METHODS[name]
        feasibility = dataclasses.replace(method.adversarial.feasibility, steps=16)
        monkeypatch.setitem(METHODS, name, dataclasses.replace(
            method, adversarial=dataclasses.replace(method.adversarial, feasibility=feasibility)))


@pytest.mark.parametrize("name", [pytest.param(n, marks=() if n == "frea" else pytest.mark.slow) for n in ADVERSARIAL])
def test_a_tiny_adversarial_finetuning_run(tmp_path, name, small_feasibility_data):
    torch.manual_seed(0)
    PlutoPolicy(SMALL).save(tmp_path / "start.pt")
    cfg = FinetuneConfig(method=name, rounds=1, steps_per_round=32, eval_episodes=0, train=TINY_TRAIN,
                         collect=CollectConfig(concurrent_scenarios=2),
                         checkpoint=str(tmp_path / "start.pt"), logdir=None, progress=False,
                         output_dir=str(tmp_path / "run"))
    results = finetune(cfg)
    record = results["rounds"][0]
    assert record["cbv_steps"] == 32 and math.isfinite(record["loss"]) and "adversarial_reward" in record
    assert results["method_config"]["adversarial"]["mode"] == get_method(name).adversarial.mode
    assert (tmp_path / "run" / f"{name}.pt").exists()
    assert (tmp_path / "run" / FEASIBILITY_FILE).exists() == get_method(name).uses_feasibility
    if get_method(name).uses_feasibility:
        assert "fit_feasibility_loss" in record and record["fit_feasibility_rows"] == 32 + 16
        load_feasibility(tmp_path / "run" / FEASIBILITY_FILE)


@pytest.mark.slow  # two tiny runs and a resume (about 35 s); the resume logic is shared with every method
def test_a_resumed_frea_run_reuses_its_feasibility_value(tmp_path, small_feasibility_data):
    torch.manual_seed(0)
    PlutoPolicy(SMALL).save(tmp_path / "start.pt")
    base = FinetuneConfig(method="frea", rounds=2, steps_per_round=24, eval_episodes=0, train=TINY_TRAIN,
                          collect=CollectConfig(concurrent_scenarios=2),
                          checkpoint=str(tmp_path / "start.pt"), logdir=None, progress=False)
    full = finetune(dataclasses.replace(base, output_dir=str(tmp_path / "full")))
    finetune(dataclasses.replace(base, rounds=1, output_dir=str(tmp_path / "cut")))
    resumed = finetune(dataclasses.replace(base, output_dir=str(tmp_path / "cut"), resume=True))
    a, b = load_run_state(tmp_path / "full" / "state.pt"), load_run_state(tmp_path / "cut" / "state.pt")
    for key in a.policy:
        assert torch.equal(a.policy[key], b.policy[key]), key
    assert [r["loss"] for r in full["rounds"]] == [r["loss"] for r in resumed["rounds"]]
    assert "fit_feasibility_loss" not in full["rounds"][1]  # fitted once, in the first round
    (tmp_path / "cut" / FEASIBILITY_FILE).unlink()
    with pytest.raises(ValueError, match="feasibility value"):
        finetune(dataclasses.replace(base, rounds=3, output_dir=str(tmp_path / "cut"), resume=True))
