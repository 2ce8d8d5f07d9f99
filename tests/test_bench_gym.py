"""Smoke test of benchmarks/bench_gym.py: it runs at HEAD, with this tree as its own baseline (a few
steps; no timing checked)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_the_gym_benchmark_prints_every_column(capsys):
    spec = importlib.util.spec_from_file_location("rift_bench_gym", ROOT / "benchmarks" / "bench_gym.py")
    bench = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = bench
    spec.loader.exec_module(bench)
    assert bench.main(["--steps", "3", "--resets", "1", "--repeats", "1", "--baseline-tree", str(ROOT)]) == 0
    out = capsys.readouterr().out
    names = [line.split("|")[1].strip() for line in out.splitlines() if line.startswith("| ")]
    for name in ("highway-env", "RIFT python", "RIFT compiled", "baseline python", "baseline compiled"):
        assert name in names
    rows = {line.split("|")[1].strip(): line for line in out.splitlines() if line.startswith("| highway-env")}
    assert "| 1.00 |" in rows["highway-env"]  # highway-env against itself
