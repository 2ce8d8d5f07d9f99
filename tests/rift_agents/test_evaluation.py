"""The evaluator: bootstrap intervals against scipy, paired differences, determinism (seeds, workers,
requires_grad), a callable and a planner policy, and the JSON report."""

from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.stats
import torch
from synthetic_records import synthetic, write_record_dir

import rift_env
from rift_agents import PlannerConfig, PlutoPolicy
from rift_agents.agent import PlannerAgent
from rift_agents.evaluation import (
    BootstrapConfig,
    Episode,
    EpisodeTotals,
    EvaluationReport,
    episodes_for,
    evaluate,
    evaluate_routes,
    paired_difference,
    report_of,
    totals_difference,
)
from rift_env.metrics import METRIC_KEYS, MetricsRecorder, describe
from rift_env.metrics.recorder import episode_record_to_dict

SMALL = PlannerConfig(dim=32, heads=2, encoder_layers=1, decoder_layers=1, max_agents=9, max_polylines=16,
                      fourier_frequencies=8)
SEEDS = [1_000_000, 1_000_001]
PLANNER_EPISODES = {"episode_duration_s": 20.0}  # the planner's scenarios: half the time limit, enough to compare


def test_intervals_agree_with_scipy_bootstrap():
    rng = np.random.default_rng(0)
    records = [synthetic(rng, int(rng.integers(20, 80))) for _ in range(30)]
    episodes = [Episode("merge", 5 + i) for i in range(30)]
    report = report_of(records, episodes, bootstrap=BootstrapConfig(resamples=8000, seed=3), keys=("ORR", "DS"))
    # ORR: a ratio of per-episode totals (off-road samples / samples), resampled in pairs
    off = np.array([r.offroad.sum() for r in records], dtype=float)
    n = np.array([r.num_samples for r in records], dtype=float)
    assert report.metrics["ORR"].mean == pytest.approx(100 * off.sum() / n.sum())
    ref = scipy.stats.bootstrap((off, n), lambda a, b, axis: 100 * a.sum(axis) / b.sum(axis), paired=True,
                                vectorized=True, n_resamples=8000, method="percentile", random_state=1)
    for mine, theirs in ((report.metrics["ORR"].ci_low, ref.confidence_interval.low),
                         (report.metrics["ORR"].ci_high, ref.confidence_interval.high)):
        assert mine == pytest.approx(theirs, abs=0.08 * (ref.confidence_interval.high - ref.confidence_interval.low))
    # DS: a mean over episodes
    ds = np.array([r.driving_score for r in records])
    ref = scipy.stats.bootstrap((ds,), np.mean, n_resamples=8000, method="percentile", random_state=1)
    est = report.metrics["DS"]
    assert est.mean == pytest.approx(ds.mean()) and est.episodes == 30
    width = ref.confidence_interval.high - ref.confidence_interval.low
    assert est.ci_low == pytest.approx(ref.confidence_interval.low, abs=0.08 * width)
    assert est.ci_high == pytest.approx(ref.confidence_interval.high, abs=0.08 * width)
    # a distribution statistic is recomputed on each resample of pooled samples: S-SW's interval holds W
    s_sw = report_of(records, episodes, bootstrap=BootstrapConfig(resamples=200), keys=("S-SW",)).metrics["S-SW"]
    assert s_sw.ci_low <= s_sw.mean <= s_sw.ci_high and s_sw.undefined == 0
    assert s_sw.mean == describe(records).mean["S-SW"]


def test_per_scenario_intervals_and_the_stratified_overall_one():
    rng = np.random.default_rng(1)
    records = [synthetic(rng, 30) for _ in range(12)]
    episodes = episodes_for(("merge", "town"), range(6))
    config = BootstrapConfig(resamples=500)
    report = report_of(records, episodes, bootstrap=config)
    assert set(report.per_scenario) == {"merge", "town"}
    # a scenario's estimates are those of a report of its episodes alone (same seeded draws)
    alone = report_of(records[:6], episodes[:6], bootstrap=config)
    assert report.per_scenario["merge"] == alone.metrics
    for key in METRIC_KEYS:
        e = report.metrics[key]
        if np.isfinite(e.mean) and np.isfinite(e.ci_low):
            assert e.ci_low <= e.ci_high
    # one episode per scenario: no spread
    one = report_of(records[:1], episodes[:1], bootstrap=config)
    assert one.metrics["DS"].ci_low == one.metrics["DS"].ci_high == one.metrics["DS"].mean
    with pytest.raises(ValueError, match="records for"):
        report_of(records[:3], episodes[:2])
    with pytest.raises(ValueError, match="resamples"):
        BootstrapConfig(resamples=-1)


