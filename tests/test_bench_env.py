"""Smoke test of benchmarks/bench_env.py: it runs at HEAD on every scenario (a few steps, no timing checked)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_env.py"


@pytest.fixture(scope="module")
def bench():
    spec = importlib.util.spec_from_file_location("rift_bench_env", BENCH)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses and tyro resolve the module of Args through sys.modules
    spec.loader.exec_module(module)
    return module


def test_every_registered_scenario_has_a_row(bench, capsys):
    from rift_env.scenario import SCENARIOS

    args = bench.parse_args(["--steps", "2", "--warmup", "1", "--repeats", "1", "--counts", "4"])
    assert bench.main(args) in (0, 1)
    out = capsys.readouterr().out
    rows = [line for line in out.splitlines() if line.startswith("| ") and not line.startswith("| scenario")]
    assert [row.split("|")[1].strip() for row in rows] == list(SCENARIOS)
    for row in rows:
        cells = [c.strip() for c in row.split("|")[1:-1]]
        env_id = bench.counterpart(cells[0])
        assert cells[1] == (env_id or "—")
        assert float(cells[3]) == pytest.approx(4.0)  # RIFT traffic carried N vehicles
        if env_id is not None:
            assert float(cells[5]) == pytest.approx(4.0)  # and so did highway-env's road
    assert "WARNING" not in out  # no CBV selected in the RIFT traffic runs


@pytest.mark.parametrize("env_id", ["intersection-v0", "roundabout-v0", "merge-v0", "highway-v0"])
def test_highway_env_road_holds_n_vehicles_without_overlaps(bench, env_id):
    from highway_env.utils import rotated_rectangles_intersect

    traffic = bench.HIGHWAY_ENV_TRAFFIC[env_id](40, seed=0)
    try:
        assert traffic.prepare() == 40
        vehicles = traffic.road.vehicles
        for i, a in enumerate(vehicles):
            for b in vehicles[i + 1:]:
                assert not rotated_rectangles_intersect((a.position, a.LENGTH, a.WIDTH, a.heading),
                                                        (b.position, b.LENGTH, b.WIDTH, b.heading))
        for _ in range(3):
            traffic.step()
            assert traffic.prepare() == 40  # vehicles that left or crashed are replaced
    finally:
        traffic.close()


def test_rift_traffic_selects_no_cbv(bench):
    for analysis in (False, True):
        traffic = bench.RiftTraffic("intersection", 10, seed=0, selection_analysis=analysis)
        for _ in range(30):  # past the default warm-up and several selection steps
            traffic.prepare()
            traffic.step()
        assert traffic.counters()["CBVs (max)"] == 0 and not traffic.world.cbvs
