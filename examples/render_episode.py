"""Render one seeded RIFT episode of any scenario to a video.

Every CBV of the PettingZoo env is driven by :class:`rift_env.ReferenceLineFollower`; one frame is
taken right after ``reset()`` and one after every ``step()``. The AV is red, CBVs purple, BVs blue; a
CBV's reference lines are thin lilac lines, its planned trajectory yellow dots, its executed path a
purple trail.

Note that ``reset()`` and ``step()`` fast-forward the rule-based traffic while no CBV is selected,
so the video shows the stretches of the scenario in which at least one CBV acts.

Usage::

    python examples/render_episode.py --seed 0                      # outputs/episode_seed0.mp4
    python examples/render_episode.py --scenario merge --seed 1     # outputs/merge_seed1.mp4
    python examples/render_episode.py --seed 3 --output outputs/ep3.gif --frame outputs/ep3.png

Headless rendering works as long as ``SDL_VIDEODRIVER`` is unset (with ``dummy`` frames are black).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import imageio.v2 as imageio
import numpy as np
import tyro

import rift_env


@dataclass(frozen=True)
class Args:
    scenario: str = "intersection"
    """a registered scenario (``rift_env.scenario.SCENARIOS``) or ``highway-env:ENV_ID``"""
    seed: int = 0
    """seed of the episode (``env.reset(seed=...)``)"""
    output: str | None = None
    """path of the video: ``.mp4`` (imageio-ffmpeg) or ``.gif``; default ``outputs/episode_seed<seed>.mp4`` (``outputs/<scenario>_seed<seed>.mp4`` for other scenarios)"""
    max_steps: int = 400
    """at most this many ``env.step()`` calls"""
    fps: int = 10
    """frames per second of the video (the simulation runs at 10 Hz)"""
    frame: str | None = None
    """optional PNG path: also save one representative frame (mid-episode, with a CBV when there is one)"""


def parse_args(argv: list[str] | None = None) -> Args:
    """Command-line arguments from the fields of :class:`Args` (their docstrings are the help)."""
    return tyro.cli(Args, args=argv)


def cbv_number(agent: str) -> int:
    return int(agent.rsplit("_", 1)[1])


def write_video(path: Path, frames: list[np.ndarray], fps: int) -> None:
    """MP4 through imageio-ffmpeg (H.264) or GIF through Pillow, chosen by the suffix."""
    suffix = path.suffix.lower()
    if suffix == ".mp4":
        with imageio.get_writer(path, format="FFMPEG", mode="I", fps=fps, codec="libx264", quality=7,
                                macro_block_size=16) as writer:
            for frame in frames:
                writer.append_data(frame)
    elif suffix == ".gif":
        imageio.mimsave(path, frames, format="GIF", duration=1000.0 / fps, loop=0)
    else:
        raise ValueError(f"the output must end in .mp4 or .gif, got {str(path)!r}")


def representative_frame(has_cbv: list[bool]) -> int:
    """Index of the frame closest to the middle of the episode among those showing a CBV."""
    middle = (len(has_cbv) - 1) / 2
    candidates = [i for i, present in enumerate(has_cbv) if present] or list(range(len(has_cbv)))
    return min(candidates, key=lambda i: abs(i - middle))


def main(args: Args) -> dict:
    prefix = "episode" if args.scenario == "intersection" else args.scenario.replace(":", "_")
    output = Path(args.output if args.output is not None else f"outputs/{prefix}_seed{args.seed}.mp4")
    if output.suffix.lower() not in (".mp4", ".gif"):
        raise ValueError(f"--output must end in .mp4 or .gif, got {str(output)!r}")
    output.parent.mkdir(parents=True, exist_ok=True)

    env = rift_env.parallel_env(scenario=args.scenario, render_mode="rgb_array")
    policy = rift_env.ReferenceLineFollower(target_speed=env.sim.scenario.cruise_speed)
    start = time.time()
    obs, infos = env.reset(seed=args.seed)
    frames, has_cbv = [env.render()], [bool(env.sim.world.cbvs)]
    appeared: set[str] = set(env.agents)
    steps = 0
    while env.agents and steps < args.max_steps:
        actions = {a: policy(obs[a]) for a in env.agents}
        obs, rewards, terminations, truncations, infos = env.step(actions)
        steps += 1
        appeared |= set(obs)
        frames.extend(env.fast_forward_frames)  # steps the env advanced on its own, with no CBV
        has_cbv.extend([False] * len(env.fast_forward_frames))
        frames.append(env.render())
        has_cbv.append(bool(env.sim.world.cbvs))
    world = env.sim.world
    end_reason = world.end_reason if world.scenario_over else f"none (stopped after max_steps={args.max_steps})"
    sim_time = world.time_s
    env.close()

    write_video(output, frames, args.fps)
    frame_index = None
    if args.frame is not None:
        frame_path = Path(args.frame)
        frame_path.parent.mkdir(parents=True, exist_ok=True)
        frame_index = representative_frame(has_cbv)
        imageio.imwrite(frame_path, frames[frame_index], format="PNG")

    agents = sorted(appeared, key=cbv_number)
    print(f"wrote {output}: {len(frames)} frames ({steps} steps, {sim_time:.1f} s simulated, "
          f"{time.time() - start:.1f} s wall)")
    print(f"scenario end reason: {end_reason}")
    print(f"CBV agents: {', '.join(agents) if agents else 'none'}")
    if frame_index is not None:
        print(f"saved frame {frame_index} to {args.frame}")
    return {"output": str(output), "num_frames": len(frames), "steps": steps, "end_reason": end_reason,
            "agents": agents, "frame_index": frame_index}


if __name__ == "__main__":
    main(parse_args())
