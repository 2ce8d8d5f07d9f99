"""Smoke tests of the demonstration and pre-training examples on tiny budgets."""

from __future__ import annotations

import dataclasses
import json

import pytest
import torch
from example_loader import load_example


def test_collect_and_pretrain_tiny(tmp_path):
    collect = load_example("collect_demos")
    demos = tmp_path / "demos.npz"
    out = collect.main(collect.Args(episodes=2, seed=3, record_every=20, per_step=2, output=str(demos),
                                    scenarios=("intersection", "merge")))
    assert demos.exists() and out["samples"] > 5
    assert set(out["per_scenario"]) == {"intersection", "merge"}
    assert all(row["samples"] > 0 and row["episodes"] == 2 for row in out["per_scenario"].values())
    pretrain = load_example("pretrain_pluto")
    report = pretrain.main(pretrain.Args(demos=(str(demos),), epochs=1, batch_size=16, validation_fraction=0.5,
                                         output=str(tmp_path / "p.pt"), report=str(tmp_path / "r.json"),
                                         logdir=str(tmp_path / "tb"), threads=1))
    assert (tmp_path / "p.pt").exists() and json.loads((tmp_path / "r.json").read_text())["validation"]
    assert set(report["validation"]) >= {"ade", "fde", "best_fde", "top1", "cv_ade", "cv_fde"}
    assert set(report["validation_by_scenario"]) == {"intersection", "merge"}  # stratified split
    assert set(report["train_samples_by_scenario"]) == {"intersection", "merge"}
    assert any((tmp_path / "tb").iterdir())  # TensorBoard events written

    from rift_agents import PlutoPolicy

    policy = PlutoPolicy.load(tmp_path / "p.pt")
    assert policy.checkpoint_extra["report"]["train_samples"] > 0


def test_finetune_rift_quick(tmp_path, capsys):
    finetune = load_example("finetune_rift")
    args = finetune.parse_args(["--quick", "--output-dir", str(tmp_path / "ft"), "--logdir", str(tmp_path / "tb"),
                                "--threads", "1", "--workers", "1"])
    assert args.run == dataclasses.replace(finetune.QUICK, output_dir=str(tmp_path / "ft"), logdir=str(tmp_path / "tb"),
                                           workers=1) and args.threads == 1
    assert args.run.train.epochs == 2 and args.run.train.warmup == 1 and args.run.rounds == 1
    results = finetune.main(args)
    assert results["config"]["collect"]["scenarios"] == ["intersection", "roundabout", "merge", "highway", "town"]
    assert results["config"]["pretrained"] == "scenarios" and results["config"]["checkpoint"] is None
    # the table with intervals, the paired difference and the verdicts in words, also in comparison.json
    printed = capsys.readouterr().out
    assert "| metric | rift | pre-trained | rift - pre-trained | rift is |" in printed and "rift: " in printed
    comparison = json.loads((tmp_path / "ft" / "results.json").read_text())["comparison"]
    assert comparison["episodes"] == 2 and set(comparison["per_scenario"]) == {"intersection", "roundabout"}
    assert set(comparison["verdicts"].values()) <= {"better", "worse", "higher", "lower", "no significant difference"}
    assert comparison["a"]["RP"]["mean"] == pytest.approx(results["after"]["metrics"]["RP"])
    assert comparison["b"]["RP"]["mean"] == pytest.approx(results["before"]["metrics"]["RP"])
    assert comparison["difference"]["RP"]["mean"] == pytest.approx(comparison["a"]["RP"]["mean"]
                                                                   - comparison["b"]["RP"]["mean"])
    # the results file alone gives the paired differences of the ratio metrics (episode totals)
    from rift_agents.evaluation import BootstrapConfig, EpisodeTotals, totals_difference

    stored = json.loads((tmp_path / "ft" / "results.json").read_text())
    after, before = (EpisodeTotals.from_dict(stored[k]["episode_totals"]) for k in ("after", "before"))
    bootstrap = BootstrapConfig(**stored["after"]["report"]["bootstrap"])
    recomputed = totals_difference(after, before, bootstrap=bootstrap).metrics
    for key in ("CPK", "ORR", "HA", "RP", "DS"):
        assert recomputed[key].to_dict() == comparison["difference"][key], key
    # the two evaluation seeds run the first two scenarios of the mix
    assert set(results["after"]["metrics_by_scenario"]) == {"intersection", "roundabout"}
    for name in ("rift.pt", "results.json", "distributions.png", "round_1.pt", "state.pt"):
        assert (tmp_path / "ft" / name).exists()
    assert results["rounds"][0]["cbv_steps"] == 256
    assert set(results["after"]["metrics"]) == set(results["before"]["metrics"])
    assert abs(results["rounds"][0]["ratio_mean"] - 1.0) < 0.1  # a small first round stays near the old policy
    paired = results["after"]["paired_return"]
    assert paired["before"] == results["before"]["mean_executed_return"] and 0.0 <= paired["changed"] <= 1.0
    assert any(p.name.startswith("events.out.tfevents") for p in (tmp_path / "tb").iterdir())


