"""Episode records with random kinematics (no simulation), and record folders of the method comparison
written from them, for the tests of the evaluator and of the report."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from rift_agents.evaluation import EpisodeTotals, EvaluationReport, paired_comparison
from rift_env.metrics import EpisodeRecord


def synthetic(rng: np.random.Generator, n: int, ds: float | None = None) -> EpisodeRecord:
    """A record of ``n`` CBV samples with random kinematics (no simulation)."""
    empty_f, empty_i = np.zeros(0), np.zeros(0, dtype=np.int64)
    return EpisodeRecord(
        cbv_id=np.zeros(n, dtype=np.int64), step=np.arange(n, dtype=np.int64), speed=rng.random(n) * 10,
        acceleration=rng.normal(size=n) * 2, lateral_acceleration=np.zeros(n), jerk=rng.normal(size=n),
        speed_limit=np.full(n, 10.0), offroad=rng.random(n) < rng.random(), distance=rng.random(n),
        cbv_collisions=int(rng.integers(0, 3)), pair_step=empty_i, pair_actor=empty_i, pair_cbv=np.zeros(0, bool),
        pair_distance=empty_f, pair_ttc=empty_f, pair_act=empty_f, interaction_radius=60.0, bv_samples=10 * n,
        bv_harsh=int(rng.integers(0, n + 1)), harsh_acceleration=3.0, av_speed=np.full(5, 5.0), av_route_length=100.0,
        av_route_remaining=0.0, route_completion=100.0, av_collisions=0, blocked=bool(rng.random() < 0.3),
        driving_score=float(rng.random() * 100) if ds is None else ds, end_reason="av_goal")


def write_record_dir(root: Path, base: EvaluationReport, runs: Mapping[str, Sequence[EvaluationReport]],
                     rounds: Sequence[Mapping] = ()) -> None:
    """A record folder as ``examples/compare_methods.py --record-dir`` leaves it: the pre-trained
    planner's evaluation and, per method, one results file per seed (with its paired comparison)."""
    (root / "pluto").mkdir(parents=True, exist_ok=True)
    (root / "pluto" / "eval_normal.json").write_text(json.dumps(
        {"report": base.to_dict(records=False), "episode_totals": EpisodeTotals.of(base).to_dict()}))
    for method, reports in runs.items():
        (root / method).mkdir(exist_ok=True)
        for seed, run in enumerate(reports):
            results = {"config": {"rounds": len(rounds), "steps_per_round": 64, "pretrained": "scenarios"},
                       "rounds": list(rounds), "recorded_with": {"commit": "0123456789abcdef", "dirty": False},
                       "after": {"report": run.to_dict(records=False), "episode_totals": EpisodeTotals.of(run).to_dict()},
                       "comparison": paired_comparison(run, base)}
            (root / method / f"seed{seed}.json").write_text(json.dumps(results))


def write_av_record(root: Path, cbv_folder: str, av: str, report: EvaluationReport,
                    reference: EvaluationReport) -> None:
    """An AV record as ``examples/evaluate_av.py --record-dir`` leaves it (the parts the report reads)."""
    folder = root / cbv_folder
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{av.replace(':', '.')}.json").write_text(json.dumps(
        {"format": "rift-av-record/1", "cbv": cbv_folder, "av": av,
         "av_totals": EpisodeTotals.of(report).to_dict(), "reference_totals": EpisodeTotals.of(reference).to_dict()}))
