"""Smoke test of benchmarks/core_equivalence.py: two seeds on the Intersection, both backends."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_the_equivalence_report_compares_both_backends(tmp_path, capsys):
    spec = importlib.util.spec_from_file_location("rift_core_equivalence", ROOT / "benchmarks" / "core_equivalence.py")
    bench = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = bench
    spec.loader.exec_module(bench)
    out = tmp_path / "eq.json"
    assert bench.main(bench.parse_args(["--seeds", "2", "--scenarios", "intersection", "--output", str(out)])) == 0
    report = json.loads(out.read_text())
    assert report["command"] == ("benchmarks/core_equivalence.py --seeds 2 --seed 3000000 --scenarios intersection "
                                 f"--output {out}")
    rows = report["table"]["intersection"]
    assert set(rows) == set(bench.STATISTICS)
    assert rows["duration_s"]["python_mean"] > 0 and rows["mean_speed"]["python_mean"] > 0
    episodes = report["episodes"]["intersection"]
    assert len(episodes["python"]) == len(episodes["compiled"]) == 2
    assert "| intersection | flow |" in capsys.readouterr().out
