"""The methods as the paper defines them: sampled exploration with behaviour log-probabilities for the
executed-candidate baselines, the value bootstrap of truncated lives, the learning-rate floor, the
clip statistics of a round and the rule-based teacher of SFT, RTR and RS."""

import dataclasses
import math

import numpy as np
import pytest
import torch

from rift_agents import PlannerConfig, PlutoPolicy
from rift_agents.collection import CollectConfig, collect, load_transitions, save_transitions
from rift_agents.collection.runners import sample_index
from rift_agents.methods import ADVERSARIAL, METHODS, SAMPLED_OBJECTIVES, MethodConfig, get_method
from rift_agents.planner import ValueHead
from rift_agents.planner.value import mean_candidate_state
from rift_agents.targets import gae, successor_index
from rift_agents.targets.round_targets import prepare_targets
from rift_agents.update import TrainConfig, schedule, trainable_parameters, update

SMALL = PlannerConfig(dim=32, heads=2, encoder_layers=1, decoder_layers=1, max_agents=9, max_polylines=16,
                      fourier_frequencies=8)
SAMPLE = CollectConfig(exploration="sample", exploration_seed=5)


@pytest.fixture(scope="module")
def policy():
    torch.manual_seed(0)
    return PlutoPolicy(SMALL)


@pytest.fixture(scope="module")
def sampled(policy):
    return collect(policy, 60, [3, 4, 5, 6], SAMPLE)[0]


# --- which method explores how -------------------------------------------------------------------------


def test_each_method_names_its_exploration():
    assert {name for name, m in METHODS.items() if m.exploration == "sample"} == {"ppo", "reinforce", "rtr", "rs",
                                                                                *ADVERSARIAL}
    for name in ("rift", "grpo", "sft", "grpo-old-weighting", "rift-ppo-clip"):
        assert get_method(name).exploration == "greedy"
    for objective in SAMPLED_OBJECTIVES:
        with pytest.raises(ValueError, match="exploration='sample'"):
            MethodConfig(objective=objective)
    with pytest.raises(ValueError, match="exploration"):
        MethodConfig(exploration="epsilon")
    with pytest.raises(ValueError, match="exploration"):
        CollectConfig(exploration="softmax")


def test_grpo_is_equal_weighted_and_the_old_weighting_is_a_named_variant():
    grpo, old = get_method("grpo"), get_method("grpo-old-weighting")
    assert grpo.weighting == "equal" and old.weighting == "old"
    assert dataclasses.replace(grpo, weighting="old") == old
    assert grpo.dual_clip is None and grpo.kl_beta == 0.2  # differs from RIFT in the dual clip and the KL


# --- sampling -----------------------------------------------------------------------------------------


def test_sample_index_is_the_inverse_cdf_and_never_picks_an_impossible_candidate():
    p = np.array([0.25, 0.0, 0.5, 0.25, 0.0])
    assert [sample_index(p, u) for u in (0.0, 0.2499, 0.25, 0.7499, 0.75, 0.999999)] == [0, 0, 2, 2, 3, 3]
    assert sample_index(p, np.nextafter(1.0, 0.0)) == 3  # not the trailing 0-probability candidate
    assert sample_index(np.array([0.0, 2.0, 2.0]), 0.5) == 2  # unnormalised: 0.5 * 4 = 2 -> past the first 2
    with pytest.raises(ValueError, match="probabilities"):
        sample_index(np.array([0.0, 0.0]), 0.5)
    rng = np.random.default_rng(0)
    draws = np.array([sample_index(p, rng.random()) for _ in range(4000)])
    np.testing.assert_allclose(np.bincount(draws, minlength=5) / 4000, p, atol=0.03)


def test_sampled_collection_uses_the_behaviour_log_probabilities(sampled):
    logp_old = torch.log_softmax(sampled.old_logits, dim=1)
    torch.testing.assert_close(sampled.behaviour_logp, logp_old.gather(1, sampled.executed[:, None]).squeeze(1))
    assert bool(sampled.candidate_mask.gather(1, sampled.executed[:, None]).all())  # only valid candidates
    assert bool((sampled.executed != sampled.old_logits.argmax(dim=1)).any())  # not the greedy choice
    # the greedy collection executes the argmax with probability 1
    greedy, _ = collect(PlutoPolicy(SMALL), 12, [3, 4])
    torch.testing.assert_close(greedy.executed, greedy.old_logits.argmax(dim=1))
    assert torch.all(greedy.behaviour_logp == 0)


def test_sampled_collection_is_deterministic_and_the_same_in_worker_processes(policy, sampled):
    again = collect(policy, 24, [3, 4, 5, 6], SAMPLE)[0]
    torch.testing.assert_close(again.executed, sampled.executed[:24])
    other_seed = collect(policy, 24, [3, 4, 5, 6], dataclasses.replace(SAMPLE, exploration_seed=6))[0]
    assert not torch.equal(other_seed.executed, sampled.executed[:24])
    a, _ = collect(policy, 16, [3, 4], SAMPLE, workers=2)
    b, _ = collect(policy, 16, [3, 4], SAMPLE, workers=2, in_process=True)
    torch.testing.assert_close(a.executed, b.executed)
    torch.testing.assert_close(a.behaviour_logp, b.behaviour_logp)


