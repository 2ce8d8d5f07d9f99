"""Collection with forward-simulated candidates, the updates of every method, and resume."""

import dataclasses
import math

import pytest
import torch

from rift_agents import PlannerConfig, PlutoPolicy
from rift_agents.collection import CollectConfig, collect
from rift_agents.finetune import FinetuneConfig, finetune, training_seeds
from rift_agents.methods import METHODS, MethodConfig, get_method
from rift_agents.objectives import rift_loss
from rift_agents.planner import ValueHead
from rift_agents.run_state import load_run_state
from rift_agents.update import TrainConfig, round_lr, schedule, trainable_parameters, update

SMALL = PlannerConfig(dim=32, heads=2, encoder_layers=1, decoder_layers=1, max_agents=9, max_polylines=16,
                      fourier_frequencies=8)


@pytest.fixture(scope="module")
def collected():
    torch.manual_seed(0)
    policy = PlutoPolicy(SMALL)
    # with the AV context, which the adversarial methods among "every method" read
    data, stats = collect(policy, 48, seeds=[3, 4, 5, 6], store_observations=True,
                          config=CollectConfig(record_av_context=True))
    return policy, data, stats


def _state(module):
    return {k: v.clone() for k, v in module.state_dict().items()}


def _changed(before, module):
    return any(not torch.equal(v, module.state_dict()[k]) for k, v in before.items())


def test_a_collection_without_the_teacher_is_the_same_but_refused_by_the_teacher_methods(collected):
    policy, data, _ = collected
    plain, _ = collect(policy, 12, seeds=[3, 4, 5, 6], config=CollectConfig(record_teacher=False))
    assert torch.all(torch.isnan(plain.teacher_speed))
    assert torch.equal(plain.returns, data.returns[:12]) and torch.equal(plain.env_reward, data.env_reward[:12])
    for name in ("sft", "rtr", "rs"):
        method = get_method(name)
        assert method.uses_teacher
        value_head = ValueHead(SMALL.dim, method.value_hidden) if method.uses_value_head else None
        optimizer = torch.optim.AdamW(trainable_parameters(policy, method, value_head), lr=1e-4)
        with pytest.raises(ValueError, match="teacher"):
            update(policy, plain, optimizer, TrainConfig(epochs=1), method, 0, torch.Generator().manual_seed(0),
                   value_head)
    assert not any(get_method(n).uses_teacher for n in ("rift", "ppo", "grpo", "reinforce"))


def test_collect_stores_what_every_method_needs(collected):
    policy, data, stats = collected
    assert len(data) == 48 and stats["cbv_steps"] == 48
    g = SMALL.num_candidates
    assert data.hidden.shape == (48, 4, 12, 32) and data.returns.shape == (48, g)
    assert data.candidate_speed.shape == (48, g) and data.teacher_speed.shape == (48,)
    assert len(data.observations) == 48
    assert torch.all(torch.isfinite(data.returns[data.candidate_mask]))
    assert torch.all(data.advantages[~data.candidate_mask] == 0)
    torch.testing.assert_close(data.executed, data.old_logits.argmax(dim=1))
    assert torch.all(data.teacher_speed >= 0) and torch.all(data.teacher_speed < 30)
    # a life's rows are in time order and only its last row can be done
    for t in data.track.unique():
        done = data.done[data.track == t]
        assert not done[:-1].any()
    # the old logits are what the cached states give now: ratios start at exactly 1
    logp = torch.log_softmax(policy.score(data.hidden, data.candidate_mask), dim=1)
    logp_old = torch.log_softmax(data.old_logits, dim=1)
    assert torch.allclose(logp[data.candidate_mask], logp_old[data.candidate_mask], atol=1e-6)
    # and the stored observations give the cached states again
    with torch.no_grad():
        out = policy(data.observations.index(slice(0, 8)))
    torch.testing.assert_close(out.hidden, data.hidden[:8], atol=1e-5, rtol=1e-5)


def assert_same_transitions(a, b):
    for field in dataclasses.fields(a):
        if field.name != "observations":
            assert torch.equal(getattr(a, field.name), getattr(b, field.name)), field.name