@pytest.mark.slow
def test_compare_methods_quick_writes_the_report(tmp_path):
    # slow: the report itself is tested from record folders (tests/rift_agents/test_comparison_report.py)
    compare = load_example("compare_methods")
    report = tmp_path / "docs" / "results.md"
    compare.main(compare.Args(quick=True, output_dir=str(tmp_path / "runs"), results=str(report), workers=1,
                              threads=1, record_dir=str(tmp_path / "record")))
    text = report.read_text()
    # the small files to commit: each run's results.json and the pre-trained planner's evaluation
    recorded = json.loads((tmp_path / "record" / "rift" / "seed0.json").read_text())
    assert set(recorded.pop("recorded_with")) == {"commit", "dirty"}
    full = json.loads((tmp_path / "runs" / "rift" / "seed0" / "results.json").read_text())
    assert "report" in full["before"] and "report" not in recorded["before"]
    assert {k: v for k, v in recorded.items() if k != "before"} == {k: v for k, v in full.items() if k != "before"}
    assert "episode_totals" in recorded["after"] and "comparison" in recorded
    pluto = json.loads((tmp_path / "record" / "pluto" / "eval_normal.json").read_text())
    assert pluto["episode_totals"]["episodes"] == recorded["after"]["episode_totals"]["episodes"]
    sb3 = json.loads((tmp_path / "record" / "sb3-ppo" / "seed0.json").read_text())
    assert sb3["after"]["episode_totals"]["episodes"] == pluto["episode_totals"]["episodes"]
    for label in ("Pluto (pre-trained)", "RIFT-Pluto", "PPO-Pluto", "PPO (SB3, pure RL)"):
        assert f"| {label} | 1 |" in text
    assert "## Verdicts on the paper's claims" in text and "**pending**" in text
    assert (tmp_path / "runs" / "rift" / "seed0" / "rift.pt").exists()
    from rift_agents import PlutoPolicy

    recorded_planner = PlutoPolicy.load(tmp_path / "record" / "rift" / "seed0.planner.pt")
    run_planner = PlutoPolicy.load(tmp_path / "runs" / "rift" / "seed0" / "rift.pt")
    assert all(torch.equal(a, b) for a, b in zip(recorded_planner.state_dict().values(),
                                                 run_planner.state_dict().values(), strict=True))


def test_compare_methods_records_a_run_planner_as_its_changes(tmp_path):
    from rift_agents import PlutoPolicy

    compare = load_example("compare_methods")
    policy = PlutoPolicy.from_pretrained("scenarios")
    with torch.no_grad():
        policy.scorer.mlp[0].bias.add_(0.1)
    policy.save(tmp_path / "rift.pt", extra={"round": 6})
    target = tmp_path / "record" / "rift" / "seed0.planner.pt"
    compare.record_planner(tmp_path / "rift.pt", target, "scenarios")
    assert target.stat().st_size < 50_000
    loaded = PlutoPolicy.load(target)
    assert loaded.checkpoint_extra == {"round": 6}
    assert all(torch.equal(a, b) for a, b in zip(loaded.state_dict().values(), policy.state_dict().values(),
                                                 strict=True))
    evaluate_av = load_example("evaluate_av")
    assert evaluate_av.cbv_name(evaluate_av.parse_args(["--cbv-checkpoint", str(target)])) == "rift-seed0"


def test_algorithm1_fine_tunes_the_scoring_head_only():
    from rift_agents import PlutoPolicy

    example = load_example("algorithm1")
    policy, metrics = example.main(example.Args(rounds=1, steps=16, epochs=1, eval_episodes=0, workers=1,
                                                concurrent_scenarios=1))
    pretrained = PlutoPolicy.from_pretrained()
    assert all(torch.equal(a, b) for a, b in zip(policy.generator.state_dict().values(),
                                                 pretrained.generator.state_dict().values(), strict=True))
    assert any(not torch.equal(a, b) for a, b in zip(policy.scorer.state_dict().values(),
                                                     pretrained.scorer.state_dict().values(), strict=True))
    assert metrics == {}  # no evaluation asked for


def test_compare_methods_skips_recorded_runs_without_evaluating(tmp_path, monkeypatch):
    """A run whose small result file is in the record folder is not run again, and the pre-trained
    planner is evaluated only for a run that needs it (here: none)."""
    compare = load_example("compare_methods")

    def refuse(*args, **kwargs):
        raise AssertionError("nothing should be evaluated or fine-tuned")

    monkeypatch.setattr(compare, "evaluate", refuse)
    monkeypatch.setattr(compare, "finetune", refuse)
    record = tmp_path / "record"
    for method in ("rift", "rift-aggressive"):
        (record / method).mkdir(parents=True)
        (record / method / "seed0.json").write_text("{}")
    compare.run_all(compare.Args(seeds=(0,), methods=("rift", "rift-aggressive"), sb3_timesteps=0,
                                 output_dir=str(tmp_path / "runs"), record_dir=str(record)))
    assert not (tmp_path / "runs" / "pluto").exists()
