"""Gymnasium wrappers with the project's extras: RecordVideo (moviepy, the video extra)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import rift_env  # noqa: F401  (registers the ids)


def test_record_video_writes_an_episode(tmp_path, monkeypatch):
    monkeypatch.delenv("SDL_VIDEODRIVER", raising=False)  # "dummy" would draw black frames
    pytest.importorskip("moviepy")
    imageio = pytest.importorskip("imageio.v3")
    from gymnasium.wrappers import RecordVideo

    env = gym.make("RIFT-Intersection-v0", render_mode="rgb_array", action_type="continuous", max_cycles=12)
    env = RecordVideo(env, str(tmp_path), episode_trigger=lambda episode: True, name_prefix="rift")
    env.reset(seed=0)
    done, steps = False, 0
    while not done:
        _, _, terminated, truncated, _ = env.step(np.zeros(2, np.float32))
        done, steps = terminated or truncated, steps + 1
    env.close()
    videos = sorted(tmp_path.glob("rift-episode-0.mp4"))
    assert len(videos) == 1
    frames = imageio.imread(videos[0], index=None)
    assert frames.shape[0] >= steps and frames.shape[1:3] == (720, 720)
    assert frames[..., :3].std() > 1.0