def test_a_collection_is_the_same_for_any_number_of_workers():
    torch.manual_seed(0)
    policy = PlutoPolicy(SMALL)
    seeds = [20, 21, 22, 23]
    # three scenarios at once, runner 0 running seeds 20 and 23 one after the other, over a mix of scenarios
    three = CollectConfig(scenarios=("merge", "roundabout", "highway"), max_cbvs=2, concurrent_scenarios=3)
    a, sa = collect(policy, 45, seeds, three, workers=2)
    b, sb = collect(policy, 45, seeds, three, workers=3, in_process=True)
    assert_same_transitions(a, b)
    assert sa == sb and sa["episodes"] >= 3
    assert sum(sa["cbv_steps_by_scenario"].values()) == 45 and set(sa["cbv_steps_by_scenario"]) <= set(three.scenarios)
    # None: one runner per worker, as before the option existed
    d, _ = collect(policy, 16, seeds, CollectConfig(concurrent_scenarios=None), workers=2, in_process=True)
    e, _ = collect(policy, 16, seeds, CollectConfig(concurrent_scenarios=2))
    assert_same_transitions(d, e)
    with pytest.raises(ValueError, match="concurrent_scenarios"):
        CollectConfig(concurrent_scenarios=0)


def test_every_objective_has_its_loss(collected):
    """``LOSSES[name](inputs, method) -> LossOutput`` for every objective, on a real minibatch: a finite
    scalar loss, group-relative exactly for RIFT and GRPO."""
    from rift_agents.methods import OBJECTIVES
    from rift_agents.objectives import LOSSES, LossInputs
    from rift_agents.targets.round_targets import prepare_targets

    assert set(LOSSES) == set(OBJECTIVES)
    policy, data, _ = collected
    batch = data.index(slice(0, 16))
    for name in OBJECTIVES:
        method = next(m for m in METHODS.values() if m.objective == name and m.adversarial is None)
        value_head = ValueHead(SMALL.dim, (16, 16)) if method.uses_value_head else None
        reference = policy.scorer if method.uses_reference else None
        round_targets = prepare_targets(batch, method, value_head, reference)
        logits = policy.score(batch.hidden, batch.candidate_mask)
        values = value_head(batch.hidden, batch.candidate_mask) if value_head is not None else None
        out = LOSSES[name](LossInputs(logits, torch.log_softmax(logits, 1), values, batch, round_targets), method)
        assert out.loss.shape == () and bool(torch.isfinite(out.loss)), name
        assert out.group == (name in ("rift", "grpo")), name


@pytest.mark.parametrize("name", sorted(METHODS))
def test_every_method_updates_its_parameters_only(collected, name):
    policy0, data, _ = collected
    policy = PlutoPolicy(SMALL)
    policy.load_state_dict(policy0.state_dict())
    method = get_method(name)
    torch.manual_seed(1)
    value_head = ValueHead(SMALL.dim, (16, 16)) if method.uses_value_head else None
    reference = PlutoPolicy(SMALL).scorer if method.uses_reference else None
    if reference is not None:
        reference.load_state_dict(policy0.scorer.state_dict())
    optimizer = torch.optim.AdamW(trainable_parameters(policy, method, value_head), lr=1e-3)
    gen_before, scorer_before = _state(policy.generator), _state(policy.scorer)
    value_before = None if value_head is None else _state(value_head)
    log = update(policy, data, optimizer, TrainConfig(epochs=2, batch_size=16, lr=1e-3, warmup_epochs=1), method, 0,
                 torch.Generator().manual_seed(0), value_head, reference)
    assert all(torch.isfinite(torch.tensor(v)) for v in log.values()), log
    assert _changed(scorer_before, policy.scorer)
    assert _changed(gen_before, policy.generator) == method.train_generator
    if value_head is not None:
        assert _changed(value_before, value_head) and "value_loss" in log
    if method.uses_reference:  # 0 at the first minibatch, positive once the scores have moved
        assert log["kl_to_pretrained"] > 0.0
        from rift_agents.objectives import kl_to_reference

        with torch.no_grad():
            moved = kl_to_reference(torch.log_softmax(policy.score(data.hidden, data.candidate_mask), 1),
                                    torch.log_softmax(reference(data.hidden, data.candidate_mask), 1),
                                    data.candidate_mask)
        assert float(moved) > 0.0


