"""Learned AVs under test (docs/av_zoo.md), each usable as ``av_policy=``.

:class:`PlannerAV` is the planner (:class:`rift_agents.PlutoPolicy`) trained apart from the CBV
planner, on demonstrations of the AV's rule-based planner on AV routes
(``examples/collect_demos.py --demonstrators av``); the bundled one is :data:`BUNDLED_PLANNER_AV`.

:class:`PPOAV` is a Stable-Baselines3 PPO policy trained on the AV-training view
(``RIFT-<Scenario>-AV-v0``, ``examples/train_av_sb3.py --export``) that drives from the AV's
observation: it picks one target speed of the lattice candidates on the lane path along its route
(:class:`rift_env.wrappers.TargetSpeedActions`) and returns that candidate as a trajectory action.
The bundled one (:data:`BUNDLED_PPO_AV`) was trained on the Intersection.

A bundle is a ``torch.save`` file of tensors, strings and numbers only, read back with
``torch.load(weights_only=True)``: the policy network's ``state_dict``, the frozen observation
normalisation (Stable-Baselines3's ``VecNormalize`` statistics, which ``VecNormalize.save`` would
pickle), the observation entries and sizes the policy reads, and the training record.
"""

from __future__ import annotations

import dataclasses
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch

from rift_agents.agent import PlannerAgent
from rift_agents.planner.model import PlutoPolicy
from rift_env.candidates import LatticeGenerator
from rift_env.config import make_config
from rift_env.features.observation import nested_observation_space, observation_space
from rift_env.io import atomic_path

PPO_AV_FORMAT = "rift-sb3-ppo-av/1"
"""The ``format`` entry of a PPO AV bundle."""
BUNDLED_PPO_AV = Path(__file__).parent / "checkpoints" / "ppo_av_intersection.pt"
"""The bundled PPO AV (docs/av_zoo.md has its card)."""
AGENT_SET_PPO_AV = Path(__file__).parent / "checkpoints" / "ppo_av_intersection_agent_set.pt"
"""A PPO AV with the agent-set encoder (docs/av_training.md): its stochastic policy,
``PPOAV(AGENT_SET_PPO_AV, sample=True)``, reaches the goal of the AV-training view more often than a
random one; its deterministic one less often."""
BUNDLED_PLANNER_AV = Path(__file__).parent / "checkpoints" / "pluto_av_intersection.pt"
"""The bundled planner AV (docs/av_zoo.md has its card)."""
LATTICE_FIELDS = ("n_lon", "max_reference_lines", "dt")
"""EnvConfig fields that fix the candidates a target-speed action stands for."""
TRUNCATIONS = {
    "agent_history": lambda x, shape: x[:shape[0], x.shape[1] - shape[1]:],
    "agent_history_mask": lambda x, shape: x[:shape[0], x.shape[1] - shape[1]:],
    "agent_mask": lambda x, shape: x[:shape[0]],
    "agent_category": lambda x, shape: x[:shape[0]],
    "reference_lines": lambda x, shape: x[:, :shape[1]],
    "reference_line_points_mask": lambda x, shape: x[:, :shape[1]],
}
"""How a larger observation entry is cut to the sizes a policy was trained on: the nearest agents
(rows are sorted by distance), their latest frames (the last columns), the first points of each
reference line (``reference_line_spacing`` apart from the vehicle on; where the policy was trained on
a spacing ``k`` times the env's, every ``k``-th point first, :func:`line_stride`). Exact for the agents;
for the reference lines exact at the same spacing unless two lines that part only beyond the shorter
length were merged at training sizes (``reference_line_merge_distance``), where the larger observation
keeps both; at ``k`` > 1 exact on straight stretches, and on curves ``k`` chords of one spacing stand
for one chord of ``k`` spacings (a few centimetres apart on the Intersection's turns)."""
LINE_ENTRIES = ("reference_lines", "reference_line_points_mask")
"""The observation entries sampled along the reference lines."""


