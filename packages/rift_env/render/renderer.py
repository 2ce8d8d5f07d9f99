"""Top-down rendering with highway-env's road and vehicle graphics.

The AV is red, CBVs purple, BVs blue. Each CBV's reference lines are drawn as thin lines, its last
planned trajectory as dots and its executed path as a trail. ``rgb_array`` frames are ``uint8
(H, W, 3)``; ``human`` opens a pygame window. Headless ``rgb_array`` rendering works as long as
``SDL_VIDEODRIVER`` is unset (with ``dummy`` pygame draws black frames).
"""

from __future__ import annotations

import os
import warnings
from typing import TYPE_CHECKING

import numpy as np

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
import pygame  # noqa: E402
from highway_env.road.graphics import RoadGraphics, WorldSurface  # noqa: E402
from highway_env.vehicle.graphics import VehicleGraphics  # noqa: E402

REFERENCE_LINE_COLOR = (200, 170, 255)
TRAJECTORY_COLOR = (255, 220, 0)
TRAIL_COLOR = (150, 50, 200)
SCREEN_SIZE = (720, 720)  # [px]
MIN_SCALING, MAX_SCALING = 1.0, 8.0  # [px/m] bounds of the scaling that fits a scenario's view

if TYPE_CHECKING:
    from rift_env.envs.core import RiftSimulation


class Renderer:
    """Draws a :class:`~rift_env.envs.core.RiftSimulation`.

    Args:
        sim: the simulation to draw.
        mode: "rgb_array" or "human".
        size: frame size in pixels.
        scaling: pixels per metre (None: fit the scenario's ``render_bounds`` into the frame).

    The view shows the scenario's ``render_bounds``, or a window of that size centred on the AV when
    the scenario sets ``follow_av``.
    """

    def __init__(self, sim, mode: str = "rgb_array", size: tuple[int, int] = SCREEN_SIZE,
                 scaling: float | None = None) -> None:
        self.sim = sim
        self.mode = mode
        pygame.init()
        self.screen = pygame.display.set_mode(size) if mode == "human" else None
        if self.screen is not None:
            pygame.display.set_caption("RIFT-sim")
        self.surface = WorldSurface(size, 0, pygame.Surface(size))
        x0, y0, x1, y1 = sim.scenario.render_bounds
        if scaling is None:
            scaling = float(np.clip(min(size[0] / (x1 - x0), size[1] / (y1 - y0)), MIN_SCALING, MAX_SCALING))
        self.surface.scaling = scaling
        self.view_centre = np.array([(x0 + x1) / 2.0, (y0 + y1) / 2.0])
        self.surface.centering_position = [0.5, 0.5]
        self.clock = pygame.time.Clock()

    def render(self) -> np.ndarray | None:
        """Draw the current state: the frame ``(H, W, 3)`` uint8 (``rgb_array``), or None after updating the
        window (``human``)."""
        world, surface = self.sim.world, self.surface
        follow = self.sim.scenario.follow_av and 0 in world.vehicles
        surface.move_display_window_to(world.av.position if follow else self.view_centre)
        RoadGraphics.display(world.road, surface)
        for vid, state in world.cbvs.items():
            if vid not in world.vehicles:
                continue
            lines = self.sim.reference_lines(vid)
            for r in np.flatnonzero(lines.mask):
                pts = [surface.vec2pix(p) for p in lines.points[r][lines.point_mask[r], :2]]
                if len(pts) > 1:
                    pygame.draw.lines(surface, REFERENCE_LINE_COLOR, False, pts, 1)
            if state.trajectory is not None:
                for p in state.trajectory[::4, :2]:
                    pygame.draw.circle(surface, TRAJECTORY_COLOR, surface.vec2pix(p), 2)
            if len(state.trail) > 1:
                pygame.draw.lines(surface, TRAIL_COLOR, False, [surface.vec2pix(p) for p in state.trail], 2)
        for v in world.road.vehicles:
            VehicleGraphics.display(v, surface, offscreen=self.mode != "human")
        if self.screen is not None:
            self.screen.blit(surface, (0, 0))
            pygame.display.flip()
            pygame.event.pump()
            self.clock.tick(10)
            return None
        frame = pygame.surfarray.array3d(surface)  # [W, H, 3]
        return np.ascontiguousarray(np.moveaxis(frame, 0, 1), dtype=np.uint8)

    def close(self) -> None:
        """Close the window (``human``)."""
        if self.screen is not None:
            pygame.display.quit()
            self.screen = None


class RenderingMixin:
    """``render()`` and ``close()`` for an env holding ``sim`` and ``render_mode``."""

    sim: RiftSimulation
    render_mode: str | None
    _renderer: Renderer | None = None

    def render(self) -> np.ndarray | None:
        """The current frame (``rgb_array``), or draw the window (``human``); None without a render mode.

        (gymnasium before 1.3, which Ray's extra installs, types ``Env.render`` with a type variable that
        no concrete return type matches; the envs that mix this in silence that one check.)
        """
        if self.render_mode is None:
            warnings.warn("render() called without a render_mode; pass render_mode='rgb_array' or 'human'",
                          stacklevel=2)
            return None
        if self._renderer is None:
            self._renderer = Renderer(self.sim, mode=self.render_mode)
        return self._renderer.render()

    def close(self) -> None:
        """Close the renderer (and its window)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