def test_rift_update_improves_its_objective(collected):
    policy0, data, _ = collected
    policy = PlutoPolicy(SMALL)
    policy.load_state_dict(policy0.state_dict())
    logp_old = torch.log_softmax(data.old_logits, dim=1)
    optimizer = torch.optim.AdamW(trainable_parameters(policy, MethodConfig(), None), lr=1e-2)
    update(policy, data, optimizer, TrainConfig(epochs=4, batch_size=8, lr=1e-2, warmup_epochs=1), MethodConfig(), 0,
           torch.Generator().manual_seed(0))
    with torch.no_grad():
        logp = torch.log_softmax(policy.score(data.hidden, data.candidate_mask), dim=1)
    assert -float(rift_loss(logp, logp_old, data.advantages, data.candidate_mask)) > 0.0  # J was 0 at rho = 1


def test_sft_update_moves_towards_the_teacher(collected):
    policy0, data, _ = collected
    policy = PlutoPolicy(SMALL)
    policy.load_state_dict(policy0.state_dict())
    method = get_method("sft")
    optimizer = torch.optim.AdamW(trainable_parameters(policy, method, None), lr=1e-2)
    cfg = TrainConfig(epochs=8, batch_size=16, lr=1e-2, warmup_epochs=1, max_grad_norm=10.0)
    first = update(policy, data, optimizer, cfg, method, 0, torch.Generator().manual_seed(0))
    second = update(policy, data, optimizer, cfg, method, 0, torch.Generator().manual_seed(0))
    assert second["teacher_accuracy"] > first["teacher_accuracy"] - 1e-9 and second["loss"] < first["loss"]


def test_unknown_method_and_bad_constants():
    with pytest.raises(ValueError, match="unknown method"):
        get_method("dqn")
    with pytest.raises(ValueError, match="objective"):
        MethodConfig(objective="a2c")
    with pytest.raises(ValueError, match="dual_clip"):
        MethodConfig(dual_clip=0.5)


def test_training_seeds_are_disjoint_per_round_and_from_evaluation():
    assert set(training_seeds(0, 0)).isdisjoint(training_seeds(0, 1))
    assert set(training_seeds(1, 0)).isdisjoint(training_seeds(0, 99))
    assert max(training_seeds(9, 99)) < 1_000_000


@pytest.mark.parametrize("name", ["rift", "ppo"])
def test_an_interrupted_and_resumed_run_equals_an_uninterrupted_one(tmp_path, name):
    torch.manual_seed(0)
    PlutoPolicy(SMALL).save(tmp_path / "start.pt")
    base = FinetuneConfig(method=name, rounds=2, steps_per_round=24, eval_episodes=0,
                          collect=CollectConfig(concurrent_scenarios=2),  # a few steps: few scenarios at once
                          train=TrainConfig(epochs=2, batch_size=8, warmup_epochs=1, lr=1e-3),
                          checkpoint=str(tmp_path / "start.pt"), logdir=None, progress=False)
    full = finetune(dataclasses.replace(base, output_dir=str(tmp_path / "full")))
    finetune(dataclasses.replace(base, rounds=1, output_dir=str(tmp_path / "cut")))
    resumed = finetune(dataclasses.replace(base, output_dir=str(tmp_path / "cut"), resume=True))
    a, b = load_run_state(tmp_path / "full" / "state.pt"), load_run_state(tmp_path / "cut" / "state.pt")
    for key in a.policy:
        assert torch.equal(a.policy[key], b.policy[key]), key
    if name == "ppo":
        for key in a.value_head:
            assert torch.equal(a.value_head[key], b.value_head[key]), key
    assert [r["loss"] for r in full["rounds"]] == [r["loss"] for r in resumed["rounds"]]


def test_learning_rate_schedule():
    cfg = TrainConfig()
    assert round_lr(cfg, 0) == 1e-4 and round_lr(cfg, 2) == 1e-4 * 0.81 and round_lr(cfg, 1000) == 1e-6
    assert schedule(1.0, 0.0, cfg) < schedule(1.0, 2.0, cfg) < 1.0  # warm-up over 3 epochs
    assert schedule(1.0, 3.0, cfg) == 1.0 and schedule(1.0, 16.0, cfg) == pytest.approx(1e-6)  # cosine to the floor


