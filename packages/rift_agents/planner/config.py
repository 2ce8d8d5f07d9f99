"""Configuration of the Pluto-style planner (SPEC section 10)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

STATE_ENCODERS = ("fourier", "mlp")
"""Embeddings of the state token (:attr:`PlannerConfig.state_encoder`)."""
LEGACY_STATE_ENCODER = "mlp"
"""The state encoder of checkpoints whose config does not name one."""
DECODINGS = ("absolute", "anchored", "path", "kinematic")
"""Trajectory decodings (:attr:`PlannerConfig.decoding`, :mod:`rift_agents.planner.decoding`)."""
LEGACY_DECODING = "absolute"
"""The decoding of checkpoints whose config does not name one."""


@dataclass(frozen=True)
class PlannerConfig:
    """Sizes of the planner. The defaults run one CBV in a few milliseconds on one CPU core."""

    dim: int = 64
    """Width of every token and hidden layer."""
    heads: int = 4
    """Attention heads."""
    encoder_layers: int = 2
    """Pre-norm transformer layers over the scene tokens."""
    decoder_layers: int = 2
    """Decoder layers (self-attention across lines, across modes, cross-attention to the scene)."""
    max_agents: int = 17
    """Rows of ``agent_history`` used: the CBV and its ``max_agents - 1`` nearest neighbours."""
    max_polylines: int = 32
    """Nearest lane segments used."""
    max_reference_lines: int = 4
    """Reference lines (lateral queries)."""
    n_lon: int = 12
    """Learnable longitudinal queries (modes) per reference line."""
    horizon: int = 80
    """Trajectory points (0.1 s apart)."""
    fourier_frequencies: int = 16
    """Learnable frequencies per input of the Fourier positional embedding."""
    state_dropout: float = 0.25
    """During training, each of speed, acceleration and steering of the CBV's state token is hidden
    with this probability (against over-reliance on the current state). At motorway speeds the 8 s
    future is mostly the current speed (1 m/s is 8 m at 8 s), so it must be seen in most samples: a
    planner trained on every scenario with 0.75 (the value of checkpoints before the scenarios)
    did not use it at all (its outputs did not move when the speed changed by 5 m/s)."""
    state_encoder: str = "fourier"
    """How the state token is embedded: "fourier" (:class:`~rift_agents.planner.layers.StateEncoder`:
    Fourier features per component, a learned stand-in for a hidden one), or "mlp" (an MLP on the raw
    values, hidden components set to 0: the planners of checkpoints that do not name an encoder,
    whose token barely changes with the speed above a few m/s)."""
    dropout: float = 0.1
    """Dropout in the transformer layers (training only)."""
    decoding: str = "absolute"
    """How the trajectory head's outputs become plans (:mod:`rift_agents.planner.decoding`, measured in
    docs/planner.md "CBV kinematics"): "absolute" (Pluto's direct regression of the 80 x 6 channels;
    also the decoding of checkpoints that do not name one), "anchored" (the absolute outputs re-timed
    to start at the vehicle's speed and end where they end; parameter-free), "path" (the regressed path
    driven along at a per-step acceleration profile from the vehicle's speed) or "kinematic" (per-step
    acceleration and curvature rolled out from the vehicle's state)."""

    def __post_init__(self) -> None:
        for name in ("dim", "heads", "encoder_layers", "decoder_layers", "max_agents", "max_polylines",
                     "max_reference_lines", "n_lon", "horizon", "fourier_frequencies"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"PlannerConfig.{name} must be a positive int, got {value!r}")
        if self.dim % self.heads:
            raise ValueError(f"PlannerConfig.dim ({self.dim}) must be divisible by heads ({self.heads})")
        if self.state_encoder not in STATE_ENCODERS:
            raise ValueError(f"PlannerConfig.state_encoder must be one of {list(STATE_ENCODERS)}, "
                             f"got {self.state_encoder!r}")
        if self.decoding not in DECODINGS:
            raise ValueError(f"PlannerConfig.decoding must be one of {list(DECODINGS)}, got {self.decoding!r}")
        for name in ("state_dropout", "dropout"):
            value = getattr(self, name)
            if not 0.0 <= value < 1.0:
                raise ValueError(f"PlannerConfig.{name} must be in [0, 1), got {value!r}")

    @property
    def num_candidates(self) -> int:
        """Candidates per sample: ``max_reference_lines * n_lon``."""
        return self.max_reference_lines * self.n_lon

    def to_dict(self) -> dict[str, Any]:
        """The config as a plain dict (what :meth:`from_dict` reads)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> PlannerConfig:
        """The config of a checkpoint; one without ``state_encoder`` or ``decoding`` (written before the
        fields existed) gets ``"mlp"`` and ``"absolute"``, what it was trained with."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"unknown PlannerConfig field(s) {unknown}; valid fields are {sorted(names)}")
        return cls(**{"state_encoder": LEGACY_STATE_ENCODER, "decoding": LEGACY_DECODING, **data})


PRESETS: dict[str, PlannerConfig] = {
    "default": PlannerConfig(),
    "published": PlannerConfig(dim=128, encoder_layers=4, decoder_layers=4, max_agents=33, max_polylines=64,
                               fourier_frequencies=64),
}
"""Named sizes: "default" (CPU) and "published" (the Pluto paper's width and depth)."""