def test_a_scenario_draws_from_its_own_seeded_generator():
    """The draws of a scenario come from ``default_rng([exploration_seed, scenario seed])`` in sorted agent
    order: they depend neither on the worker count nor on which runner takes the seed."""
    from rift_agents.collection import ScenarioRunner
    from rift_agents.collection.runners import Plan

    runner = ScenarioRunner(SAMPLE.runner_config(False), [4])
    obs = runner.next_scenario()
    expected = np.random.default_rng([5, 4])
    g = 6
    plans = {a: Plan(candidates=np.zeros((g, 80, 2), dtype=np.float32), executed=0, line_of=np.zeros(g, dtype=int),
                     probabilities=np.full(g, 1.0 / g)) for a in obs}
    steps, _ = runner.step(plans)
    want = {a: sample_index(np.full(g, 1.0 / g), expected.random()) for a in sorted(obs)}
    assert {s.agent: s.executed for s in steps} == want


def test_ppo_ratios_use_the_behaviour_log_probability(sampled):
    from rift_agents.objectives import objective
    from rift_agents.targets.round_targets import RoundTargets

    method = get_method("ppo")
    batch = sampled.index(slice(0, 8))
    logits = sampled.old_logits[:8].clone()
    targets = RoundTargets(logp_old=torch.log_softmax(logits, dim=1), action_advantages=torch.ones(8),
                           value_targets=torch.zeros(8))
    _, stats = objective(method, logits, torch.zeros(8), batch, targets)
    assert float(stats["ratio_mean"]) == pytest.approx(1.0) and float(stats["ratio_max"]) == pytest.approx(1.0)
    shifted = dataclasses.replace(batch, behaviour_logp=batch.behaviour_logp - math.log(2.0))  # half as likely
    _, stats = objective(method, logits, torch.zeros(8), shifted, targets)
    assert float(stats["ratio_mean"]) == pytest.approx(2.0)


# --- the value bootstrap of truncated lives ----------------------------------------------------------


def test_lives_cut_by_the_buffer_bootstrap_from_their_next_state(policy, sampled):
    successor = successor_index(sampled.track.numpy())
    last = successor < 0
    assert torch.all(~sampled.bootstrap[~torch.as_tensor(last)])  # only a life's last row
    assert torch.all(~sampled.bootstrap[sampled.terminated])  # a terminal row has no next value
    cut = torch.as_tensor(last) & ~sampled.done
    assert bool(cut.any()) and torch.all(sampled.bootstrap[cut])  # every life the buffer cut
    # a longer collection holds those next states as rows: the stored state is theirs
    longer = collect(policy, 90, [3, 4, 5, 6], SAMPLE)[0]
    torch.testing.assert_close(longer.executed[:60], sampled.executed)
    longer_successor = successor_index(longer.track.numpy())
    mean = mean_candidate_state(longer.hidden, longer.candidate_mask)
    checked = 0
    for i in np.flatnonzero(cut.numpy()):
        j = longer_successor[i]
        if j >= 0:
            torch.testing.assert_close(sampled.bootstrap_state[i], mean[j], atol=1e-5, rtol=1e-5)
            checked += 1
    assert checked > 0


def test_lives_truncated_by_the_scenario_end_bootstrap_from_the_final_observation(policy):
    data, _ = collect(policy, 0, [3], CollectConfig(max_cbvs=2, env_overrides={"episode_duration_s": 5.0}),
                      whole_episodes=True)
    truncated = data.done & ~data.terminated
    assert bool(truncated.any()) and torch.all(data.bootstrap == truncated)
    assert torch.all(data.bootstrap_state[truncated].abs().sum(dim=1) > 0)


def test_ppo_targets_bootstrap_with_the_value_of_the_next_state(sampled):
    torch.manual_seed(2)
    value_head = ValueHead(SMALL.dim, (8,))
    method = get_method("ppo")
    targets = prepare_targets(sampled, method, value_head)
    with torch.no_grad():
        values = value_head(sampled.hidden, sampled.candidate_mask).numpy()
        next_values = np.full(len(sampled), np.nan)
        next_values[sampled.bootstrap.numpy()] = value_head.of_state(sampled.bootstrap_state[sampled.bootstrap]).numpy()
    adv, _ = gae(sampled.env_reward.numpy(), values, successor_index(sampled.track.numpy()),
                 sampled.terminated.numpy(), method.gamma, method.gae_lambda, next_values)
    np.testing.assert_allclose(targets.action_advantages.numpy(), adv, rtol=1e-5, atol=1e-5)
    old, _ = gae(sampled.env_reward.numpy(), values, successor_index(sampled.track.numpy()),
                 sampled.terminated.numpy(), method.gamma, method.gae_lambda)
    assert not np.allclose(adv, old)  # V(s_{t+1}) differs from V(s_t) where lives are cut