def test_episodes_pair_scenarios_and_seeds():
    assert episodes_for(("merge", "town"), [3, 4]) == (Episode("merge", 3), Episode("merge", 4),
                                                       Episode("town", 3), Episode("town", 4))
    assert episodes_for(("merge", "town"), [3, 4], "cycle") == (Episode("town", 3), Episode("merge", 4))
    assert episodes_for("merge", range(2)) == (Episode("merge", 0), Episode("merge", 1))
    for bad in ((("merge",), []), (("merge", "merge"), [1]), (("moon",), [1])):
        with pytest.raises(ValueError):
            episodes_for(*bad)
    with pytest.raises(ValueError, match="pairing"):
        episodes_for("merge", [1], "zip")


def test_episode_totals_give_the_ratio_metrics_and_differences_of_the_records():
    rng = np.random.default_rng(4)
    episodes = [Episode("merge" if i % 3 else "town", i) for i in range(18)]
    bootstrap = BootstrapConfig(resamples=300)
    a = report_of([synthetic(rng, 25) for _ in episodes], episodes, bootstrap=bootstrap)
    b = report_of([synthetic(rng, 25, ds=50.0) for _ in episodes], episodes[::-1][::-1], bootstrap=bootstrap)
    totals_a = EpisodeTotals.from_dict(json.loads(json.dumps(EpisodeTotals.of(a).to_dict())))  # through JSON
    ratio_keys = sorted(totals_a.totals)
    assert "CPK" in ratio_keys and "DS" in ratio_keys and "S-SW" not in ratio_keys
    metrics, per_scenario = totals_a.estimates(bootstrap)
    assert metrics == {k: a.metrics[k] for k in ratio_keys}  # the same floats as report_of
    assert per_scenario == {n: {k: m[k] for k in ratio_keys} for n, m in a.per_scenario.items()}
    # b's episodes in another order: the paired difference is that of the records, key by key
    reordered = report_of([b.records[i] for i in range(17, -1, -1)], [b.episodes[i] for i in range(17, -1, -1)],
                          bootstrap=bootstrap)
    from_totals = totals_difference(totals_a, EpisodeTotals.of(reordered), bootstrap=bootstrap)
    from_records = paired_difference(a, b, keys=ratio_keys, bootstrap=bootstrap)
    assert dict(from_totals.metrics) == dict(from_records.metrics) and from_totals.episodes == from_records.episodes
    assert {n: dict(m) for n, m in from_totals.per_scenario.items()} == \
        {n: dict(m) for n, m in from_records.per_scenario.items()}
    with pytest.raises(ValueError, match="different episodes"):
        totals_difference(totals_a, EpisodeTotals.of(report_of(a.records[:5], episodes[:5], bootstrap=bootstrap)))
    with pytest.raises(ValueError, match="records"):
        EpisodeTotals.of(EvaluationReport.from_dict(a.to_dict(records=False)))


def test_paired_difference_cancels_what_both_share():
    rng = np.random.default_rng(2)
    base = [synthetic(rng, 20) for _ in range(15)]
    shifted = [synthetic(np.random.default_rng(9), 20, ds=r.driving_score - 10.0) for r in base]
    episodes = [Episode("merge", i) for i in range(15)]
    a = report_of(base, episodes, bootstrap=BootstrapConfig(resamples=400))
    b = report_of(shifted, episodes[::-1][::-1], bootstrap=BootstrapConfig(resamples=400))
    diff = paired_difference(a, b, keys=("DS", "RP", "CPK", "S-SW"))
    # DS of b is DS of a minus 10 on every episode: the paired difference is exactly 10, no spread
    assert diff.metrics["DS"].mean == pytest.approx(10.0)
    assert diff.metrics["DS"].ci_low == pytest.approx(10.0) and diff.metrics["DS"].ci_high == pytest.approx(10.0)
    assert diff.significant()["DS"] and a.metrics["DS"].ci_high - a.metrics["DS"].ci_low > 5.0
    same = paired_difference(a, a, keys=("DS", "RP", "HA", "S-SW"))
    assert all(e.mean == 0.0 or np.isnan(e.mean) for e in same.metrics.values())
    assert set(diff.per_scenario) == {"merge"}
    # the order of the episodes does not matter; different episodes or options do
    reordered = report_of(shifted[::-1], episodes[::-1], bootstrap=BootstrapConfig(resamples=400))
    assert paired_difference(a, reordered, keys=("DS",)).metrics["DS"].mean == pytest.approx(10.0)
    with pytest.raises(ValueError, match="identical seeds"):
        paired_difference(a, report_of(base[:3], episodes[:3]))
    # in words, by each metric's direction
    assert diff.verdicts()["DS"] == "better" and paired_difference(b, a, keys=("DS",)).verdicts() == {"DS": "worse"}
    assert same.verdicts()["DS"] == "no significant difference"
    from rift_agents.evaluation import paired_comparison

    plain = paired_comparison(a, b, keys=("DS", "RP"))
    assert plain["episodes"] == 15 and plain["verdicts"]["DS"] == "better"
    assert plain["difference"]["DS"] == diff.metrics["DS"].to_dict() and plain["a"]["DS"] == a.metrics["DS"].to_dict()
    assert plain["per_scenario"]["merge"]["difference"]["DS"]["mean"] == pytest.approx(10.0)


