"""Gymnasium wrappers for the RIFT envs.

:class:`ActionRepeat` holds each action of the learner for several simulation steps, the way
highway-env decides at its ``policy_frequency`` below the simulation frequency: at ``dt = 0.1`` s a
decision every 0.1 s makes credit assignment needlessly long for a learner that picks meta actions
(a candidate trajectory tracked by the controller), and a uniform random policy that switches its
target speed ten times a second averages to a cautious middle speed.
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym


class ActionRepeat(gym.Wrapper):
    """Repeat every action for ``repeat`` steps of the wrapped env, or until the episode ends.

    The reward is the sum of the repeated steps' rewards; the observation and the info are the last
    step's, except that ``info["reward_terms"]`` (a dict of floats, as the RIFT envs report the reward
    term by term) is summed over the repeated steps too, so that the terms still add up to the reward.
    ``info["repeated_steps"]`` says how many steps of the wrapped env this step took.

    Args:
        env: the env to wrap.
        repeat: steps per action, ``>= 1`` (1: the env unchanged).

    Raises:
        ValueError: for a ``repeat`` that is not an integer ``>= 1``.
    """

    def __init__(self, env: gym.Env, repeat: int) -> None:
        if isinstance(repeat, bool) or not isinstance(repeat, int) or repeat < 1:
            raise ValueError(f"repeat must be an integer >= 1, got {repeat!r}")
        super().__init__(env)
        self.repeat = repeat

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """Step the wrapped env with ``action`` up to ``repeat`` times; the summed reward and reward terms,
        the last step's observation, flags and info, and ``info["repeated_steps"]``."""
        total = 0.0
        terms: dict[str, float] | None = None
        done_steps = 0
        while done_steps < self.repeat:
            obs, reward, terminated, truncated, info = self.env.step(action)
            done_steps += 1
            total += float(reward)
            if isinstance(info.get("reward_terms"), dict):
                step_terms = info["reward_terms"]
                terms = dict(step_terms) if terms is None else {k: terms.get(k, 0.0) + v for k, v in step_terms.items()}
            if terminated or truncated:
                break
        info = dict(info)
        if terms is not None:
            info["reward_terms"] = terms
        info["repeated_steps"] = done_steps
        return obs, total, terminated, truncated, info


class TargetSpeedActions(gym.ActionWrapper):
    """The ``"candidates"`` meta action reduced to its target speed: ``Discrete(n_lon)``, where action
    ``k`` is the lattice candidate of reference line 0 (the lane path along the vehicle's route) with
    the ``k``-th target speed of :class:`rift_env.candidates.LatticeGenerator` (from a stop up to its
    ``max_speed_factor`` times the speed limit). The longitudinal decision alone, as highway-env's
    ``intersection-v0`` gives it (its ``DiscreteMetaAction`` with ``lateral=False``); lane changes,
    the other reference lines, are not reachable.

    Args:
        env: an env whose action space is the candidates' ``Discrete(max_reference_lines * n_lon)``,
            with ``env.unwrapped.config`` its :class:`~rift_env.config.EnvConfig` and ``env.unwrapped.sim``
            its :class:`~rift_env.envs.core.RiftSimulation`.

    Raises:
        ValueError: when the env's action type is not ``"candidates"`` or it has a custom
            ``candidate_generator`` (whose rows need not be line-major).
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        cfg = getattr(env.unwrapped, "config", None)
        action_type = cfg.action.action_type if cfg is not None else None
        if action_type != "candidates":
            raise ValueError(f"TargetSpeedActions needs an env with action_type='candidates', got {action_type!r}")
        assert cfg is not None  # its action type was read just above
        policies = getattr(getattr(env.unwrapped, "sim", None), "policies", None)
        if getattr(policies, "candidate_generator", None) is not None:
            raise ValueError("TargetSpeedActions needs the built-in LatticeGenerator (line-major rows), "
                             "not a custom candidate_generator")
        self.n_lon = cfg.action.n_lon
        self.action_space = gym.spaces.Discrete(self.n_lon)

    def action(self, action: Any) -> int:
        """The candidate index of target-speed action ``action`` (line 0's row ``k``).

        Raises:
            ValueError: ``action`` is not an integer in ``[0, n_lon)``.
        """
        k = int(action)
        if not 0 <= k < self.n_lon:
            raise ValueError(f"a target-speed action must be an integer in [0, {self.n_lon}), got {action!r}")
        return k  # line-major: row k is line 0's k-th target speed
