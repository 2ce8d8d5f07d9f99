"""Smoke test of examples/evaluate_av.py: an AV on a few routes of ROUTES_V1 against the reference AV."""

from __future__ import annotations

import json

import pytest
from example_loader import load_example


def test_evaluate_av_on_two_routes(tmp_path, capsys):
    evaluate_av = load_example("evaluate_av")
    argv = ["--av", "rift_env.avs:IDMOnlyAV", "--cbv-method", "rule", "--scenarios", "intersection",
            "--routes-per-scenario", "2", "--workers", "1", "--resamples", "200",
            "--reference-dir", str(tmp_path / "reference"), "--output", str(tmp_path / "av.json"),
            "--record-dir", str(tmp_path / "record")]
    summary = evaluate_av.main(evaluate_av.parse_args(argv))
    printed = capsys.readouterr().out
    for word in ("DS", "RC", "IP", "BR", "dDS", "Collisions", "Off-road", "Right-of-way", "Blocked", "Timeouts",
                 "intersection", "wall time"):
        assert word in printed, word
    assert summary["routes"] == 2 and summary["route_mismatches"] == {"av": [], "reference": []}
    av, ref = summary["av"], summary["reference"]
    # the paired difference of the means is the difference of the means (the same two routes)
    assert summary["dDS"]["mean"] == pytest.approx(av["DS"]["mean"] - ref["DS"]["mean"])
    assert summary["dDS"]["ci_low"] <= summary["dDS"]["mean"] <= summary["dDS"]["ci_high"]
    saved = json.loads((tmp_path / "av.json").read_text())
    records = saved["report"]["records"]
    assert len(records) == 2 and saved["summary"]["routes"] == 2
    # the infraction totals are the counts of the per-route records; DS is the leaderboard's product
    assert av["infractions"]["Collisions"]["total"] == sum(r["av_collisions"] for r in records)
    assert av["infractions"]["Right-of-way"]["total"] == sum(r["av_right_of_way"] for r in records)
    for r in records:
        assert r["driving_score"] == pytest.approx(r["route_completion"] * 0.6 ** r["av_collisions"]
                                                   * 0.65 ** r["av_offroad"] * 0.7 ** r["av_right_of_way"])
    assert summary["reference_wall_s"] is not None
    # the small record for Table 2: the per-route totals of both AVs give the summary's DS
    from rift_agents.evaluation.comparison_report import load_av_records

    (run,) = load_av_records(tmp_path / "record")["rule"]["rift_env.avs:IDMOnlyAV"]
    assert (tmp_path / "record" / "rule" / "rift_env.avs.IDMOnlyAV.json").exists()
    assert run.av_totals.estimates()[0]["DS"].mean == pytest.approx(av["DS"]["mean"])
    assert run.reference_totals.estimates()[0]["DS"].mean == pytest.approx(ref["DS"]["mean"])
    # a later run reuses the kept reference report
    args = evaluate_av.parse_args(argv)
    routes = evaluate_av.select_routes(args)
    kept, wall, path = evaluate_av.reference_report(args, routes, evaluate_av.cbv_policy("rule"))
    assert wall is None and path.parent == tmp_path / "reference" and len(kept.records) == 2
    assert kept.metrics["DS"].mean == pytest.approx(ref["DS"]["mean"])


def test_evaluate_av_rejects_bad_arguments():
    evaluate_av = load_example("evaluate_av")
    with pytest.raises(ValueError, match="cbv-method"):
        evaluate_av.cbv_policy("adversarial")
    with pytest.raises(ValueError, match="no routes"):
        evaluate_av.select_routes(evaluate_av.Args(scenarios="parking"))
    with pytest.raises(ValueError, match="--av"):
        evaluate_av.load_av("rift_env.avs:NoSuchAV")


def test_a_checkpoint_file_drives_the_cbvs_and_names_the_record(tmp_path):
    evaluate_av = load_example("evaluate_av")
    args = evaluate_av.parse_args(["--cbv-checkpoint", str(tmp_path / "rift" / "seed0" / "rift.pt")])
    assert evaluate_av.cbv_name(args) == "rift-seed0" and evaluate_av.av_name(args.av) == "rift_env.avs.RuleBasedAV"
    assert evaluate_av.cbv_name(evaluate_av.parse_args(["--cbv-method", "rule"])) == "rule"
    assert evaluate_av.cbv_name(evaluate_av.parse_args(["--cbv-name", "mine"])) == "mine"
    with pytest.raises(FileNotFoundError, match="no checkpoint file"):
        evaluate_av.cbv_policy("pretrained", args.cbv_checkpoint)
    from rift_agents import PlutoPolicy

    PlutoPolicy.from_pretrained("intersection").save(tmp_path / "p.pt")
    loaded = evaluate_av.cbv_policy("pretrained", str(tmp_path / "p.pt"))
    assert loaded.config == PlutoPolicy.from_pretrained("intersection").config


def test_a_planner_av_reaches_the_env_workers():
    """A planner AV (a torch module) in the env settings travels to the env worker processes by value:
    with torch's shared-memory handles it crashed them ('unable to resize file'), which broke
    ``evaluate_av.py --av rift_agents.avs:PlannerAV --cbv-method pretrained --workers 2``."""
    from rift_agents.avs import PlannerAV
    from rift_agents.collection import RunnerConfig, RunnerPool

    config = RunnerConfig(env={"av_policy": PlannerAV(), "num_vehicles": 4})
    pool = RunnerPool(config, workers=2)
    try:
        pool.configure(config, [[0], [1]])  # returns once both workers hold their runners
        assert pool.size == 2
    finally:
        pool.close()
