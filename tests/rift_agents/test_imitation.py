"""Demonstrations and imitation targets (SPEC section 11)."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from rift_agents import PlannerConfig, PlutoPolicy, collate
from rift_agents.imitation import (
    DemoConfig,
    collect_demos,
    imitation_loss,
    load_demos,
    make_targets,
    open_loop_quality,
    save_demos,
    summarize_quality,
)
from rift_agents.imitation.demos import episodes_per_scenario, split_by_episode
from rift_agents.imitation.pretrain import constant_velocity_baseline, progress_along, quality
from rift_agents.scenarios import BUILTIN_SCENARIOS, scenario_top_speed
from rift_env.scenario import build_scenario, default_config

INTERSECTION_TOP_SPEED = 1.25 * 13.9  # [m/s] 17.375: the lattice's top speed on the Intersection

SMALL = PlannerConfig(dim=32, heads=2, encoder_layers=1, decoder_layers=1, max_agents=9, max_polylines=16,
                      fourier_frequencies=8)


@pytest.fixture(scope="module")
def demos():
    return collect_demos(DemoConfig(episodes=2, seed=5, record_every=10, per_step=3, scenarios=("intersection",)),
                   progress=False)


@pytest.fixture(scope="module")
def every_scenario():
    """One short episode of every built-in scenario (the Town's: 1 episode, its 150 s scaled from 40 s)."""
    return collect_demos(DemoConfig(episodes=1, seed=2, record_every=20, per_step=2), progress=False)


def test_demonstrations_are_consistent(demos, tmp_path):
    n = len(demos["episode"])
    assert n > 20 and demos["future"].shape == (n, 80, 6)
    assert set(np.unique(demos["episode"])) == {0, 1}
    # the realised future starts one step ahead of the observed vehicle, at its speed
    first = demos["future"][:, 0, :2]
    speed = demos["current_state"][:, 0]
    np.testing.assert_allclose(np.linalg.norm(first, axis=1), speed * 0.1, atol=0.05)
    assert np.allclose(np.hypot(demos["future"][..., 2], demos["future"][..., 3]), 1.0, atol=1e-5)
    path = tmp_path / "d.npz"
    save_demos(demos, path)
    back = load_demos(path)
    np.testing.assert_allclose(back["future"], demos["future"])
    np.testing.assert_allclose(back["agent_history"], demos["agent_history"], atol=0.1)  # float16 storage
    np.testing.assert_array_equal(back["map_mask"] > 0, demos["map_mask"] > 0)
    train, val = split_by_episode(demos, 0.5, seed=0)
    assert not set(train["episode"]) & set(val["episode"])
    assert len(train["episode"]) + len(val["episode"]) == n
    again = collect_demos(DemoConfig(episodes=2, seed=5, record_every=10, per_step=3, scenarios=("intersection",)),
                    progress=False)
    np.testing.assert_array_equal(again["future"], demos["future"])  # seeded and reproducible
    assert set(demos["scenario"]) == {"intersection"}
    np.testing.assert_allclose(back["top_speed"], INTERSECTION_TOP_SPEED)
    assert back["scenario"].dtype.kind == "U"  # stored as strings, nothing pickled


def test_demonstrations_of_every_scenario_carry_its_top_speed(every_scenario, tmp_path):
    d = every_scenario
    assert DemoConfig().scenarios == BUILTIN_SCENARIOS
    assert set(d["scenario"]) == set(BUILTIN_SCENARIOS)
    for name in BUILTIN_SCENARIOS:
        scenario = build_scenario(name, default_config(name))
        mask = d["scenario"] == name
        assert mask.sum() > 5, name
        np.testing.assert_allclose(d["top_speed"][mask], 1.25 * scenario.speed_limit, rtol=1e-6)
        assert len(np.unique(d["episode"][mask])) == episodes_per_scenario(DemoConfig(episodes=1), scenario.episode_duration_s)
    # episodes are numbered across scenarios, so no two scenarios share one
    for name in BUILTIN_SCENARIOS:
        others = d["episode"][d["scenario"] != name]
        assert not set(d["episode"][d["scenario"] == name]) & set(others)
    assert scenario_top_speed("merge") == pytest.approx(31.25) and scenario_top_speed("town") == pytest.approx(17.375)
    path = tmp_path / "all.npz"
    save_demos(d, path)
    back = load_demos(path)
    np.testing.assert_array_equal(back["scenario"], d["scenario"])
    np.testing.assert_array_equal(back["top_speed"], d["top_speed"])
    # a split by episode holds validation episodes of every scenario (here: each one's only episode)
    train, val = split_by_episode(d, 0.15, seed=0)
    assert set(val["scenario"]) == set(BUILTIN_SCENARIOS)
    assert not set(train["episode"]) & set(val["episode"])


def test_a_sample_target_and_episode_scaling():
    assert episodes_per_scenario(DemoConfig(episodes=60), 40.0) == 60 and episodes_per_scenario(DemoConfig(episodes=60), 150.0) == 16
    assert episodes_per_scenario(DemoConfig(episodes=1), 150.0) == 1
    d = collect_demos(DemoConfig(seed=1, record_every=20, per_step=2, scenarios=("merge",), samples_per_scenario=30),
                progress=False)
    counts = np.unique(d["episode"], return_counts=True)[1]
    assert len(d["episode"]) >= 30 and len(d["episode"]) - counts[-1] < 30  # whole episodes until 30 are reached
    with pytest.raises(ValueError, match="scenario must be one of"):
        DemoConfig(scenarios=("nowhere",))
    with pytest.raises(ValueError, match="samples_per_scenario"):
        DemoConfig(samples_per_scenario=0)


def test_files_without_scenarios_load_as_intersection(demos, tmp_path):
    path = tmp_path / "old.npz"
    save_demos({k: v for k, v in demos.items() if k not in ("scenario", "top_speed")}, path)
    back = load_demos(path)
    assert set(back["scenario"]) == {"intersection"}
    np.testing.assert_allclose(back["top_speed"], INTERSECTION_TOP_SPEED)


def line_batch(points_per_line):
    lines = torch.zeros(1, 4, 120, 4)
    valid = torch.zeros(1, 4, 120, dtype=torch.bool)
    for r, pts in enumerate(points_per_line):
        lines[0, r, :len(pts), :2] = torch.as_tensor(pts, dtype=torch.float32)
        lines[0, r, :len(pts), 2] = 1.0
        valid[0, r, :len(pts)] = True
    return lines, valid


def test_targets_from_the_realised_endpoint():
    x = np.arange(120, dtype=np.float32)
    lines, valid = line_batch([np.stack([x, np.zeros(120)], 1), np.stack([x, np.full(120, 4.0)], 1)])

    class B:  # the fields make_targets reads
        reference_lines = lines
        reference_line_points_mask = valid
        reference_lines_mask = valid.any(-1)

    future = torch.zeros(1, 80, 6)
    future[0, -1, :2] = torch.tensor([30.0, 3.6])  # on line 1 at 30 m
    t = make_targets(B, future, 12, INTERSECTION_TOP_SPEED)
    bin_size = 8.0 * INTERSECTION_TOP_SPEED / 12  # 11.58 m (17.4 m/s gave 11.6 m: the same bin here)
    assert int(t.line) == 1 and int(t.mode) == int(30.0 // bin_size) == 2 and int(t.index) == 12 + int(t.mode)
    future[0, -1, :2] = torch.tensor([130.0, 0.2])  # 11 m beyond the end of line 0
    dist, progress = progress_along(lines[..., :2], valid, future[:, -1, :2])
    assert float(progress[0, 0]) == pytest.approx(130.0, abs=1e-4)
    t = make_targets(B, future, 12, INTERSECTION_TOP_SPEED)
    assert int(t.line) == 0 and int(t.mode) == 11
    # at the Highway's top speed (31.25 m/s: bins of 20.8 m) the same 130 m are mode 6
    t = make_targets(B, future, 12, torch.tensor([31.25]))
    assert int(t.mode) == 6


def test_constant_velocity_baseline_is_exact_on_its_own_motion():
    x = np.arange(120, dtype=np.float32)
    lines, valid = line_batch([np.stack([x, np.zeros(120)], 1)])

    class B:
        reference_lines = lines
        reference_line_points_mask = valid
        current_state = torch.tensor([[10.0, 0.0, 0.0, 0.0]])

    t = torch.arange(1, 81) * 0.1
    future = torch.zeros(1, 80, 6)
    future[0, :, 0] = 10.0 * t  # 80 m: within the line
    out = constant_velocity_baseline(B, future)
    assert float(out["fde"]) == pytest.approx(0.0, abs=1e-4)
    B.current_state = torch.tensor([[17.0, 0.0, 0.0, 0.0]])  # 136 m: beyond the line's end
    future[0, :, 0] = 17.0 * t
    assert float(constant_velocity_baseline(B, future)["fde"]) == pytest.approx(0.0, abs=1e-3)


def test_loss_and_quality_on_planner_outputs(demos):
    torch.manual_seed(0)
    policy = PlutoPolicy(SMALL)
    obs = {k: v[:8] for k, v in demos.items() if k not in ("future", "episode")}
    obs = {k: v for k, v in obs.items() if k not in ("scenario", "top_speed")}
    batch = collate(obs, SMALL)
    future = torch.as_tensor(demos["future"][:8])
    targets = make_targets(batch, future, SMALL.n_lon, torch.as_tensor(demos["top_speed"][:8]))
    assert torch.all(batch.reference_lines_mask.gather(1, targets.line[:, None]))
    out = policy(batch)
    losses = imitation_loss(out, targets, future)
    assert torch.isfinite(losses["loss"]) and losses["loss"] > 0
    losses["loss"].backward()
    q = quality(out, targets, future)
    assert torch.all(q["best_fde"] <= q["fde"] + 1e-4)


def test_line_keeping_is_zero_on_the_line_and_grows_off_it():
    from types import SimpleNamespace

    from rift_agents.imitation.pretrain import line_keeping

    x = np.arange(120, dtype=np.float32)
    lines, valid = line_batch([np.stack([x, np.zeros(120)], 1)])
    batch = SimpleNamespace(reference_lines=lines, reference_line_points_mask=valid,
                            reference_lines_mask=valid.any(-1))
    traj = torch.zeros(1, 4, 12, 80, 6)
    traj[..., 0] = torch.linspace(0.0, 100.0, 80).round()  # on line points (every 2nd is kept: even x)
    traj[..., 0] = (traj[..., 0] / 2).round() * 2
    out = SimpleNamespace(trajectories=traj)
    assert float(line_keeping(out, batch)) == pytest.approx(0.0, abs=1e-6)
    traj[..., 1] = 1.0  # 1 m to the side: smooth-L1(1) = 0.5
    assert float(line_keeping(out, batch)) == pytest.approx(0.5, abs=1e-6)
    traj[:, 1:] = 50.0  # padded lines do not count
    assert float(line_keeping(out, batch)) == pytest.approx(0.5, abs=1e-6)
    # beyond the line's end (119 m) a point on the line's straight extension is on the line: fast
    # candidates (250 m in 8 s at 31.25 m/s) are not pulled back to the end
    traj[:, 0, :, :, 0] = (torch.linspace(0.0, 250.0, 80) / 2).round() * 2
    traj[:, 0, :, :, 1] = 0.0
    assert float(line_keeping(out, batch)) == pytest.approx(0.0, abs=1e-6)
    traj[:, 0, :, :, 1] = 1.0  # and 1 m beside it counts as 1 m
    assert float(line_keeping(out, batch)) == pytest.approx(0.5, abs=1e-6)


def test_open_loop_quality_per_scenario(every_scenario):
    torch.manual_seed(0)
    policy = PlutoPolicy(SMALL)
    per_sample = open_loop_quality(policy, every_scenario, batch_size=64)
    n = len(every_scenario["episode"])
    assert all(v.shape == (n,) for v in per_sample.values())
    table = summarize_quality(per_sample, every_scenario["scenario"])
    assert set(table) == {"all", *BUILTIN_SCENARIOS}
    assert sum(table[name]["samples"] for name in BUILTIN_SCENARIOS) == table["all"]["samples"] == n
    for row in table.values():
        assert row["best_fde"] <= row["fde"] + 1e-4 and np.isfinite(row["cv_fde"])


def test_av_demonstrations_record_the_av_alone():
    config = DemoConfig(episodes=1, seed=3, record_every=10, per_step=3, scenarios=("intersection",),
                        demonstrators="av")
    d = collect_demos(config, progress=False)
    n = len(d["episode"])
    assert n > 5
    # Row 0 of every observation is the observed vehicle itself: the AV (category 0), one per recording.
    assert np.all(d["agent_category"][:, 0] == 0.0)
    assert n <= 40.0 / 0.1 / config.record_every
    traffic = collect_demos(replace(config, demonstrators="traffic"), progress=False)
    assert np.any(traffic["agent_category"][:, 0] != 0.0)
    with pytest.raises(ValueError, match="demonstrators must be one of"):
        DemoConfig(demonstrators="cbv")
