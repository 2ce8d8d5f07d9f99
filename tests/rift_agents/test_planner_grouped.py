"""The grouped per-scalar MLPs of the Fourier embeddings (rift_agents.planner.layers.GroupedMLP) against
a copy of the former implementation (one nn.Sequential per input scalar): the same initial weights,
the same state-dict layout, and outputs within 1e-5, on the bundled checkpoint too."""

from __future__ import annotations

import copy
import math
import types
from pathlib import Path

import pytest
import torch
from torch import nn

import rift_agents
import rift_env
from rift_agents import PlannerConfig, PlutoPolicy, collate
from rift_agents.planner.layers import FourierEmbedding, GroupedMLP, StateEncoder
from rift_agents.planner.model import heading_of

BUNDLED = Path(rift_agents.__file__).resolve().parent / "checkpoints" / "pluto_intersection.pt"


# --- the former implementation, verbatim ---------------------------------------------------------------
class OldFourierEmbedding(nn.Module):
    def __init__(self, inputs: int, dim: int, frequencies: int) -> None:
        super().__init__()
        self.freqs = nn.Parameter(torch.randn(inputs, frequencies) * 0.1)
        self.mlps = nn.ModuleList(nn.Sequential(nn.Linear(2 * frequencies + 1, dim), nn.LayerNorm(dim), nn.ReLU(),
                                                nn.Linear(dim, dim)) for _ in range(inputs))
        self.out = nn.Sequential(nn.LayerNorm(dim), nn.ReLU(), nn.Linear(dim, dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        phase = x.unsqueeze(-1) * self.freqs * 2 * math.pi
        feats = torch.cat([phase.cos(), phase.sin(), x.unsqueeze(-1)], dim=-1)
        total = sum(mlp(feats[..., i, :]) for i, mlp in enumerate(self.mlps))
        return self.out(total)


class OldStateEncoder(nn.Module):
    def __init__(self, inputs: int, dim: int, frequencies: int) -> None:
        super().__init__()
        self.freqs = nn.Parameter(torch.randn(inputs, frequencies) * 0.1)
        self.mlps = nn.ModuleList(nn.Sequential(nn.Linear(2 * frequencies + 1, dim), nn.LayerNorm(dim), nn.ReLU(),
                                                nn.Linear(dim, dim)) for _ in range(inputs))
        self.hidden = nn.Parameter(torch.randn(inputs, dim) * 0.02)
        self.out = nn.Sequential(nn.LayerNorm(dim), nn.ReLU(), nn.Linear(dim, dim))

    def forward(self, x: torch.Tensor, keep: torch.Tensor) -> torch.Tensor:
        phase = x.unsqueeze(-1) * self.freqs * 2 * math.pi
        feats = torch.cat([phase.cos(), phase.sin(), x.unsqueeze(-1)], dim=-1)
        parts = torch.stack([mlp(feats[..., i, :]) for i, mlp in enumerate(self.mlps)], dim=-2)
        parts = torch.where(keep.unsqueeze(-1), parts, self.hidden)
        return self.out(parts.sum(dim=-2))


def old_generator_forward(self, batch):
    """The former ``Generator.encode`` and ``Generator.forward`` (one pose-embedding call per token
    type), for the "absolute" decoding."""
    cfg = self.cfg
    hist = batch.agent_history[:, 1:]
    hmask = batch.agent_history_mask[:, 1:] & batch.agent_mask[:, 1:, None]
    amask = batch.agent_mask[:, 1:]
    now = hist[:, :, -1]
    agent_tok = self.agents(hist * hmask[..., None], hmask, batch.agent_category[:, 1:])
    agent_tok = agent_tok + self.pose(torch.stack([now[..., 0], now[..., 1], heading_of(now[..., 2:4])], -1))
    pts = batch.map * batch.map_mask[:, :, None, None]
    centre = pts[..., :2].mean(dim=2, keepdim=True)
    direction = torch.diff(pts[..., :2], dim=2, append=pts[..., -1:, :2] + (pts[..., -1:, :2] - pts[..., -2:-1, :2]))
    feats = torch.cat([pts[..., :2] - centre, direction, pts[..., 2:4], pts[..., 4:5], pts[..., 5:6],
                       pts[..., 6:7] / 10.0], dim=-1)
    point_mask = batch.map_mask[:, :, None].expand(feats.shape[:3])
    mid = pts[:, :, pts.shape[2] // 2]
    map_tok = self.map(feats, point_mask) + self.pose(
        torch.stack([centre[:, :, 0, 0], centre[:, :, 0, 1], heading_of(mid[..., 2:4])], -1))
    state = batch.current_state[:, :3]
    keep = torch.ones_like(state, dtype=torch.bool)
    if cfg.state_encoder == "fourier":
        ego_tok = self.state(state, keep)
    else:
        ego_tok = self.state(state * keep)
    ego_tok = ego_tok + self.pose(torch.zeros_like(state))
    tokens = torch.cat([ego_tok[:, None], agent_tok, map_tok], dim=1)
    valid = torch.cat([torch.ones_like(amask[:, :1]), amask, batch.map_mask], dim=1)
    tokens = tokens * valid[..., None]
    memory = self.encoder_norm(self.encoder(tokens, src_key_padding_mask=~valid))
    lines = batch.reference_lines * batch.reference_line_points_mask[..., None]
    start = lines[:, :, :1]
    direction = torch.diff(lines[..., :2], dim=2, append=lines[..., -1:, :2])
    feats = torch.cat([lines[..., :2] - start[..., :2], direction, lines[..., 2:4]], dim=-1)
    lateral = self.lines(feats, batch.reference_line_points_mask)
    lateral = lateral + self.pose(torch.stack([start[:, :, 0, 0], start[:, :, 0, 1],
                                               heading_of(start[:, :, 0, 2:4])], -1))
    b, r = lateral.shape[:2]
    line_mask = batch.reference_lines_mask
    lateral = lateral * line_mask[..., None]
    q = self.query(torch.cat([lateral[:, :, None].expand(b, r, cfg.n_lon, -1),
                              self.lon[None, None].expand(b, r, -1, -1)], dim=-1))
    for layer in self.decoder:
        q = layer(q, line_mask, memory, valid)
    hidden = self.decoder_norm(q)
    assert cfg.decoding == "absolute"
    traj = self.trajectory(hidden).reshape(b, r, cfg.n_lon, cfg.horizon, 6) * self.output_scale
    candidate_mask = line_mask[:, :, None].expand(b, r, cfg.n_lon).reshape(b, r * cfg.n_lon)
    return hidden, traj, candidate_mask


def old_policy(config: PlannerConfig) -> PlutoPolicy:
    """A planner with the former embeddings and the former generator's forward pass (the modules
    other than the embeddings are the current ones, which this change leaves as they were)."""
    policy = PlutoPolicy(config)
    g, c = policy.generator, config
    g.pose = OldFourierEmbedding(3, c.dim, c.fourier_frequencies)
    if c.state_encoder == "fourier":
        g.state = OldStateEncoder(3, c.dim, c.fourier_frequencies)
    g.forward = types.MethodType(old_generator_forward, g)
    return policy


@pytest.fixture(scope="module")
def observations():
    """Observations of several scenes and steps (32 CBV observations)."""
    env = rift_env.parallel_env()
    policy = rift_env.ReferenceLineFollower()
    out, seed = [], 0
    while len(out) < 32:
        obs, _ = env.reset(seed=seed)
        for _ in range(8):
            if not env.agents:
                break
            out += [obs[a] for a in env.agents]
            obs, *_ = env.step({a: policy(obs[a]) for a in env.agents})
        seed += 1
    return out[:32]


def assert_outputs_close(new, old, tol: float = 1e-5, scale: torch.Tensor | float = 1.0) -> None:
    """Decoder states, logits and probabilities (values of order 1 to 10) within ``tol``; trajectories
    divided by ``scale`` within ``tol`` relative to ``1 + |value|`` (x, y reach ~120 m, where float32
    values are 7.6e-6 apart; the former planner itself gives a sample's trajectories up to 3e-5 m apart
    alone and in a batch)."""
    valid = old.candidate_mask
    assert torch.equal(new.candidate_mask, valid)
    assert float((new.hidden - old.hidden).abs().max()) <= tol
    assert float((new.logits[valid] - old.logits[valid]).abs().max()) <= tol
    assert torch.equal(torch.isinf(new.logits), torch.isinf(old.logits))
    assert float((new.probabilities - old.probabilities).abs().max()) <= tol
    a, b = new.trajectories / scale, old.trajectories / scale
    excess = (a - b).abs() - tol * (1.0 + b.abs())
    assert float(excess.max()) <= 0.0, float((a - b).abs().max())


# --- the tests -------------------------------------------------------------------------------------------
@pytest.mark.parametrize("module", ["embedding", "state"])
def test_same_initialisation_and_state_dict_layout_as_before(module):
    new_cls, old_cls = (FourierEmbedding, OldFourierEmbedding) if module == "embedding" else (StateEncoder,
                                                                                              OldStateEncoder)
    torch.manual_seed(3)
    new = new_cls(3, 16, 5)
    after_new = torch.rand(1)
    torch.manual_seed(3)
    old = old_cls(3, 16, 5)
    after_old = torch.rand(1)
    assert torch.equal(after_new, after_old)  # the same random draws: later modules are initialised as before
    sd_new, sd_old = new.state_dict(), old.state_dict()
    assert list(sd_new) == list(sd_old)
    for k in sd_old:
        assert torch.equal(sd_new[k], sd_old[k]), k
        assert sd_new[k].is_contiguous() and sd_new[k].untyped_storage().nbytes() == sd_old[k].untyped_storage().nbytes()
    assert sum(p.numel() for p in new.parameters()) == sum(p.numel() for p in old.parameters())


@pytest.mark.parametrize("module", ["embedding", "state"])
def test_grouped_embedding_matches_the_former_one(module):
    torch.manual_seed(0)
    if module == "embedding":
        old, new = OldFourierEmbedding(3, 32, 8), FourierEmbedding(3, 32, 8)
    else:
        old, new = OldStateEncoder(3, 32, 8), StateEncoder(3, 32, 8)
    with torch.no_grad():  # trained-looking weights: not the initial LayerNorm ones
        for p in old.parameters():
            p.add_(torch.randn_like(p) * 0.3)
    new.load_state_dict(old.state_dict())
    x = torch.randn(5, 7, 3) * torch.tensor([30.0, 30.0, 3.0])
    keep = torch.rand(5, 7, 3) > 0.3
    args = (x,) if module == "embedding" else (x, keep)
    torch.testing.assert_close(new(*args), old(*args), rtol=0, atol=1e-5)
    # gradients flow to the same parameters
    new(*args).square().sum().backward()
    old(*args).square().sum().backward()
    torch.testing.assert_close(new.freqs.grad, old.freqs.grad, rtol=1e-4, atol=1e-4)
    w1_old = torch.stack([m[0].weight.grad for m in old.mlps])
    torch.testing.assert_close(new.mlps.w1.grad, w1_old, rtol=1e-4, atol=1e-4)


def test_bundled_checkpoint_gives_the_former_outputs(observations):
    new = PlutoPolicy.from_pretrained("intersection")  # trained by the former implementation
    data = torch.load(BUNDLED, weights_only=True)
    old = old_policy(new.config)
    old.load_state_dict(data["state_dict"])
    old.eval()
    # the new planner writes the checkpoint's layout back, tensor for tensor
    sd = new.state_dict()
    assert list(sd) == list(data["state_dict"])
    assert all(torch.equal(sd[k], v) for k, v in data["state_dict"].items())
    batch = collate(observations, new.config)
    with torch.no_grad():
        assert_outputs_close(new(batch), old(batch))
        one = collate(observations[0], new.config)
        assert_outputs_close(new(one), old(one))


def test_fourier_state_encoder_planner_matches_and_round_trips(tmp_path, observations):
    config = PlannerConfig(dim=32, heads=2, encoder_layers=1, decoder_layers=1, max_agents=9, max_polylines=16,
                           fourier_frequencies=8, state_encoder="fourier", decoding="absolute")
    torch.manual_seed(1)
    old = old_policy(config)
    with torch.no_grad():
        for p in old.parameters():
            p.add_(torch.randn_like(p) * 0.05)
    old.eval()
    path = tmp_path / "old_layout.pt"
    old.save(path)  # a checkpoint in the former layout, with its checksum
    new = PlutoPolicy.load(path)
    batch = collate(observations, config)
    with torch.no_grad():  # trajectories in units of the head's output scale (20 m, 1, 10 m/s)
        assert_outputs_close(new(batch), old(batch), scale=new.generator.output_scale)
    # and back: a checkpoint written by the new planner loads into the former modules
    new.save(tmp_path / "new.pt")
    again = old_policy(config)
    again.load_state_dict(torch.load(tmp_path / "new.pt", weights_only=True)["state_dict"])
    again.eval()
    with torch.no_grad():
        assert_outputs_close(again(batch), old(batch), tol=0.0)


def test_incomplete_or_misshapen_group_weights_are_refused():
    torch.manual_seed(0)
    module = GroupedMLP(3, 5, 4)
    sd = module.state_dict()
    fewer = copy.copy(sd)
    fewer.pop("2.3.bias")
    with pytest.raises(RuntimeError, match="Missing key"):
        GroupedMLP(3, 5, 4).load_state_dict(fewer)
    bad = copy.copy(sd)
    bad["1.0.weight"] = torch.zeros(4, 6)
    with pytest.raises(RuntimeError):
        GroupedMLP(3, 5, 4).load_state_dict(bad)
    loaded = GroupedMLP(3, 5, 4)
    loaded.load_state_dict(sd)
    assert all(torch.equal(a, b) for a, b in zip(loaded.parameters(), module.parameters(), strict=True))