def test_a_restricted_report_is_the_report_of_its_episodes():
    rng = np.random.default_rng(4)
    records = [synthetic(rng, 20) for _ in range(12)]
    episodes = [Episode("merge" if i % 2 else "town", i) for i in range(12)]
    config = BootstrapConfig(resamples=200)
    full = report_of(records, episodes, bootstrap=config, keys=("DS", "CPK", "RP"))
    assert full.restricted_to(episodes).to_dict() == full.to_dict()
    half = full.restricted_to(episodes[:6])
    assert half.to_dict() == report_of(records[:6], episodes[:6], bootstrap=config, keys=("DS", "CPK", "RP")).to_dict()
    with pytest.raises(ValueError, match="no episode"):
        full.restricted_to([Episode("merge", 99)])


def test_verdicts_follow_each_metrics_direction():
    from rift_agents.evaluation import Estimate, PairedDifference

    diff = PairedDifference(metrics={"CPK": Estimate(-1.0, -2.0, -0.5, 9), "RP": Estimate(-1.0, -2.0, -0.5, 9),
                                     "Jerk": Estimate(1.0, 0.5, 2.0, 9), "ORR": Estimate(1.0, -1.0, 2.0, 9),
                                     "HA": Estimate(float("nan"), float("nan"), float("nan"), 9)},
                            per_scenario={}, episodes=())
    assert diff.verdicts() == {"CPK": "better", "RP": "worse", "Jerk": "higher", "ORR": "no significant difference",
                               "HA": "no significant difference"}


def manual_records(policy, scenario, seeds, **overrides):
    """Independent loop: the env, a recorder, the policy on every CBV."""
    env = rift_env.parallel_env(scenario=scenario, max_cbvs=2, **overrides)
    recorder = MetricsRecorder()
    recorder.attach(env.sim)
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        while env.agents:
            obs, *_ = env.step({a: policy(obs[a]) for a in env.agents})
    env.close()
    return recorder.episodes


def test_a_callable_policy_and_the_json_report(tmp_path):
    follower = rift_env.ReferenceLineFollower()
    config = BootstrapConfig(resamples=200)
    report = evaluate(follower, "intersection", SEEDS[:1], bootstrap=config)
    assert report.episodes == (Episode("intersection", SEEDS[0]),) and report.policy == "ReferenceLineFollower"
    expected = report_of(manual_records(follower, "intersection", SEEDS[:1]), report.episodes, bootstrap=config)
    assert report.metrics == expected.metrics and sum(report.releases.values()) > 0
    assert tuple(report.metrics) == METRIC_KEYS and np.isnan(report.executed_return)
    report.save(tmp_path / "r.json")
    json.loads((tmp_path / "r.json").read_text(), parse_constant=lambda c: pytest.fail(f"non-strict JSON {c}"))
    loaded = EvaluationReport.load(tmp_path / "r.json")
    assert loaded.to_dict() == report.to_dict() and loaded.metrics == report.metrics and len(loaded.records) == 1
    assert paired_difference(loaded, report).metrics["RP"].mean == 0.0
    with pytest.raises(ValueError, match="planner"):
        evaluate(follower, "intersection", SEEDS[:1], horizon=5)
    with pytest.raises(ValueError, match="must not repeat"):
        evaluate(follower, "intersection", [1, 1])


