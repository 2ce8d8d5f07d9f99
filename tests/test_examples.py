"""Smoke tests of the example scripts, run through their ``main`` with tiny budgets."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from example_loader import load_example


def test_render_episode_writes_gif_and_frame(tmp_path, monkeypatch):
    monkeypatch.delenv("SDL_VIDEODRIVER", raising=False)  # "dummy" would draw black frames
    imageio = pytest.importorskip("imageio.v3")
    render_episode = load_example("render_episode")
    output, frame = tmp_path / "episode.gif", tmp_path / "frame.png"
    args = render_episode.parse_args(["--seed", "0", "--max-steps", "30", "--output", str(output),
                                      "--frame", str(frame)])
    result = render_episode.main(args)

    assert output.is_file() and frame.is_file()
    assert result["steps"] <= 30
    assert result["num_frames"] >= result["steps"] + 1  # plus frames of steps the env fast-forwarded
    assert result["agents"] and all(a.startswith("cbv_") for a in result["agents"])
    video = imageio.imread(output, index=None)
    assert video.shape[0] == result["num_frames"]
    assert video.shape[1:3] == (720, 720)
    assert all(f[..., :3].max() > 0 and f[..., :3].std() > 1.0 for f in video), "a frame is blank"
    png = imageio.imread(frame)
    assert png.shape[:2] == (720, 720) and png.max() > 0
    # The AV is drawn red and CBVs purple (highway-env colours) in the representative frame.
    rgb = png[..., :3].astype(int)
    assert np.any((rgb[..., 0] > 170) & (rgb[..., 1] < 60) & (rgb[..., 2] < 60)), "no AV (red) in the frame"
    assert np.any((rgb[..., 0] > 120) & (rgb[..., 1] < 90) & (rgb[..., 2] > 160)), "no CBV (purple) in the frame"


def test_render_episode_rejects_unknown_suffix(tmp_path):
    render_episode = load_example("render_episode")
    with pytest.raises(ValueError, match=r"\.mp4 or \.gif"):
        render_episode.main(render_episode.Args(output=str(tmp_path / "episode.avi"), max_steps=1))


def test_sb3_ppo_trains_evaluates_and_saves(tmp_path):
    pytest.importorskip("stable_baselines3")
    sb3_ppo = load_example("sb3_ppo")
    args = sb3_ppo.Args(total_timesteps=128, n_steps=64, batch_size=32, eval_episodes=1,
                        output_dir=str(tmp_path / "sb3_ppo"), verbose=0)
    result = sb3_ppo.main(args)

    model_path = Path(result["model_path"])
    assert model_path.is_file() and model_path.parent == tmp_path / "sb3_ppo"
    assert np.isfinite(result["mean_return"])
    assert result["mean_length"] >= 1 and len(result["returns"]) == 1

    from stable_baselines3 import PPO

    model = PPO.load(model_path, device="cpu")
    assert model.observation_space.keys() == sb3_ppo.make_env().observation_space.keys()