def test_a_reused_pool_gives_what_a_fresh_one_gives():
    from rift_agents.collection import CollectConfig, RunnerPool

    torch.manual_seed(0)
    policy = PlutoPolicy(SMALL)
    fresh, _ = collect(policy, 30, [7, 8], workers=2, in_process=True)
    with RunnerPool(CollectConfig(max_cbvs=2).runner_config(True), workers=2) as pool:
        collect(policy, 10, [3, 4], workers=2, pool=pool, record_metrics=True)  # other settings first
        reused, _ = collect(policy, 30, [7, 8], workers=2, pool=pool)
    torch.testing.assert_close(reused.returns, fresh.returns)
    torch.testing.assert_close(reused.old_logits, fresh.old_logits)


# --- scenarios -------------------------------------------------------------------------------------


def test_the_traffic_backend_reaches_every_env_of_the_run():
    from rift_agents.collection import CollectConfig, ScenarioRunner

    cfg = FinetuneConfig(traffic_backend="compiled")
    assert cfg.env_overrides == {"traffic_backend": "compiled"}
    runner = ScenarioRunner(cfg.collect_config().runner_config(False), [0])
    assert runner.next_scenario() is not None
    assert runner.env.sim.config.traffic.traffic_backend == "compiled" and runner.env.sim.world.compiled
    assert FinetuneConfig().collect_config().runner_config(False).env["traffic_backend"] == "python"
    with pytest.raises(ValueError, match="traffic_backend"):
        FinetuneConfig(traffic_backend="numba")
    with pytest.raises(ValueError, match="FinetuneConfig.traffic_backend"):
        FinetuneConfig(collect=CollectConfig(env_overrides={"traffic_backend": "compiled"}))


def test_the_teacher_drives_at_the_scenario_cruise_speed():
    from rift_agents.collection import CollectConfig, ScenarioRunner
    from rift_agents.scenarios import BUILTIN_SCENARIOS, scenario_cruise_speed, scenario_of

    seeds = list(range(10, 10 + len(BUILTIN_SCENARIOS)))
    runner = ScenarioRunner(CollectConfig(scenarios=BUILTIN_SCENARIOS).runner_config(False), seeds)
    for seed in seeds:
        assert runner.next_scenario() is not None
        name = scenario_of(seed, BUILTIN_SCENARIOS)
        assert runner.scenario == name and runner.env.sim.config.scenario == name
        assert runner.teacher_speed == runner.env.sim.scenario.cruise_speed == scenario_cruise_speed(name)
    assert scenario_cruise_speed("intersection") == 10.0  # the former fixed teacher speed
    fixed = ScenarioRunner(CollectConfig(scenarios=("merge",), teacher_speed=7.0).runner_config(False), [0])
    fixed.next_scenario()
    assert fixed.teacher_speed == 7.0
    with pytest.raises(ValueError, match="scenarios"):
        CollectConfig(env_overrides={"scenario": "merge"}).runner_config(False)


def test_seeds_cycle_through_the_scenarios():
    from rift_agents.scenarios import BUILTIN_SCENARIOS, parse_scenarios, scenario_of

    assert parse_scenarios("mixed") == BUILTIN_SCENARIOS and parse_scenarios("merge,town") == ("merge", "town")
    assert [scenario_of(s, BUILTIN_SCENARIOS) for s in range(1_000_000, 1_000_006)] == [*BUILTIN_SCENARIOS, "intersection"]
    with pytest.raises(ValueError, match="scenario must be one of"):
        parse_scenarios("moon")


@pytest.mark.parametrize("scenario", ["merge", "town"])
def test_a_tiny_finetuning_round_runs_on(tmp_path, scenario):
    from rift_agents.collection import CollectConfig

    torch.manual_seed(0)
    PlutoPolicy(SMALL).save(tmp_path / "start.pt")
    cfg = FinetuneConfig(method="sft", rounds=1, steps_per_round=24, eval_episodes=0,
                         train=TrainConfig(epochs=1, batch_size=8, warmup_epochs=0, lr=1e-3),
                         collect=CollectConfig(scenarios=(scenario,), concurrent_scenarios=2),
                         checkpoint=str(tmp_path / "start.pt"),
                         logdir=None, progress=False, output_dir=str(tmp_path / "run"))
    results = finetune(cfg)
    record = results["rounds"][0]
    assert record["cbv_steps"] == 24 and record["cbv_steps_by_scenario"] == {scenario: 24}
    assert results["config"]["collect"]["scenarios"] == [scenario]
    assert (tmp_path / "run" / "sft.pt").exists()