def line_stride(obs: dict[str, np.ndarray], trained_spacing: float) -> int:
    """How many of the observation's reference-line points make one point at ``trained_spacing`` [m]:
    the ratio to the env's spacing, read from the observation itself (its lines are sampled equidistant
    in chord length, so the first two points of a line are one spacing apart); 1 when no line has two
    points.

    Raises:
        ValueError: the training spacing is not a whole multiple of the env's.
    """
    lines, valid = np.asarray(obs["reference_lines"]), np.asarray(obs["reference_line_points_mask"]) > 0
    for r in range(lines.shape[0]):
        if valid[r, :2].all():
            spacing = float(np.linalg.norm(lines[r, 1, :2] - lines[r, 0, :2]))
            ratio = trained_spacing / spacing if spacing > 0 else 0.0
            k = round(ratio)
            if k < 1 or abs(ratio - k) > 1e-3 * ratio:
                raise ValueError(f"PPOAV: the policy was trained on reference-line points {trained_spacing} m "
                                 f"apart, the env's are {spacing:.4g} m apart; build the env with "
                                 f"reference_line_spacing={trained_spacing} or a whole fraction of it")
            return k
    return 1


@dataclass(frozen=True)
class PPOAVBundle:
    """What a PPO AV bundle holds (see the module docstring).

    Attributes:
        state_dict: the Stable-Baselines3 ``MultiInputActorCriticPolicy``'s parameters.
        net_arch: its ``net_arch`` (hidden sizes of the policy and value MLPs).
        observation_keys: the observation entries the policy reads (in the flat layout).
        env_fields: the :class:`~rift_env.config.EnvConfig` fields of the training env that shape
            those entries and the candidates (observation sizes, ``n_lon``, ...), JSON values.
        speed_limit: the training scenario's speed limit [m/s], which sets the target speeds.
        obs_mean: per entry, the running mean of the observation normalisation (None: no normalisation).
        obs_var: per entry, its running variance.
        clip_obs: the normalised observation's bound.
        epsilon: added to the variance before its square root.
        record: how it was trained and evaluated (JSON values).
        encoder: the features extractor, ``"mlp"`` (Stable-Baselines3's flattening) or a name of
            :data:`rift_agents.av_encoders.ENCODERS`.
    """

    state_dict: dict[str, torch.Tensor]
    net_arch: tuple[int, ...]
    observation_keys: tuple[str, ...]
    env_fields: dict[str, Any]
    speed_limit: float
    obs_mean: dict[str, np.ndarray] | None = None
    obs_var: dict[str, np.ndarray] | None = None
    clip_obs: float = 10.0
    epsilon: float = 1e-8
    record: dict[str, Any] = field(default_factory=dict)
    encoder: str = "mlp"

    def __post_init__(self) -> None:
        from rift_agents.av_encoders import ENCODERS

        if self.encoder != "mlp" and self.encoder not in ENCODERS:
            raise ValueError(f"unknown encoder {self.encoder!r}; a bundle's is 'mlp' or one of {sorted(ENCODERS)}")
        if not self.observation_keys:
            raise ValueError("a PPO AV needs at least one observation entry")
        missing = [k for k in LATTICE_FIELDS if k not in self.env_fields]
        if missing:
            raise ValueError(f"env_fields must hold {list(LATTICE_FIELDS)}; missing {missing}")
        if (self.obs_mean is None) != (self.obs_var is None):
            raise ValueError("obs_mean and obs_var go together")
        if self.obs_mean is not None and set(self.obs_mean) != set(self.observation_keys):
            raise ValueError(f"the normalisation covers {sorted(self.obs_mean)}, the policy reads "
                             f"{sorted(self.observation_keys)}")


