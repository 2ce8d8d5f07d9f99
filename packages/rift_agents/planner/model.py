"""The Pluto-style planner: a generation part (scene encoder, reference-line decoder, trajectory head)
and a separable scoring head (SPEC section 10).

``PlutoPolicy(batch)`` returns a :class:`PlannerOutput`: ``R x M`` candidate trajectories (``R``
reference lines x ``M`` longitudinal modes, 80 x [x, y, cos, sin, vx, vy] in the vehicle frame) and one
logit per candidate; the policy is the softmax over the valid candidates. Fine-tuning can freeze
:attr:`PlutoPolicy.generator` and train :attr:`PlutoPolicy.scorer` on cached ``hidden`` states.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn

from rift_agents.planner.batch import PlannerBatch
from rift_agents.planner.config import PlannerConfig
from rift_agents.planner.decoding import (
    KINEMATIC_CHANNELS,
    PATH_CHANNELS,
    anchor_speed,
    decode_kinematic,
    decode_path,
)
from rift_agents.planner.layers import AgentEncoder, DecoderLayer, FourierEmbedding, PointNet, StateEncoder
from rift_agents.run_state import CorruptFileError, canonical_json, read_torch_file, tensors_sha256
from rift_env.io import atomic_path

MAP_POINT_FEATURES = 9
LINE_POINT_FEATURES = 6
TRAJECTORY_CHANNELS = 6
DEFAULT_PRETRAINED = "scenarios"
"""The bundled checkpoint that :meth:`PlutoPolicy.from_pretrained` loads by default: the planner trained
on demonstrations of all five built-in scenarios, anchored decoding (``pluto_scenarios.pt``; docs/planner.md).
``"intersection"`` (``pluto_intersection.pt``) is the earlier planner trained on the Intersection alone."""


@dataclass
class PlannerOutput:
    """Planner outputs for a batch of ``B`` vehicles.

    Attributes:
        trajectories: ``(B, R, M, T, 6)`` x, y, cos, sin, vx, vy in the vehicle frame.
        logits: ``(B, R * M)`` scores, ``-inf`` for candidates of padded reference lines.
        candidate_mask: ``(B, R * M)`` bool, True for candidates of real lines.
        hidden: ``(B, R, M, D)`` decoder states the scoring head reads.
    """

    trajectories: torch.Tensor
    logits: torch.Tensor
    candidate_mask: torch.Tensor
    hidden: torch.Tensor

    @property
    def probabilities(self) -> torch.Tensor:
        """``(B, R * M)`` softmax of the logits (0 for masked candidates)."""
        return torch.softmax(self.logits, dim=-1)


def heading_of(cos_sin: torch.Tensor) -> torch.Tensor:
    """Heading [rad] of a ``(..., 2)`` cos/sin pair."""
    return torch.atan2(cos_sin[..., 1], cos_sin[..., 0])


def _checkpoint_sha256(config: dict, extra: dict, state_dict: dict[str, torch.Tensor], base: dict | None = None) -> str:
    """The checksum of a planner checkpoint (:meth:`PlutoPolicy.save`; ``base``: the bundled planner that
    a checkpoint of changed tensors only was saved against)."""
    header = {"config": config, "extra": extra} if base is None else {"config": config, "extra": extra, "base": base}
    return tensors_sha256(canonical_json(header), state_dict)


def _weights_sha256(state_dict: dict[str, torch.Tensor]) -> str:
    """The checksum of a planner's weights alone (what a checkpoint saved with ``base`` was saved against)."""
    return tensors_sha256("", state_dict)


