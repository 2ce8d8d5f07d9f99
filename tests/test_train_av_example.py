"""Smoke test of examples/train_av_sb3.py on a tiny budget."""

from __future__ import annotations

import json

import numpy as np
import pytest
from example_loader import load_example


def test_train_av_sb3_trains_evaluates_and_writes_the_curve(tmp_path):
    pytest.importorskip("stable_baselines3")
    pytest.importorskip("matplotlib")
    train_av = load_example("train_av_sb3")
    curve, plot = tmp_path / "curve.json", tmp_path / "curve.png"
    args = train_av.parse_args(["--total-timesteps", "64", "--n-steps", "32", "--batch-size", "16",
                                "--n-epochs", "1", "--eval-episodes", "2", "--max-episode-steps", "12", "--normalize",
                                "--output-dir", str(tmp_path / "run"), "--curve", str(curve), "--plot", str(plot)])
    result = train_av.main(args)

    assert (tmp_path / "run" / "ppo_av_intersection.zip").is_file()
    assert (tmp_path / "run" / "vecnormalize_av_intersection.pkl").is_file()
    saved = json.loads(curve.read_text())
    assert saved["args"]["total_timesteps"] == 64 and saved["compact"] == train_av.COMPACT
    # 64 steps of 12-step episodes: 5 finished training episodes, one curve point per 32-step rollout.
    assert [p["timesteps"] for p in saved["curve"]] == [32, 64]
    assert sum(p["episodes"] for p in saved["curve"]) == 5
    for name in ("trained", "random"):
        row = saved[name]
        assert row["episodes"] == 2 and sum(row["end_reasons"].values()) == 2
        assert 0.0 <= row["success_rate"] <= 1.0 and 0.0 <= row["route_completion"] <= 100.0
        assert np.isfinite(row["return"])
    assert result["curve"] == saved["curve"]
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_train_av_sb3_rejects_an_unknown_scenario(tmp_path):
    train_av = load_example("train_av_sb3")
    with pytest.raises(ValueError, match="--scenario must be one of"):
        train_av.make_env(train_av.Args(scenario="nowhere", output_dir=str(tmp_path)))