def test_a_mixed_evaluation_reports_every_scenario():
    from rift_agents.finetune import evaluate

    torch.manual_seed(0)
    ev = evaluate(PlutoPolicy(SMALL), 2, scenarios=("roundabout", "merge"), horizon=0,
                  env_overrides={"episode_duration_s": 12.0})  # short scenarios: the split is what is tested
    assert set(ev.metrics_by_scenario) == {"roundabout", "merge"} and len(ev.records) == 2


@pytest.mark.parametrize(("make", "field"), [
    (lambda: TrainConfig(epochs=0), "epochs"),
    (lambda: TrainConfig(lr=0.0), "lr"),
    (lambda: TrainConfig(lr_decay=1.5), "lr_decay"),
    (lambda: TrainConfig(epochs=4, warmup_epochs=5), "warmup_epochs"),
    (lambda: TrainConfig(max_grad_norm=-1.0), "max_grad_norm"),
    (lambda: CollectConfig(scenarios=("nowhere",)), "nowhere"),
    (lambda: CollectConfig(gamma=1.5), "gamma"),
    (lambda: CollectConfig(max_cbvs=0), "max_cbvs"),
    (lambda: CollectConfig(reward_style="wild"), "reward_style"),
    (lambda: CollectConfig(teacher_speed=0.0), "teacher_speed"),
    (lambda: FinetuneConfig(method="nope"), "nope"),
    (lambda: FinetuneConfig(style="wild"), "style"),
    (lambda: FinetuneConfig(seed=10), "seed"),
    (lambda: FinetuneConfig(rounds=100), "rounds"),
    (lambda: FinetuneConfig(workers=0), "workers"),
    (lambda: FinetuneConfig(steps_per_round=0), "steps_per_round"),
])
def test_the_fine_tuning_configs_reject_bad_values_by_name(make, field):
    with pytest.raises(ValueError, match=field):
        make()


def test_the_warmup_defaults_to_three_epochs_and_leaves_one_for_the_cosine():
    assert TrainConfig().warmup == 3 and TrainConfig(epochs=16).warmup_epochs is None
    assert [TrainConfig(epochs=n).warmup for n in (1, 2, 3, 4, 16)] == [0, 1, 2, 3, 3]
    assert TrainConfig(epochs=2, warmup_epochs=2).warmup == 2
    cfg = TrainConfig(epochs=2, lr=1.0, min_lr=0.0)  # warm-up over epoch 0, cosine over epoch 1
    assert schedule(1.0, 0.5, cfg) == pytest.approx(0.5 + 1e-3)
    assert schedule(1.0, 1.5, cfg) == pytest.approx(0.5 * (1.0 + math.cos(math.pi * 0.5)))


def test_mixed_names_the_five_builtin_scenarios():
    from rift_agents.scenarios import BUILTIN_SCENARIOS

    assert CollectConfig(scenarios=("mixed",)).scenarios == BUILTIN_SCENARIOS
    assert CollectConfig(scenarios=["merge", "town"]).scenarios == ("merge", "town")


def test_the_env_overrides_of_a_frozen_config_cannot_change():
    import copy
    import pickle

    overrides = {"num_vehicles": 10}
    cfg = CollectConfig(env_overrides=overrides)
    overrides["num_vehicles"] = 99  # the caller's dict is copied
    assert cfg.env_overrides == {"num_vehicles": 10}
    for change in (lambda m: m.__setitem__("dt", 0.2), lambda m: m.update(dt=0.2), lambda m: m.pop("num_vehicles"),
                   lambda m: m.clear()):
        with pytest.raises(TypeError, match="frozen config"):
            change(cfg.env_overrides)
    runner = cfg.runner_config(False)
    assert pickle.loads(pickle.dumps(runner)) == runner and copy.deepcopy(cfg) == cfg  # to worker processes
    assert dataclasses.asdict(cfg)["env_overrides"] == {"num_vehicles": 10}
    with pytest.raises(ValueError, match="env_overrides"):
        CollectConfig(env_overrides=[("num_vehicles", 10)])