class Generator(nn.Module):
    """Scene encoder, reference-line decoder and trajectory head."""

    def __init__(self, cfg: PlannerConfig) -> None:
        super().__init__()
        d = cfg.dim
        self.cfg = cfg
        self.pose = FourierEmbedding(3, d, cfg.fourier_frequencies)
        self.agents = AgentEncoder(d)
        self.map = PointNet(MAP_POINT_FEATURES, d)
        if cfg.state_encoder == "fourier":
            self.state: nn.Module = StateEncoder(3, d, cfg.fourier_frequencies)
        else:
            self.state = nn.Sequential(nn.Linear(3, d), nn.ReLU(), nn.Linear(d, d))
        layer = nn.TransformerEncoderLayer(d, cfg.heads, 4 * d, cfg.dropout, batch_first=True, norm_first=True)
        self.encoder = nn.TransformerEncoder(layer, cfg.encoder_layers, enable_nested_tensor=False)
        self.encoder_norm = nn.LayerNorm(d)
        self.lines = PointNet(LINE_POINT_FEATURES, d)
        self.lon = nn.Parameter(torch.randn(cfg.n_lon, d) * 0.02)
        self.query = nn.Linear(2 * d, d)
        self.decoder = nn.ModuleList(DecoderLayer(d, cfg.heads, cfg.dropout, cfg.n_lon)
                                     for _ in range(cfg.decoder_layers))
        self.decoder_norm = nn.LayerNorm(d)
        head_channels = {"absolute": TRAJECTORY_CHANNELS, "anchored": TRAJECTORY_CHANNELS, "path": PATH_CHANNELS, "kinematic": KINEMATIC_CHANNELS}[cfg.decoding]
        self.trajectory = nn.Sequential(nn.Linear(d, 2 * d), nn.ReLU(), nn.Linear(2 * d, cfg.horizon * head_channels))
        # x, y [m], cos, sin, vx, vy [m/s]: the head's unit outputs scaled to the quantities' ranges
        self.register_buffer("output_scale", torch.tensor([20.0, 20.0, 1.0, 1.0, 10.0, 10.0]), persistent=False)

    def encode(self, batch: PlannerBatch) -> tuple[torch.Tensor, torch.Tensor]:
        """Scene tokens ``(B, S, D)`` and their validity ``(B, S)``."""
        memory, valid, _ = self._encode(batch, batch.current_state.new_zeros(batch.current_state.shape[0], 0, 3))
        return memory, valid

    def _encode(self, batch: PlannerBatch, extra_poses: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """:meth:`encode`, and the pose embeddings ``(B, K, D)`` of ``extra_poses`` ``(B, K, 3)`` (x, y,
        heading): the poses of all token types (neighbours, lane segments, the planning vehicle, the
        extra ones) go through one call of the pose embedding."""
        # neighbours (rows 1..): their history; the planning vehicle's own history is not used
        hist = batch.agent_history[:, 1:]
        hmask = batch.agent_history_mask[:, 1:] & batch.agent_mask[:, 1:, None]
        amask = batch.agent_mask[:, 1:]
        now = hist[:, :, -1]
        agent_tok = self.agents(hist * hmask[..., None], hmask, batch.agent_category[:, 1:])
        agent_pose = torch.stack([now[..., 0], now[..., 1], heading_of(now[..., 2:4])], -1)
        # lane segments: points relative to the segment centre, direction, attributes
        pts = batch.map * batch.map_mask[:, :, None, None]
        centre = pts[..., :2].mean(dim=2, keepdim=True)
        direction = torch.diff(pts[..., :2], dim=2, append=pts[..., -1:, :2] + (pts[..., -1:, :2] - pts[..., -2:-1, :2]))
        feats = torch.cat([pts[..., :2] - centre, direction, pts[..., 2:4], pts[..., 4:5], pts[..., 5:6],
                           pts[..., 6:7] / 10.0], dim=-1)
        point_mask = batch.map_mask[:, :, None].expand(feats.shape[:3])
        mid = pts[:, :, pts.shape[2] // 2]
        map_tok = self.map(feats, point_mask)
        map_pose = torch.stack([centre[:, :, 0, 0], centre[:, :, 0, 1], heading_of(mid[..., 2:4])], -1)
        # the poses of every token type in one call; the planning vehicle's is the frame's origin
        sizes = [agent_pose.shape[1], map_pose.shape[1], 1, extra_poses.shape[1]]
        poses = self.pose(torch.cat([agent_pose, map_pose, map_pose.new_zeros(map_pose.shape[0], 1, 3), extra_poses],
                                    dim=1))
        agent_pose, map_pose, ego_pose, extra = poses.split(sizes, dim=1)
        agent_tok = agent_tok + agent_pose
        map_tok = map_tok + map_pose
        # the planning vehicle's current state (parts hidden at random while training)
        state = batch.current_state[:, :3]
        keep = torch.ones_like(state, dtype=torch.bool)
        if self.training and self.cfg.state_dropout > 0:
            keep = torch.rand_like(state) >= self.cfg.state_dropout
        if self.cfg.state_encoder == "fourier":
            ego_tok = self.state(state, keep)
        else:
            ego_tok = self.state(state * keep)
        ego_tok = ego_tok + ego_pose[:, 0]
        tokens = torch.cat([ego_tok[:, None], agent_tok, map_tok], dim=1)
        valid = torch.cat([torch.ones_like(amask[:, :1]), amask, batch.map_mask], dim=1)
        tokens = tokens * valid[..., None]
        memory = self.encoder_norm(self.encoder(tokens, src_key_padding_mask=~valid))
        return memory, valid, extra

    def forward(self, batch: PlannerBatch) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(hidden (B, R, M, D), trajectories (B, R, M, T, 6), candidate_mask (B, R*M))``."""
        cfg = self.cfg
        lines = batch.reference_lines * batch.reference_line_points_mask[..., None]
        start = lines[:, :, :1]
        memory, valid, line_pose = self._encode(
            batch, torch.stack([start[:, :, 0, 0], start[:, :, 0, 1], heading_of(start[:, :, 0, 2:4])], -1))
        direction = torch.diff(lines[..., :2], dim=2, append=lines[..., -1:, :2])
        feats = torch.cat([lines[..., :2] - start[..., :2], direction, lines[..., 2:4]], dim=-1)
        lateral = self.lines(feats, batch.reference_line_points_mask) + line_pose
        b, r = lateral.shape[:2]
        line_mask = batch.reference_lines_mask
        lateral = lateral * line_mask[..., None]
        q = self.query(torch.cat([lateral[:, :, None].expand(b, r, cfg.n_lon, -1),
                                  self.lon[None, None].expand(b, r, -1, -1)], dim=-1))  # [B, R, M, D]
        for layer in self.decoder:
            q = layer(q, line_mask, memory, valid)
        hidden = self.decoder_norm(q)
        if cfg.decoding == "kinematic":
            raw = self.trajectory(hidden).reshape(b, r, cfg.n_lon, cfg.horizon, KINEMATIC_CHANNELS)
            traj = decode_kinematic(raw, batch.current_state[:, 0, None, None])
        elif cfg.decoding == "path":
            raw = self.trajectory(hidden).reshape(b, r, cfg.n_lon, cfg.horizon, PATH_CHANNELS)
            traj = decode_path(raw, batch.current_state[:, 0, None, None])
        else:
            traj = self.trajectory(hidden).reshape(b, r, cfg.n_lon, cfg.horizon, TRAJECTORY_CHANNELS) * self.output_scale
            if cfg.decoding == "anchored":
                traj = anchor_speed(traj, batch.current_state[:, 0, None, None])
        candidate_mask = line_mask[:, :, None].expand(b, r, cfg.n_lon).reshape(b, r * cfg.n_lon)
        return hidden, traj, candidate_mask


class ScoringHead(nn.Module):
    """One logit per candidate from its decoder state."""

    def __init__(self, cfg: PlannerConfig) -> None:
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(cfg.dim, cfg.dim), nn.ReLU(), nn.Linear(cfg.dim, 1))

    def forward(self, hidden: torch.Tensor, candidate_mask: torch.Tensor) -> torch.Tensor:
        """``(B, R, M, D)`` -> ``(B, R*M)`` logits, ``-inf`` where masked (rows with no valid
        candidate keep their raw scores so that the softmax stays finite)."""
        raw = self.mlp(hidden).flatten(1)  # [B, R*M]
        any_valid = candidate_mask.any(dim=1, keepdim=True)
        return torch.where(candidate_mask | ~any_valid, raw, torch.full_like(raw, float("-inf")))


class PlutoPolicy(nn.Module):
    """Pluto-style planner with a separable scoring head.

    Args:
        config: sizes (:class:`~rift_agents.planner.config.PlannerConfig`).
    """

    checkpoint_extra: dict
    """The ``extra`` data of the checkpoint the planner was loaded from (set by :meth:`load`)."""

    def __init__(self, config: PlannerConfig | None = None) -> None:
        super().__init__()
        self.config = config or PlannerConfig()
        self.generator = Generator(self.config)
        self.scorer = ScoringHead(self.config)

    def forward(self, batch: PlannerBatch) -> PlannerOutput:
        """The planner's outputs for a batch: candidates, their scores, mask and decoder states."""
        hidden, traj, mask = self.generator(batch)
        return PlannerOutput(trajectories=traj, logits=self.scorer(hidden, mask), candidate_mask=mask, hidden=hidden)

    def score(self, hidden: torch.Tensor, candidate_mask: torch.Tensor) -> torch.Tensor:
        """Logits from cached generator states (fine-tuning of the scoring head only)."""
        return self.scorer(hidden, candidate_mask)

    @staticmethod
    def select(output: PlannerOutput, deterministic: bool = True,
               generator: torch.Generator | None = None) -> torch.Tensor:
        """Index ``(B,)`` of the executed candidate: the highest-scoring one, or sampled."""
        if deterministic:
            return output.logits.argmax(dim=-1)
        return torch.multinomial(output.probabilities, 1, generator=generator).squeeze(-1)

    @staticmethod
    def gather(output: PlannerOutput, index: torch.Tensor) -> torch.Tensor:
        """Trajectories ``(B, T, 6)`` of the candidates ``index`` ``(B,)``."""
        b = output.trajectories.shape[0]
        flat = output.trajectories.reshape(b, -1, *output.trajectories.shape[-2:])
        return flat[torch.arange(b), index]

    # --- checkpoints ------------------------------------------------------------------------------
    def save(self, path: str | Path, extra: dict | None = None, *, base: str | None = None) -> None:
        """Save weights, config and ``extra`` metadata (JSON values) to ``path``, atomically, with a
        SHA-256 checksum over the config and ``extra`` (canonical JSON) and every tensor (name, dtype,
        shape and bytes, in name order) that :meth:`load` verifies.

        Args:
            path: the file.
            extra: JSON metadata.
            base: the name of a bundled planner (:meth:`from_pretrained`) that this one was fine-tuned
                from: only the tensors that differ from it are saved, with the checksum of its weights
                (a fine-tuned scoring head: 17 kB instead of 1.9 MB); :meth:`load` rebuilds the planner
                from the bundled one and refuses it if the bundled weights have changed since.

        Raises:
            TypeError: ``extra`` holds values that are not JSON values.
            ValueError: ``base`` names a planner whose tensors do not have this planner's names and shapes.
        """
        config, extra = self.config.to_dict(), dict(extra or {})
        state_dict = self.state_dict()
        base_info = None
        if base is not None:
            reference = PlutoPolicy.from_pretrained(base).state_dict()
            if {k: v.shape for k, v in reference.items()} != {k: v.shape for k, v in state_dict.items()}:
                raise ValueError(f"base={base!r}: the bundled planner's tensors differ from this planner's in "
                                 "names or shapes, so it cannot be saved as changes to it")
            base_info = {"name": base, "weights_sha256": _weights_sha256(reference)}
            state_dict = {k: v for k, v in state_dict.items() if not torch.equal(v, reference[k])}
        checkpoint = {"config": config, "state_dict": state_dict, "extra": extra,
                      "sha256": _checkpoint_sha256(config, extra, state_dict, base_info)}
        if base_info is not None:
            checkpoint["base"] = base_info
        with atomic_path(path) as temporary:
            torch.save(checkpoint, temporary)

    @classmethod
    def load(cls, path: str | Path, map_location: str | torch.device = "cpu") -> PlutoPolicy:
        """Build the planner from a checkpoint's own config and load its weights (eval mode).

        A checkpoint without a checksum (written before checksums existed) loads with a warning; save
        it again to add one. A checkpoint saved with ``base`` (only the tensors that differ from a bundled
        planner) is rebuilt from that bundled planner.

        Raises:
            FileNotFoundError: no such file.
            ValueError: (:class:`~rift_agents.run_state.CorruptFileError`) naming the file, when it is not
                a checkpoint at all (empty, truncated, random bytes, other objects), lacks keys, fails its
                checksum (corrupted or modified), holds non-finite weights, or weights that do not fit
                its config, or when it holds changes to a bundled planner that is missing or whose weights
                changed since.
        """
        data = read_torch_file(path, "planner checkpoint", map_location)
        missing = [k for k in ("config", "state_dict") if not isinstance(data, dict) or k not in data]
        if missing:
            raise CorruptFileError(f"{path} is not a planner checkpoint: it lacks the keys {missing}")
        config, state_dict, extra = data["config"], data["state_dict"], data.get("extra", {})
        if not isinstance(config, dict) or not isinstance(extra, dict) or not isinstance(state_dict, dict) \
                or not all(isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in state_dict.items()):
            raise CorruptFileError(f"{path} is not a planner checkpoint: config and extra must be dicts and "
                                   "state_dict a dict of named tensors")
        base = data.get("base")
        if base is not None and not (isinstance(base, dict) and isinstance(base.get("name"), str)
                                     and isinstance(base.get("weights_sha256"), str)):
            raise CorruptFileError(f"{path} is not a planner checkpoint: its base must name a bundled planner "
                                   "and the checksum of its weights")
        if "sha256" not in data:
            warnings.warn(f"{path} has no checksum (written by an older version), so its integrity cannot be "
                          "checked; load and save it again to add one", stacklevel=2)
        elif data["sha256"] != _checkpoint_sha256(config, extra, state_dict, base):
            raise CorruptFileError(f"{path} fails its SHA-256 checksum: the checkpoint is corrupted or modified")
        if base is not None:
            state_dict = _rebase(path, base, state_dict)
        bad = [k for k, v in state_dict.items() if (v.is_floating_point() or v.is_complex())
               and not bool(torch.isfinite(v).all())]
        if bad:
            raise CorruptFileError(f"{path} holds non-finite weights (NaN or inf) in {bad[:5]}"
                                   + (f" and {len(bad) - 5} more tensors" if len(bad) > 5 else ""))
        try:
            policy = cls(PlannerConfig.from_dict(config))
            policy.load_state_dict(state_dict)
        except (TypeError, ValueError, RuntimeError) as err:
            raise CorruptFileError(f"{path}: its weights do not fit its config ({err})") from None
        policy.checkpoint_extra = extra
        return policy.eval()

    @classmethod
    def from_pretrained(cls, name: str = DEFAULT_PRETRAINED, map_location: str | torch.device = "cpu") -> PlutoPolicy:
        """A checkpoint bundled with the package (offline): ``"scenarios"`` (the default,
        :data:`DEFAULT_PRETRAINED`) or ``"intersection"``; ``"default"`` names the default.

        Raises:
            FileNotFoundError: when no bundled checkpoint has that name (the message lists them).
        """
        return cls.load(bundled_checkpoint(name), map_location)


def _rebase(path: str | Path, base: dict, changed: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """The full weights of a checkpoint saved as ``changed`` tensors over the bundled planner ``base``."""
    try:
        reference = PlutoPolicy.from_pretrained(base["name"]).state_dict()
    except FileNotFoundError as err:
        raise CorruptFileError(f"{path} holds changes to the bundled planner {base['name']!r}, which this "
                               f"installation lacks ({err})") from None
    if _weights_sha256(reference) != base["weights_sha256"]:
        raise CorruptFileError(f"{path} holds changes to the bundled planner {base['name']!r} as it was when the "
                               "file was saved; the bundled weights have changed since, so the planner cannot be "
                               "rebuilt")
    unknown = sorted(set(changed) - set(reference))
    if unknown:
        raise CorruptFileError(f"{path}: tensors {unknown[:5]} are not in the bundled planner {base['name']!r}")
    return {**reference, **changed}


def bundled_checkpoint(name: str = DEFAULT_PRETRAINED) -> Path:
    """The file of the bundled planner checkpoint ``name`` (``"default"``: :data:`DEFAULT_PRETRAINED`).

    Raises:
        FileNotFoundError: when no bundled checkpoint has that name (the message lists them).
    """
    name = DEFAULT_PRETRAINED if name == "default" else name
    folder = Path(__file__).resolve().parent.parent / "checkpoints"
    path = folder / f"pluto_{name}.pt"
    if not path.exists():
        available = sorted(p.stem.removeprefix("pluto_") for p in folder.glob("pluto_*.pt"))
        raise FileNotFoundError(f"no bundled checkpoint {name!r}; available: {available} (or 'default')")
    return path