def test_routes_run_with_their_own_density_and_time_limit_and_cbvs_per_scenario():
    """evaluate_routes: each route's episode runs with its density and time limit (per-episode overrides),
    a policy with for_scenario drives at that scenario's cruise speed, and the records equal an
    independent loop's."""
    from rift_env.benchmark import ROUTES_V1, RuleBasedCBVs

    routes = [ROUTES_V1.of("intersection")[0], ROUTES_V1.of("roundabout")[1]]
    assert routes[0].num_vehicles != routes[1].num_vehicles and routes[0].time_limit_s != routes[1].time_limit_s
    config = BootstrapConfig(resamples=100)
    report = evaluate_routes(RuleBasedCBVs(), routes, bootstrap=config, env_overrides={"end_on_av_collision": False})
    assert report.episodes == tuple(Episode(r.scenario, r.seed) for r in routes)
    assert report.meta["route_set"]["route_ids"] == [r.route_id for r in routes] and report.meta["route_mismatches"] == []
    records = []
    for route in routes:
        env = rift_env.parallel_env(scenario=route.scenario, max_cbvs=2, end_on_av_collision=False,
                                    **route.env_overrides())
        recorder = MetricsRecorder()
        recorder.attach(env.sim)
        follower = rift_env.ReferenceLineFollower(target_speed=env.sim.scenario.cruise_speed)
        obs, _ = env.reset(seed=route.seed)
        while env.agents:
            obs, *_ = env.step({a: follower(obs[a]) for a in env.agents})
        records.extend(recorder.episodes)
        assert env.sim.world.step_count <= route.time_limit_s / env.config.episode.dt
    expected = report_of(records, report.episodes, bootstrap=config)
    assert report.metrics == expected.metrics
    with pytest.raises(ValueError, match="either episodes or scenarios"):
        evaluate(RuleBasedCBVs(), "intersection", SEEDS, episodes=report.episodes)
    with pytest.raises(ValueError, match="must not name"):
        evaluate(RuleBasedCBVs(), episodes=report.episodes[:1], episode_overrides={report.episodes[0]: {"scenario": "x"}})


@pytest.fixture(scope="module", autouse=True)
def one_torch_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny planner: threads only contend with the env
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="module")
def planner_report(one_torch_thread):
    torch.manual_seed(0)
    policy = PlutoPolicy(SMALL)
    return policy, evaluate(policy, "intersection", SEEDS, bootstrap=BootstrapConfig(resamples=200),
                            env_overrides=PLANNER_EPISODES)


def test_one_planner_call_per_scenario_does_not_depend_on_the_episodes_beside_it(planner_report):
    policy, report = planner_report
    bootstrap = BootstrapConfig(resamples=200)
    both = evaluate(policy, "intersection", SEEDS, bootstrap=bootstrap, concurrent_scenarios=None,
                    env_overrides=PLANNER_EPISODES)
    alone = evaluate(policy, "intersection", SEEDS[:1], bootstrap=bootstrap, concurrent_scenarios=None,
                     env_overrides=PLANNER_EPISODES)
    assert alone.metrics == report_of(both.records[:1], both.episodes[:1], bootstrap=bootstrap).metrics
    assert both.episodes == report.episodes  # (batched over both, the floats differ: report != both)


def test_a_planner_gives_the_same_report_for_any_workers_and_parameter_state(planner_report):
    policy, report = planner_report
    assert len(report.episodes) == 2 and report.cbv_steps > 0 and report.policy == "PlutoPolicy"
    again = evaluate(policy, "intersection", SEEDS, workers=2, bootstrap=BootstrapConfig(resamples=200),
                     env_overrides=PLANNER_EPISODES)
    assert again.metrics == report.metrics and again.per_scenario == report.per_scenario
    # training mode and requires_grad on part of it: the same numbers, and the state is given back
    policy.train()
    policy.requires_grad_(False)
    policy.scorer.requires_grad_(True)
    frozen = evaluate(policy, "intersection", SEEDS, bootstrap=BootstrapConfig(resamples=200),
                      env_overrides=PLANNER_EPISODES)
    assert frozen.metrics == report.metrics
    assert policy.training and all(p.requires_grad for p in policy.scorer.parameters())
    assert not any(p.requires_grad for p in policy.generator.parameters())
    policy.requires_grad_(True)
    policy.eval()


