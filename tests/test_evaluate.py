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
    assert metrics["RP"] > 0.0 and 0.0 <= metrics["DS"] <= 100.0 and metrics["BR"] in (0.0, 50.0, 100.0)
    printed = capsys.readouterr().out
    assert "seed 1000000:" in printed and "seed 1000001:" in printed
    assert all(f"\n{key} " in printed for key in METRIC_KEYS)
    saved = json.loads(output.read_text())
    assert len(saved["episodes"]) == 2 and set(saved["mean"]) == set(METRIC_KEYS)
    assert saved["mean"]["RP"] == pytest.approx(metrics["RP"])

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
