"""Smoke test of examples/train_av_sb3.py on a tiny budget."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch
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
        # the success rate is the share of episodes that ended at the goal, from the end reasons
        assert row["success_rate"] == pytest.approx(row["end_reasons"].get("goal", 0) / row["episodes"])
        assert row["driving_score"] <= row["route_completion"] + 1e-9  # the penalties are factors <= 1
        assert np.isfinite(row["return"])
    assert result["curve"] == saved["curve"]
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_train_av_sb3_rejects_an_unknown_scenario(tmp_path):
    train_av = load_example("train_av_sb3")
    with pytest.raises(ValueError, match="--scenario must be one of"):
        train_av.make_env(train_av.Args(scenario="nowhere", output_dir=str(tmp_path)))


@pytest.mark.parametrize("encoder", ["mlp", "agent_set"])
def test_exported_ppo_av_drives_as_the_trained_model(tmp_path, encoder):
    """The bundle written by --export, read back without pickle, picks the same target speed as the
    Stable-Baselines3 model with its VecNormalize, and drives the AV as av_policy=."""
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from rift_agents.avs import PPOAV, load_ppo_av
    from rift_env.config import make_config
    from rift_env.envs.core import RiftSimulation
    from rift_env.sim.world import AV_ID

    train_av = load_example("train_av_sb3")
    keys = ["current_state", "agent_history", "agent_history_mask", "agent_mask", "reference_lines",
            "reference_lines_mask"]
    bundle_path = tmp_path / "ppo_av.pt"
    args = train_av.parse_args(["--total-timesteps", "64", "--n-steps", "32", "--batch-size", "16", "--n-epochs", "1",
                                "--eval-episodes", "1", "--max-episode-steps", "12", "--normalize", "--action-repeat",
                                "2", "--target-speed-actions", "--observation-keys", *keys,
                                "--output-dir", str(tmp_path / "run"), "--export", str(bundle_path),
                                "--encoder", encoder])
    train_av.main(args)
    bundle = load_ppo_av(bundle_path)
    assert bundle.encoder == encoder
    assert bundle.observation_keys == tuple(sorted(keys)) and bundle.env_fields["n_lon"] == 8
    assert bundle.record["args"]["action_repeat"] == 2
    # --evaluate-bundle: no training, the bundle and a random policy on the same seeds, paired
    evaluated = train_av.main(dataclasses.replace(args, evaluate_bundle=str(bundle_path), export=None,
                                                  curve=str(tmp_path / "eval.json")))
    assert evaluated["trained"]["episodes"] == evaluated["trained_stochastic"]["episodes"] == 1
    assert evaluated["random"]["episodes"] == 1 and evaluated["trained_stochastic_minus_random"]["success"]["episodes"] == 1
    assert evaluated["gap_acceptance"]["episodes"] == 1  # the hand-written reference of target-speed actions
    assert evaluated["trained_minus_random"]["success"]["episodes"] == 1 and (tmp_path / "eval.json").exists()

    model = PPO.load(tmp_path / "run" / "ppo_av_intersection.zip", device="cpu")
    vec = VecNormalize.load(str(tmp_path / "run" / "vecnormalize_av_intersection.pkl"),
                            DummyVecEnv([lambda: train_av.make_env(args)]))
    av = PPOAV(bundle_path, horizon=train_av.COMPACT["trajectory_length"])
    env = train_av.make_env(args)
    obs, _ = env.reset(seed=3)
    sim = env.unwrapped.sim
    for _ in range(6):
        expected = int(model.predict(vec.normalize_obs(obs), deterministic=True)[0])
        nested = sim.observe(AV_ID)
        assert av.target_speed_index(nested) == expected
        tensor, _ = model.policy.obs_to_tensor(vec.normalize_obs(obs))
        with torch.no_grad():  # the distribution the stochastic policy draws from is the model's
            probs = model.policy.get_distribution(tensor).distribution.probs.reshape(-1).numpy()
        assert np.allclose(av.action_probabilities(nested), probs, atol=1e-5)
        assert np.allclose(av(nested), nested_candidates(sim)[expected], atol=1e-5)
        obs, *_ = env.step(expected)

    # As av_policy of the CBV view, on the sizes it was trained with.
    fields = {k: v for k, v in bundle.env_fields.items() if k != "scenario"}
    sim = RiftSimulation(make_config(**fields), av_policy=av)
    sim.reset_traffic(7)
    start = sim.world.av.position.copy()
    for _ in range(10):
        sim.advance({})
    assert np.linalg.norm(sim.world.av.position - start) > 0.0
    # On an env with the default (larger) sizes it reads the nearest agents' latest frames: the
    # observation it would have had at its training sizes.
    small, large = RiftSimulation(make_config(**fields)), RiftSimulation(make_config())
    small.reset_traffic(7)
    large.reset_traffic(7)
    for _ in range(15):
        small.advance({})
        large.advance({})
    cut, exact = av.features(large.observe(AV_ID)), av.features(small.observe(AV_ID))
    for key in ("agent_history", "agent_history_mask", "agent_mask", "current_state"):
        np.testing.assert_array_equal(cut[key], exact[key])
    tiny = RiftSimulation(make_config(**{**fields, "max_agents": 4}))
    tiny.reset_traffic(7)
    with pytest.raises(ValueError, match="observation entry 'agent_history'"):
        av(tiny.observe(AV_ID))


def nested_candidates(sim):
    from rift_env.sim.world import AV_ID

    trajectories, _ = sim.candidate_generator(sim.observe(AV_ID))
    return trajectories


def test_subprocess_envs_train_the_same_policy_as_one_process(tmp_path):
    """--vec-env subproc steps the training envs in worker processes: the same episodes, so the same
    curve and the same trained parameters as --vec-env dummy."""
    pytest.importorskip("stable_baselines3")
    import cloudpickle

    train_av = load_example("train_av_sb3")
    # run as a script, the example is __main__, whose env factory cloudpickle sends to the workers by
    # value; loaded here under another name, it must be told to do the same
    cloudpickle.register_pickle_by_value(train_av)
    runs = {}
    for vec_env in ("dummy", "subproc"):
        args = train_av.parse_args(["--total-timesteps", "48", "--n-steps", "12", "--n-envs", "2", "--batch-size", "8",
                                    "--n-epochs", "1", "--eval-episodes", "1", "--max-episode-steps", "10",
                                    "--traffic-backend", "compiled", "--vec-env", vec_env,
                                    "--output-dir", str(tmp_path / vec_env)])
        runs[vec_env] = train_av.main(args)
    assert runs["subproc"]["curve"] and len(runs["subproc"]["curve"]) == len(runs["dummy"]["curve"])
    for a, b in zip(runs["dummy"]["curve"], runs["subproc"]["curve"], strict=True):
        assert {k: v for k, v in a.items() if k != "wall_s"} == {k: v for k, v in b.items() if k != "wall_s"}
    for key in ("trained", "trained_stochastic"):  # the same trained policy drives the same evaluation
        assert runs["subproc"][key]["per_episode"] == runs["dummy"][key]["per_episode"]


def test_train_av_sb3_rejects_an_unknown_vector_env(tmp_path):
    train_av = load_example("train_av_sb3")
    with pytest.raises(ValueError, match="--vec-env must be one of"):
        train_av.make_vec_env(train_av.Args(vec_env="threads", output_dir=str(tmp_path)))


def _result(seed: int, trained: list[bool], random: list[bool], first_seed: int = 10_000) -> dict:
    rows = lambda goals: [{"success": g} for g in goals]  # noqa: E731
    return {"args": {"seed": seed}, "trained": {"per_episode": rows(trained)},
            "trained_stochastic": {"per_episode": rows(trained)},
            "random": {"first_seed": first_seed, "episodes": len(random), "per_episode": rows(random)}}


def test_pooled_differences_average_over_runs_and_evaluation_seeds():
    train_av = load_example("train_av_sb3")
    # run 1: 3 of 4 goals against 1 of 4 (+0.5); run 2: 2 of 4 against 2 of 4 (0): pooled +0.25
    results = [_result(1, [True, True, True, False], [True, False, False, False]),
               _result(2, [True, False, True, False], [False, True, False, True])]
    pooled = train_av.pool_runs(results)
    assert set(pooled) == {"trained", "trained_stochastic"}  # no gap-acceptance rows in these results
    assert pooled["trained"]["runs"] == [0.5, 0.0] and pooled["trained"]["mean"] == pytest.approx(0.25)
    low, high = pooled["trained"]["ci95"]
    assert low <= 0.25 <= high and -1 <= low and high <= 1
    # one run: the pooled difference is the run's paired difference, with the same interval
    single = train_av.pool_runs(results[:1])["trained"]
    paired = train_av.paired_difference({"first_seed": 10_000, "episodes": 4, **results[0]["trained"]},
                                        results[0]["random"], "success")
    assert single["mean"] == paired["mean"] and single["ci95"] == paired["ci95"]
    with pytest.raises(ValueError, match="different seeds"):
        train_av.pool_runs([results[0], _result(3, [True] * 4, [False] * 4, first_seed=0)])
