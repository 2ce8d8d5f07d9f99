"""A round's collected CBV steps (:class:`Transitions`) and their checksummed file format.

The collection (:func:`rift_agents.collection.collect.collect`) writes them, the targets
(:mod:`rift_agents.targets`) and the objectives (:mod:`rift_agents.objectives`) read them. A file is a
tensor file of :mod:`rift_agents.run_state` (nothing is unpickled); files written before a field existed
load with its default (:data:`LEGACY_FIELDS`, :func:`av_defaults`).
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path

import torch

from rift_agents.planner.batch import PlannerBatch
from rift_agents.run_state import CorruptFileError, load_tensor_file, save_tensor_file


@dataclass
class Transitions:
    """``N`` CBV steps, in collection order (the steps of one CBV life are in time order).

    Attributes:
        hidden: ``(N, R, M, D)`` frozen decoder states.
        candidate_mask: ``(N, G)`` bool.
        old_logits: ``(N, G)`` scores of the collecting policy (``-inf`` where masked).
        returns: ``(N, G)`` forward-simulation returns of every candidate.
        advantages: ``(N, G)`` group advantages of those returns.
        executed: ``(N,)`` index of the executed candidate (greedy or drawn).
        behaviour_logp: ``(N,)`` log-probability of the executed candidate under the distribution it
            was drawn from: ``log_softmax(old_logits)[executed]`` when sampled, 0 for a greedy choice
            (a deterministic one).
        env_reward: ``(N,)`` dense reward of the real step.
        done: ``(N,)`` bool, the CBV's life ended with this step (terminated or truncated).
        terminated: ``(N,)`` bool, it ended by a terminal event (collision, goal, release).
        collision: ``(N,)`` bool, the CBV collided in the real step.
        offroad: ``(N,)`` bool, the CBV was off-road after the real step.
        teacher_speed: ``(N,)`` the rule-based teacher's mean speed over the horizon [m/s].
        candidate_speed: ``(N, G)`` mean speed of every candidate over the horizon [m/s].
        track: ``(N,)`` long, id of the CBV life.
        bootstrap_state: ``(N, D)`` for the last row of a life that ended without a terminal event
            (truncated by the scenario's end, or cut by the full buffer): the mean decoder state
            (:func:`mean_candidate_state`) of the state after that row, for ``V(s_{t+1})``; 0 elsewhere.
        bootstrap: ``(N,)`` bool, where ``bootstrap_state`` holds such a state.
        observations: the planner inputs of every step (only when collected with
            ``store_observations``, for methods that train the generator too).
        av_features, av_next_features: ``(N, F)`` the AV's situation before and after the step
            (:func:`rift_env.av_context.av_features`, the input of the adversarial methods' feasibility
            value); ``(N, 0)`` in transitions built without them.
        av_distance, av_next_distance: ``(N,)`` centre distance from the CBV to the AV before and after
            the step [m] (``inf`` where unknown or the CBV has left).
        av_collision: ``(N,)`` bool, the CBV hit the AV in the step.
        av_gap, av_next_gap: ``(N,)`` the AV's smallest box gap to any vehicle before and after the
            step [m] (``inf`` where unknown).

    The ``av_*`` fields (:mod:`rift_env.av_context`) default to those empty / ``inf`` / False values.
    """

    hidden: torch.Tensor
    candidate_mask: torch.Tensor
    old_logits: torch.Tensor
    returns: torch.Tensor
    advantages: torch.Tensor
    executed: torch.Tensor
    env_reward: torch.Tensor
    done: torch.Tensor
    terminated: torch.Tensor
    collision: torch.Tensor
    offroad: torch.Tensor
    teacher_speed: torch.Tensor
    candidate_speed: torch.Tensor
    track: torch.Tensor
    behaviour_logp: torch.Tensor
    bootstrap_state: torch.Tensor
    bootstrap: torch.Tensor
    observations: PlannerBatch | None = None
    av_features: torch.Tensor | None = None
    av_next_features: torch.Tensor | None = None
    av_distance: torch.Tensor | None = None
    av_next_distance: torch.Tensor | None = None
    av_collision: torch.Tensor | None = None
    av_gap: torch.Tensor | None = None
    av_next_gap: torch.Tensor | None = None

    def __post_init__(self) -> None:
        for name, value in av_defaults(self.hidden.shape[0]).items():
            if getattr(self, name) is None:
                setattr(self, name, value)

    def __len__(self) -> int:
        return self.hidden.shape[0]

    @property
    def has_av_context(self) -> bool:
        """Whether the ``av_*`` fields were recorded (transitions collected before them have none)."""
        assert self.av_features is not None  # filled in by __post_init__
        return self.av_features.shape[1] > 0

    def index(self, idx) -> Transitions:
        """Rows ``idx`` of the transitions (a slice, an index tensor or a list)."""
        values = {f.name: getattr(self, f.name)[idx] for f in fields(self) if f.name != "observations"}
        return Transitions(**values, observations=None if self.observations is None else self.observations.index(idx))

    @property
    def executed_returns(self) -> torch.Tensor:
        """``(N,)`` forward-simulation return of the executed candidate."""
        return self.returns.gather(1, self.executed[:, None]).squeeze(1)


def av_defaults(n: int) -> dict[str, torch.Tensor]:
    """The ``av_*`` fields of ``n`` transitions without an AV context: empty features, infinite (unknown)
    distances and gaps, no collision."""
    unknown = torch.full((n,), float("inf"))
    return {"av_features": torch.zeros(n, 0), "av_next_features": torch.zeros(n, 0), "av_distance": unknown,
            "av_next_distance": unknown.clone(), "av_collision": torch.zeros(n, dtype=torch.bool), "av_gap": unknown.clone(),
            "av_next_gap": unknown.clone()}


AV_FIELDS = tuple(av_defaults(0))


TRANSITIONS_KIND = "transitions"


LEGACY_FIELDS = ("behaviour_logp", "bootstrap_state", "bootstrap")
"""Fields that transitions saved before they existed lack; :func:`load_transitions` fills them as the
collection of that time made them: greedy choices (behaviour log-probability 0) and no bootstrap state
(GAE then falls back to the value of the last stored state)."""




def save_transitions(path: str | Path, data: Transitions) -> None:
    """Write ``data`` as a checksummed tensor file (:mod:`rift_agents.run_state`), atomically; the
    stored observations, when there are any, as ``observations/<field>``."""
    tensors = {f.name: getattr(data, f.name) for f in fields(Transitions) if f.name != "observations"}
    if data.observations is not None:
        tensors.update({f"observations/{f.name}": getattr(data.observations, f.name)
                        for f in fields(PlannerBatch)})
    save_tensor_file(path, TRANSITIONS_KIND, {"steps": len(data)}, tensors)


def load_transitions(path: str | Path) -> Transitions:
    """Read transitions written by :func:`save_transitions` (checksum verified, nothing unpickled).

    Raises:
        FileNotFoundError: no such file.
        CorruptFileError: (a ``ValueError``) the file is damaged, modified or holds other data.
    """
    meta, tensors = load_tensor_file(path, TRANSITIONS_KIND)
    names = [f.name for f in fields(Transitions) if f.name != "observations"]
    observation_names = [f"observations/{f.name}" for f in fields(PlannerBatch)]
    has_observations = any(k.startswith("observations/") for k in tensors)
    steps = meta.get("steps")
    if isinstance(steps, int) and "hidden" in tensors and tensors["hidden"].shape[:1] == (steps,):
        legacy = {"behaviour_logp": torch.zeros(steps), "bootstrap": torch.zeros(steps, dtype=torch.bool),
                  "bootstrap_state": torch.zeros(steps, tensors["hidden"].shape[-1])}
        legacy.update(av_defaults(steps))
        for k in LEGACY_FIELDS + AV_FIELDS:
            tensors.setdefault(k, legacy[k])
    missing = [k for k in names + (observation_names if has_observations else []) if k not in tensors]
    if missing or any(tensors[k].shape[:1] != (meta.get("steps"),) for k in names if k in tensors):
        raise CorruptFileError(f"{path} does not hold complete transitions of {meta.get('steps')} steps "
                               f"(missing {missing})")
    observations = None
    if has_observations:
        observations = PlannerBatch(**{k.removeprefix("observations/"): tensors[k] for k in observation_names})
    return Transitions(**{k: tensors[k] for k in names}, observations=observations)
