import gymnasium as gym
import numpy as np

import rift_env  # noqa: F401


def test_rgb_array_frames_show_av_cbv_and_bvs():
    env = gym.make("RIFT-Intersection-v0", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    colours = {tuple(c) for c in frame.reshape(-1, 3)[::7]}
    assert (200, 0, 0) in colours or any(abs(r - 200) < 5 and g < 10 and b < 10 for r, g, b in colours)  # AV red
    assert any(abs(r - 150) < 5 and abs(g - 50) < 5 and abs(b - 200) < 5 for r, g, b in colours)  # CBV purple
    assert any(abs(r - 50) < 5 and abs(g - 120) < 5 and abs(b - 220) < 5 for r, g, b in colours)  # BV blue
    obs, *_ = env.step(env.action_space.sample())
    assert not np.array_equal(env.render(), frame)
    env.close()
