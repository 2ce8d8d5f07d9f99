"""PettingZoo wrappers for libraries with fixed expectations of the infos."""

from __future__ import annotations

from typing import Any

from pettingzoo import ParallelEnv
from pettingzoo.utils.wrappers import BaseParallelWrapper

INFO_FIELDS = ("active", "vehicle_id", "new_cbv", "released", "collision", "offroad", "speed", "time_s",
               "scenario_over")
"""The keys of every agent's info under :class:`NumericInfoWrapper`, in this order:

* ``active``: 1 when the agent drives a CBV after the step (0 for an empty slot);
* ``vehicle_id``: that CBV's vehicle id, -1 for none;
* ``new_cbv``: 1 when the agent was handed a new CBV in this reset or step;
* ``released``: 1 when the agent's CBV left in this step (collision, route end or lost);
* ``collision``, ``offroad``, ``speed``: of the CBV that drove in this step (0 without one);
* ``time_s``: simulated time [s];
* ``scenario_over``: 1 in the step that ends the episode.
"""


def numeric_info(info: dict, agent_ids: str) -> dict[str, float]:
    """One agent's info of :class:`rift_env.RiftParallelEnv` as the :data:`INFO_FIELDS` floats."""
    released = info.get("released")  # slots: the CBV that left the slot in this step
    drove = released if released is not None else info
    left = released is not None or "release_reason" in info
    active = bool(info.get("active", True)) if agent_ids == "slots" else not left
    vehicle_id = info.get("vehicle_id")
    return {
        "active": float(active),
        "vehicle_id": float(vehicle_id) if vehicle_id is not None and active else -1.0,
        "new_cbv": float(bool(info.get("new_cbv", "selection" in info and "speed" not in info))),
        "released": float(left),
        "collision": float(bool(drove.get("collision", False))),
        "offroad": float(bool(drove.get("offroad", False))),
        "speed": float(drove.get("speed", 0.0)),
        "time_s": float(info.get("time_s", 0.0)),
        "scenario_over": float("scenario_end_reason" in info),
    }


class NumericInfoWrapper(BaseParallelWrapper):
    """Every agent's info as the same fixed set of float scalars (:data:`INFO_FIELDS`), at reset and
    at every step.

    Libraries that store infos in preallocated arrays need this: TorchRL's ``PettingZooWrapper``
    builds its info spec from the infos of ``reset()`` and writes the same keys at every step, and
    the env's own infos hold nested dicts, strings and step-dependent keys. The env's infos of the
    last ``reset()``/``step()`` stay available as :attr:`raw_infos`.

    Args:
        env: a :class:`rift_env.RiftParallelEnv` (either ``agent_ids``), possibly wrapped.
    """

    def __init__(self, env: ParallelEnv) -> None:
        super().__init__(env)
        self.raw_infos: dict[str, dict] = {}
        self._agent_ids = env.unwrapped.config.agent_ids

    def _convert(self, infos: dict[str, dict]) -> dict[str, dict[str, float]]:
        self.raw_infos = infos
        return {agent: numeric_info(info, self._agent_ids) for agent, info in infos.items()}

    def reset(self, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        """Reset the env; the infos as :data:`INFO_FIELDS` floats (the env's own in :attr:`raw_infos`)."""
        obs, infos = self.env.reset(seed=seed, options=options)
        self.agents = self.env.agents
        return obs, self._convert(infos)

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        """Step the env; the infos as :data:`INFO_FIELDS` floats (the env's own in :attr:`raw_infos`)."""
        obs, rewards, terms, truncs, infos = self.env.step(actions)
        self.agents = self.env.agents
        return obs, rewards, terms, truncs, self._convert(infos)
