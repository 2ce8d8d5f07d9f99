"""Smoke test of examples/evaluate.py: two seeded evaluation episodes."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from example_loader import load_example

from rift_env.metrics import METRIC_KEYS


def test_evaluate_two_episodes(tmp_path, capsys):
    evaluate = load_example("evaluate")
    output = tmp_path / "eval.json"
    args = evaluate.parse_args(["--episodes", "2", "--policy", "follow", "--max-cbvs", "2", "--output", str(output)])
    metrics = evaluate.main(args)

    assert tuple(metrics) == METRIC_KEYS
    assert all(isinstance(v, float) for v in metrics.values())
    for key in ("S-SW", "S-WD", "A-SW", "RP", "ORR", "UCR", "Jerk", "DS", "BR"):
        assert math.isfinite(metrics[key]), key
    assert metrics["RP"] > 0.0
    printed = capsys.readouterr().out
    assert "seed 1000000:" in printed and "seed 1000001:" in printed
    assert all(f"\n{key} " in printed for key in METRIC_KEYS)
    saved = json.loads(output.read_text())
    assert len(saved["episodes"]) == 2 and set(saved["mean"]) == set(METRIC_KEYS)
    assert saved["mean"]["RP"] == pytest.approx(metrics["RP"])
    # DS and BR from the episodes' own rows: the mean driving score, each at most the route completion
    # (the infraction penalties are factors <= 1), and the share of episodes in which the AV was blocked
    rows = saved["episodes"]
    assert metrics["DS"] == pytest.approx(np.mean([r["driving_score"] for r in rows]))
    assert all(r["driving_score"] <= r["route_completion"] + 1e-9 for r in rows)
    assert metrics["BR"] == pytest.approx(100.0 * np.mean([bool(r["blocked"]) for r in rows]))

    # the same seeds give the same metrics, also with the policy given as "module:attr"
    again = evaluate.main(evaluate.Args(episodes=2, policy="rift_env.policies:ReferenceLineFollower", quiet=True))
    assert tuple(again) == METRIC_KEYS
    np.testing.assert_array_equal([again[k] for k in METRIC_KEYS], [metrics[k] for k in METRIC_KEYS])


def test_evaluate_rejects_a_bad_policy():
    evaluate = load_example("evaluate")
    with pytest.raises(ValueError, match="'module:attr'"):
        evaluate.main(evaluate.Args(episodes=1, policy="nonsense"))
    with pytest.raises(ValueError, match="has no attribute"):
        evaluate.main(evaluate.Args(episodes=1, policy="rift_env.policies:Missing"))


@pytest.mark.slow  # slow: the evaluator over several scenarios is tested in tests/rift_agents/test_evaluation.py
def test_evaluate_several_scenarios_with_a_summary(tmp_path):
    evaluate = load_example("evaluate")
    summary = tmp_path / "summary.json"
    output = tmp_path / "eval.json"
    report = tmp_path / "report.json"
    metrics = evaluate.main(evaluate.Args(episodes=1, scenario="roundabout,merge", policy="follow", quiet=True,
                                          summary=str(summary), output=str(output), report=str(report),
                                          traffic_backend="compiled"))
    assert set(metrics) == {"roundabout", "merge"} and all(tuple(m) == METRIC_KEYS for m in metrics.values())
    saved = json.loads(summary.read_text())
    assert set(saved["scenarios"]) == {"roundabout", "merge"}
    for row in saved["scenarios"].values():
        assert row["episodes"] == 1 and row["cbvs"] >= 1 and "ORR" in row and "CPK" in row
        assert abs(sum(row["release_shares"].values()) - 1.0) < 1e-9
    assert set(json.loads(output.read_text())["scenarios"]) == {"roundabout", "merge"}
    # the report keeps the per-episode records: a paired comparison on the same seeds
    from rift_agents.evaluation import EvaluationReport, paired_difference

    kept = EvaluationReport.load(report)
    assert len(kept.records) == 2 and {e.scenario for e in kept.episodes} == {"roundabout", "merge"}
    assert paired_difference(kept, kept, ["CPK", "ORR"]).metrics["ORR"].mean == 0.0
    compare_reports = load_example("compare_reports")
    compared = compare_reports.main(compare_reports.parse_args([str(report), str(report), "--labels", "x", "y",
                                                                "--output", str(tmp_path / "cmp.json")]))
    assert compared["episodes"] == 2 and compared["metrics"]["ORR"]["difference"]["mean"] == 0.0
    assert set(compared["per_scenario"]) == {"roundabout", "merge"}
    written = json.loads((tmp_path / "cmp.json").read_text())
    assert written["labels"] == ["x", "y"]
    assert written["command"] == f"examples/compare_reports.py {report} {report} --labels x y --output {tmp_path / 'cmp.json'}"
    assert compared["verdicts"]["ORR"] == "no significant difference"
    # --common: on the episodes both hold (here the merge episode of one and both of the other)
    merge_only = kept.restricted_to([e for e in kept.episodes if e.scenario == "merge"])
    merge_only.save(tmp_path / "merge.json")
    on_merge = compare_reports.main(compare_reports.parse_args([str(report), str(tmp_path / "merge.json"), "--common"]))
    assert on_merge["episodes"] == 1 and on_merge["scenarios"] == ["merge"]
    # the built-in follower drives at each scenario's cruise speed
    assert evaluate.load_policy("follow", 18.0).target_speed == 18.0
    with pytest.raises(ValueError, match="planner policy"):
        evaluate.open_loop(evaluate.load_policy("follow"), "unused.npz")


def test_open_loop_figures_of_a_planner_per_scenario(tmp_path):
    import torch

    from rift_agents import PlannerConfig, PlutoPolicy
    from rift_agents.agent import PlannerAgent
    from rift_agents.imitation import DemoConfig, collect_demos, save_demos

    evaluate = load_example("evaluate")
    path = tmp_path / "demos.npz"
    save_demos(collect_demos(DemoConfig(episodes=1, seed=4, record_every=40, per_step=2, scenarios=("merge", "roundabout")),
                 progress=False), path)
    torch.manual_seed(0)
    small = PlannerConfig(dim=32, heads=2, encoder_layers=1, decoder_layers=1, max_agents=9, max_polylines=16,
                          fourier_frequencies=8)
    table = evaluate.open_loop(PlannerAgent(PlutoPolicy(small)), str(path))
    assert set(table) == {"all", "merge", "roundabout"}
    assert table["all"]["samples"] == table["merge"]["samples"] + table["roundabout"]["samples"]
    assert all(math.isfinite(row["fde"]) and math.isfinite(row["cv_fde"]) for row in table.values())