def test_transitions_saved_before_the_new_fields_load_as_greedy_without_bootstrap(tmp_path, sampled):
    from rift_agents.run_state import load_tensor_file, save_tensor_file

    save_transitions(tmp_path / "new.pt", sampled)
    meta, tensors = load_tensor_file(tmp_path / "new.pt", "transitions")
    for name in ("behaviour_logp", "bootstrap_state", "bootstrap"):
        tensors.pop(name)
    save_tensor_file(tmp_path / "old.pt", "transitions", meta, tensors)
    old = load_transitions(tmp_path / "old.pt")
    assert torch.all(old.behaviour_logp == 0) and not bool(old.bootstrap.any())
    assert old.bootstrap_state.shape == (len(sampled), SMALL.dim)
    torch.testing.assert_close(load_transitions(tmp_path / "new.pt").bootstrap_state, sampled.bootstrap_state)


# --- learning rate, clip statistics --------------------------------------------------------------------


def test_the_cosine_schedule_ends_at_the_floor_within_each_round():
    cfg = TrainConfig()
    assert schedule(1e-4, 16.0, cfg) == pytest.approx(1e-6, rel=1e-9)  # not 0
    assert schedule(1e-4, 3.0, cfg) == pytest.approx(1e-4)
    midway = schedule(1e-4, 3.0 + 6.5, cfg)  # half-way through the cosine: the mean of base and floor
    assert midway == pytest.approx((1e-4 + 1e-6) / 2)
    assert min(schedule(1e-4, e / 10, cfg) for e in range(0, 161)) >= 1e-6
    assert schedule(1e-6, 16.0, cfg) == pytest.approx(1e-6)  # a round starting at the floor stays there


def test_a_round_reports_its_clip_and_dual_clip_fractions(policy):
    greedy, _ = collect(policy, 48, [3, 4, 5, 6])
    trained = PlutoPolicy(SMALL)
    trained.load_state_dict(policy.state_dict())
    method = get_method("rift")
    optimizer = torch.optim.AdamW(trainable_parameters(trained, method, None), lr=0.05)
    log = update(trained, greedy, optimizer, TrainConfig(epochs=12, batch_size=16, lr=0.05, warmup_epochs=0,
                                                         max_grad_norm=100.0), method, 0, torch.Generator().manual_seed(0))
    for key in ("clip_fraction", "dual_clip_fraction", "clip_fraction_max", "dual_clip_fraction_max"):
        assert 0.0 <= log[key] <= 1.0
    assert log["clip_fraction_max"] >= log["clip_fraction"] > 0 and log["ratio_max"] > 1.2
    # here the dual clip never bound: RIFT without it ("rift-ppo-clip") makes exactly the same update
    assert log["dual_clip_fraction_max"] == 0.0
    plain = PlutoPolicy(SMALL)
    plain.load_state_dict(policy.state_dict())
    ppo_clip = get_method("rift-ppo-clip")
    optimizer = torch.optim.AdamW(trainable_parameters(plain, ppo_clip, None), lr=0.05)
    other = update(plain, greedy, optimizer, TrainConfig(epochs=12, batch_size=16, lr=0.05, warmup_epochs=0,
                                                         max_grad_norm=100.0), ppo_clip, 0, torch.Generator().manual_seed(0))
    assert other["dual_clip_fraction_max"] == 0.0 and other["loss"] == log["loss"]
    assert all(torch.equal(v, plain.state_dict()[k]) for k, v in trained.state_dict().items())


def test_the_dual_clip_fraction_counts_negative_advantages_above_c(sampled):
    from rift_agents.objectives import objective
    from rift_agents.targets.round_targets import RoundTargets

    batch = sampled.index(slice(0, 1))
    g = batch.candidate_mask.shape[1]
    mask = torch.ones(1, g, dtype=torch.bool)
    batch = dataclasses.replace(batch, candidate_mask=mask, advantages=torch.tensor([[-1.0] + [1.0] * (g - 1)]))
    logp_old = torch.log_softmax(torch.zeros(1, g), dim=1)
    logits = torch.zeros(1, g)
    logits[0, 0] = math.log(4.0 * (g - 1) / (g - 4))  # candidate 0: 4x its old probability (1/g -> 4/g)
    _, stats = objective(get_method("rift"), logits, None, batch, RoundTargets(logp_old=logp_old))
    ratio0 = float(torch.softmax(logits, dim=1)[0, 0] * g)
    assert ratio0 == pytest.approx(4.0, rel=1e-5)
    assert float(stats["dual_clip_fraction"]) == pytest.approx(1 / g)  # only candidate 0: A < 0, rho 4 > 3
    # the others: rho = (g - 4) / (g - 1) = 44/47, inside [0.8, 1.2]: only candidate 0 is outside
    assert float(stats["clip_fraction"]) == pytest.approx(1 / g)