def save_ppo_av(path: str | Path, bundle: PPOAVBundle) -> None:
    """Write ``bundle`` to ``path`` atomically (readable with ``torch.load(weights_only=True)``)."""
    stats = None if bundle.obs_mean is None else {
        "mean": {k: torch.as_tensor(np.asarray(v, np.float64)) for k, v in bundle.obs_mean.items()},
        "var": {k: torch.as_tensor(np.asarray(v, np.float64)) for k, v in cast(dict, bundle.obs_var).items()}}
    payload = {"format": PPO_AV_FORMAT, "state_dict": {k: v.detach().cpu() for k, v in bundle.state_dict.items()},
               "net_arch": list(bundle.net_arch), "observation_keys": list(bundle.observation_keys),
               "env_fields": dict(bundle.env_fields), "speed_limit": float(bundle.speed_limit),
               "normalisation": stats, "clip_obs": float(bundle.clip_obs), "epsilon": float(bundle.epsilon),
               "record": bundle.record, "encoder": bundle.encoder}
    with atomic_path(path) as temporary:
        torch.save(payload, temporary)


def load_ppo_av(path: str | Path) -> PPOAVBundle:
    """Read a bundle written by :func:`save_ppo_av` (``weights_only``: no code runs).

    Raises:
        ValueError: for a file of another format.
    """
    payload = torch.load(Path(path), map_location="cpu", weights_only=True)
    if not isinstance(payload, dict) or payload.get("format") != PPO_AV_FORMAT:
        raise ValueError(f"{path} is not a PPO AV bundle (format {PPO_AV_FORMAT!r})")
    stats = payload["normalisation"]
    return PPOAVBundle(
        state_dict=payload["state_dict"], net_arch=tuple(payload["net_arch"]),
        observation_keys=tuple(payload["observation_keys"]), env_fields=payload["env_fields"],
        speed_limit=payload["speed_limit"],
        obs_mean=None if stats is None else {k: v.numpy() for k, v in stats["mean"].items()},
        obs_var=None if stats is None else {k: v.numpy() for k, v in stats["var"].items()},
        clip_obs=payload["clip_obs"], epsilon=payload["epsilon"], record=payload["record"],
        encoder=payload.get("encoder", "mlp"))  # bundles written before the encoder was recorded: SB3 flattening


def bundle_observation_space(bundle: PPOAVBundle):
    """The flat-layout ``Dict`` space of the bundle's observation entries."""
    from gymnasium import spaces

    cfg = make_config(**{**bundle.env_fields, "observation_layout": "flat", "action_type": "candidates"})
    full = cast(spaces.Dict, observation_space(cfg))
    return spaces.Dict({k: full[k] for k in bundle.observation_keys})


def build_policy(bundle: PPOAVBundle):
    """The Stable-Baselines3 policy of ``bundle`` with its parameters loaded, in evaluation mode."""
    from gymnasium import spaces
    from stable_baselines3.common.policies import MultiInputActorCriticPolicy

    from rift_agents.av_encoders import policy_kwargs

    policy = MultiInputActorCriticPolicy(bundle_observation_space(bundle), spaces.Discrete(bundle.env_fields["n_lon"]),
                                         lr_schedule=lambda _: 0.0,
                                         **policy_kwargs(bundle.encoder, bundle.net_arch, bundle.env_fields))
    policy.load_state_dict(bundle.state_dict)
    policy.set_training_mode(False)
    return policy