def test_a_greedy_planner_agent_is_the_planner(planner_report):
    policy, report = planner_report
    agent = PlannerAgent(policy)
    as_agent = evaluate(agent, "intersection", SEEDS, bootstrap=BootstrapConfig(resamples=200),
                        env_overrides=PLANNER_EPISODES)
    assert as_agent.metrics == report.metrics and as_agent.policy == "PlannerAgent"
    # the planner's own actions through the env, one observation at a time, give the same episode as one
    # planner call per step for the scenario's CBVs (up to the last bits of batched float32 arithmetic,
    # which the jerk's differences of accelerations amplify to about 1e-6)
    alone = evaluate(policy, "intersection", SEEDS[:1], bootstrap=BootstrapConfig(resamples=0), concurrent_scenarios=None,
                     env_overrides=PLANNER_EPISODES)
    manual_records_ = manual_records(agent, "intersection", SEEDS[:1], **PLANNER_EPISODES)
    planned_records = alone.records
    manual, planned = describe(manual_records_), describe(planned_records)
    assert manual.count == planned.count
    np.testing.assert_array_equal(manual_records_[0].speed, planned_records[0].speed)  # the CBVs drove alike
    for key in METRIC_KEYS:
        if key == "HA-BV":  # a threshold count of BV samples: bits of difference flip those at 3 m/s2
            bv = manual_records_[0].bv_samples
            assert abs(manual_records_[0].bv_harsh - planned_records[0].bv_harsh) <= 0.002 * bv, key
            continue
        assert manual.mean[key] == pytest.approx(planned.mean[key], rel=1e-5, nan_ok=True), key


def test_episodes_with_settings_of_their_own_run_in_one_collection(planner_report):
    """Each episode runs with its own settings (a route's density and time limit), all in one collection
    beside the others; with one planner call per scenario its record is that of the episode alone."""
    policy, _ = planner_report
    one, two = Episode("intersection", SEEDS[0]), Episode("merge", SEEDS[1])
    own = {one: {"num_vehicles": 12, "episode_duration_s": 20.0}, two: {"episode_duration_s": 15.0}}
    both = evaluate(policy, episodes=[one, two], episode_overrides=own, bootstrap=BootstrapConfig(resamples=0),
                    concurrent_scenarios=None)
    for episode in (one, two):
        alone = evaluate(policy, episodes=[episode], env_overrides=own[episode], bootstrap=BootstrapConfig(resamples=0),
                         concurrent_scenarios=None)
        assert episode_record_to_dict(both.records_of(episode.scenario)[0]) == episode_record_to_dict(alone.records[0])
    assert both.records_of("merge")[0].speed.size <= 150 * 2  # 15 s at 10 Hz, at most 2 CBVs


def test_methods_compare_from_their_result_files(tmp_path):
    from rift_agents.evaluation.method_comparison import (
        load_record_dir,
        method_difference,
        pooled_totals,
        seed_differences,
    )

    rng = np.random.default_rng(6)
    episodes = [Episode("merge" if i % 2 else "town", i) for i in range(12)]
    bootstrap = BootstrapConfig(resamples=200)
    base = report_of([synthetic(rng, 30) for _ in episodes], episodes, bootstrap=bootstrap)
    runs = [report_of([synthetic(rng, 30) for _ in episodes], episodes, bootstrap=bootstrap) for _ in range(2)]
    write_record_dir(tmp_path, base, {"rift": runs})
    baselines, by_method = load_record_dir(tmp_path)
    assert set(baselines) == {"normal"} and [r.seed for r in by_method["rift"]] == [0, 1]
    # pooled over the two runs: CPK is all collisions over all kilometres of both, by hand; RP (a total
    # distance) is the mean run's, on the scale of one run
    pooled = pooled_totals([r.totals for r in by_method["rift"]]).estimates(bootstrap)[0]
    collisions = sum(r.cbv_collisions for run in runs for r in run.records)
    km = sum(r.distance.sum() for run in runs for r in run.records) / 1000.0
    assert pooled["CPK"].mean == pytest.approx(collisions / km)
    assert pooled["RP"].mean == pytest.approx(km * 1000.0 / 2)
    # one run against the pre-trained planner: the difference of the records
    one = method_difference([by_method["rift"][0].totals], [baselines["normal"].totals], keys=["CPK", "ORR"],
                            bootstrap=bootstrap)
    assert dict(one.metrics) == dict(paired_difference(runs[0], base, keys=["CPK", "ORR"], bootstrap=bootstrap).metrics)
    # the distribution statistics from each run's own comparison
    seeds = seed_differences(by_method["rift"], "S-SW")
    assert seeds.mean == pytest.approx(np.mean([run.metrics["S-SW"].mean - base.metrics["S-SW"].mean for run in runs]))
    assert len(seeds.significant) == 2 and seeds.summary().endswith("/2)")
    with pytest.raises(ValueError, match="different episodes"):
        pooled_totals([by_method["rift"][0].totals, EpisodeTotals.of(report_of(base.records[:4], episodes[:4]))])