class PPOAV:
    """A PPO AV (see the module docstring) as an ``av_policy``: nested observation in, trajectory
    ``(horizon, 2)`` in the AV's frame out.

    Args:
        path: a bundle (:func:`save_ppo_av`); None: :data:`BUNDLED_PPO_AV`.
        horizon: points of the returned trajectory (the env's ``trajectory_length``).
        sample: draw each target speed from the policy's distribution (PPO's stochastic policy, as it
            collected its training episodes) instead of taking the most probable one.
        seed: seed of the generator the draws come from (``sample=True``); the same seed and the same
            observations give the same actions.
        seeding: ``"sequence"``: one generator, drawn from call after call (the draws depend on the
            order of the calls); ``"observation"``: each draw from a generator seeded with ``seed`` and
            the observation itself, so that an observation always gets the same action, whatever was
            drawn before and in whichever worker process (what an evaluation over many episodes needs).

    Raises:
        ValueError: at a call, when an observation entry the policy reads has another shape than at
            training (the message names the EnvConfig fields to set).
    """

    def __init__(self, path: str | Path | None = None, horizon: int = 80, sample: bool = False,
                 seed: int | None = None, seeding: str = "sequence") -> None:
        if seeding not in ("sequence", "observation"):
            raise ValueError(f"seeding must be 'sequence' or 'observation', got {seeding!r}")
        self.sample, self.seed, self.seeding = sample, seed, seeding
        self.rng = np.random.default_rng(seed)
        self.bundle = load_ppo_av(BUNDLED_PPO_AV if path is None else path)
        self.policy = build_policy(self.bundle)
        self.nested = nested_observation_space(make_config(**self.bundle.env_fields))
        fields = self.bundle.env_fields
        self.lattice = LatticeGenerator(n_lon=fields["n_lon"], horizon=horizon, dt=fields["dt"],
                                        speed_limit=self.bundle.speed_limit, max_lines=fields["max_reference_lines"])

    def features(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The policy's input: the bundle's entries of the nested ``obs``, cut to the training sizes
        where the env's are larger (:data:`TRUNCATIONS`), flattened and normalised."""
        out = {}
        stride = (line_stride(obs, float(self.bundle.env_fields.get("reference_line_spacing", 1.0)))
                  if any(k in LINE_ENTRIES for k in self.bundle.observation_keys) else 1)
        for k in self.bundle.observation_keys:
            x = np.asarray(obs[k], np.float32)
            if k in LINE_ENTRIES and stride > 1:
                x = x[:, ::stride]
            shape = cast("tuple[int, ...]", self.nested[k].shape)
            if x.shape != shape and k in TRUNCATIONS and x.ndim == len(shape) \
                    and all(a >= b for a, b in zip(x.shape, shape, strict=True)):
                x = TRUNCATIONS[k](x, shape)
            if x.shape != shape:
                sizes = {f: v for f, v in self.bundle.env_fields.items() if f not in LATTICE_FIELDS}
                raise ValueError(f"PPOAV: observation entry {k!r} has shape {x.shape}, the policy was trained on "
                                 f"{shape}; build the env with {sizes} or larger agent, history and reference-line "
                                 "sizes")
            x = x.reshape(-1)
            if self.bundle.obs_mean is not None:
                mean, var = self.bundle.obs_mean[k], cast(dict, self.bundle.obs_var)[k]  # set with obs_mean
                x = np.clip((x - mean) / np.sqrt(var + self.bundle.epsilon),
                            -self.bundle.clip_obs, self.bundle.clip_obs).astype(np.float32)
            out[k] = x
        return out

    def action_probabilities(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """The policy's probability of each target-speed action for ``obs``, shape ``(n_lon,)``."""
        return self._probabilities(self.features(obs))

    def _probabilities(self, features: dict[str, np.ndarray]) -> np.ndarray:
        tensor, _ = self.policy.obs_to_tensor(features)
        with torch.no_grad():
            probs = self.policy.get_distribution(tensor).distribution.probs
        return probs.reshape(-1).double().numpy()

    def target_speed_index(self, obs: dict[str, np.ndarray]) -> int:
        """The target-speed action for ``obs``: the most probable one, or with ``sample=True`` one drawn
        from :meth:`action_probabilities`."""
        features = self.features(obs)
        probs = self._probabilities(features)
        if not self.sample:
            return int(np.argmax(probs))
        rng = self.rng
        if self.seeding == "observation":
            digest = zlib.crc32(b"".join(features[k].tobytes() for k in self.bundle.observation_keys))
            rng = np.random.default_rng([0 if self.seed is None else self.seed, digest])
        return int(rng.choice(len(probs), p=probs / probs.sum()))

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """The trajectory ``(horizon, 2)`` in the AV's frame: the lattice candidate of reference line 0 at
        the policy's target speed."""
        return self.lattice.candidate(obs, 0, self.target_speed_index(obs))  # line 0, k-th target speed


class AgentSetPPOAV(PPOAV):
    """The bundled agent-set PPO AV (:data:`AGENT_SET_PPO_AV`) as its stochastic policy, the form that
    beats the random policy (docs/av_zoo.md), each draw seeded by the observation: an import path for
    ``--av`` and ``av_policy=`` (``"rift_agents.avs:AgentSetPPOAV"``).

    Args:
        horizon: points of the returned trajectory.
        seed: seed of the draws (with each observation).
    """

    def __init__(self, horizon: int = 80, seed: int = 0) -> None:
        super().__init__(AGENT_SET_PPO_AV, horizon=horizon, sample=True, seed=seed, seeding="observation")


class PlannerAV(PlannerAgent):
    """A planner AV (see the module docstring): the greedy candidate of a planner checkpoint trained on
    the AV's demonstrations, as a trajectory action.

    Args:
        path: a planner checkpoint (:meth:`rift_agents.PlutoPolicy.save`); None: :data:`BUNDLED_PLANNER_AV`.
        decoding: None (the checkpoint's) or a decoding of :class:`rift_agents.PlannerConfig`
            (``"anchored"`` starts every plan at the AV's own speed).
    """

    def __init__(self, path: str | Path | None = None, decoding: str | None = None) -> None:
        policy = PlutoPolicy.load(BUNDLED_PLANNER_AV if path is None else path)
        if decoding is not None and decoding != policy.config.decoding:
            state = policy.state_dict()
            policy = PlutoPolicy(dataclasses.replace(policy.config, decoding=decoding))
            policy.load_state_dict(state)
        super().__init__(policy)


def bundle_from_sb3(model, normalizer, observation_keys: tuple[str, ...], env_fields: dict[str, Any],
                    speed_limit: float, record: dict[str, Any]) -> PPOAVBundle:
    """The bundle of a trained Stable-Baselines3 PPO ``model`` with its ``VecNormalize`` (or None).

    Raises:
        ValueError: the model's features extractor is neither Stable-Baselines3's ``CombinedExtractor``
            nor one of :data:`rift_agents.av_encoders.ENCODERS`, or its policy and value MLPs differ.
    """
    from stable_baselines3.common.torch_layers import CombinedExtractor

    from rift_agents.av_encoders import ENCODERS

    extractor = type(model.policy.features_extractor)
    names = [name for name, cls in ENCODERS.items() if cls is extractor]
    if not names and extractor is not CombinedExtractor:
        raise ValueError(f"PPOAV cannot rebuild the features extractor {extractor.__name__}")
    net_arch = model.policy.net_arch
    if isinstance(net_arch, dict):
        if net_arch.get("pi") != net_arch.get("vf"):
            raise ValueError(f"PPOAV supports one net_arch for the policy and the value, got {net_arch}")
        net_arch = net_arch["pi"]
    mean = var = None
    clip_obs, epsilon = 10.0, 1e-8
    if normalizer is not None:
        mean = {k: np.asarray(normalizer.obs_rms[k].mean) for k in observation_keys}
        var = {k: np.asarray(normalizer.obs_rms[k].var) for k in observation_keys}
        clip_obs, epsilon = float(normalizer.clip_obs), float(normalizer.epsilon)
    return PPOAVBundle(state_dict=dict(model.policy.state_dict()), net_arch=tuple(net_arch),
                       observation_keys=tuple(observation_keys), env_fields=dict(env_fields),
                       speed_limit=float(speed_limit), obs_mean=mean, obs_var=var, clip_obs=clip_obs,
                       epsilon=epsilon, record=record, encoder=names[0] if names else "mlp")


__all__ = ["AGENT_SET_PPO_AV", "BUNDLED_PLANNER_AV", "BUNDLED_PPO_AV", "PPOAV", "PlannerAV", "PPOAVBundle", "bundle_from_sb3", "build_policy", "load_ppo_av", "save_ppo_av"]
