"""Building blocks of the Pluto-style planner: embeddings, encoders and the decoder layer."""

from __future__ import annotations

import math

import torch
from torch import nn


class GroupedMLP(nn.Module):
    """``C`` independent MLPs ``Linear(I, D) - LayerNorm(D) - ReLU - Linear(D, D)``, one per input
    group (a scalar's Fourier features), evaluated together: batched matrix products (``bmm``, groups
    first) over stacked weights instead of ``C`` module calls.

    Parameters: ``w1 (C, D, I)``, ``b1 (C, D)``, ``ln_weight (C, D)``, ``ln_bias (C, D)``,
    ``w2 (C, D, D)``, ``b2 (C, D)`` (each ``Linear`` weight as ``(out, in)``). The state dict keeps the
    layout of the per-group ``nn.ModuleList`` of ``nn.Sequential`` it replaces (``{c}.0.weight``,
    ``{c}.0.bias``, ``{c}.1.weight``, ``{c}.1.bias``, ``{c}.3.weight``, ``{c}.3.bias``), so checkpoints
    written before and after load into either; the initial values are those of that ``ModuleList``
    (the same random draws, in the same order).
    """

    # the stacked parameters, registered by name in __init__
    w1: torch.Tensor
    b1: torch.Tensor
    ln_weight: torch.Tensor
    ln_bias: torch.Tensor
    w2: torch.Tensor
    b2: torch.Tensor

    _SLOTS = (("w1", "0.weight"), ("b1", "0.bias"), ("ln_weight", "1.weight"), ("ln_bias", "1.bias"),
              ("w2", "3.weight"), ("b2", "3.bias"))

    def __init__(self, groups: int, inputs: int, dim: int) -> None:
        super().__init__()
        layers = [(nn.Linear(inputs, dim), nn.LayerNorm(dim), nn.Linear(dim, dim)) for _ in range(groups)]
        tensors: dict[str, list[torch.Tensor]] = {
            "w1": [a.weight for a, _, _ in layers], "b1": [a.bias for a, _, _ in layers],
            "ln_weight": [n.weight for _, n, _ in layers], "ln_bias": [n.bias for _, n, _ in layers],
            "w2": [b.weight for _, _, b in layers], "b2": [b.bias for _, _, b in layers]}
        for name, parts in tensors.items():
            self.register_parameter(name, nn.Parameter(torch.stack([p.detach() for p in parts])))
        self.groups, self.dim = groups, dim
        self.eps = layers[0][1].eps

    def _hidden(self, x: torch.Tensor) -> torch.Tensor:
        """``[..., C, I]`` -> the activations after the first layer, LayerNorm and ReLU, groups first:
        ``[C, N, D]`` (``N`` the leading elements)."""
        xc = x.reshape(-1, self.groups, x.shape[-1]).transpose(0, 1)  # [C, N, I]
        h = torch.baddbmm(self.b1[:, None, :], xc, self.w1.transpose(1, 2))  # [C, N, D]
        h = nn.functional.layer_norm(h, (self.dim,), eps=self.eps)
        return torch.relu(torch.addcmul(self.ln_bias[:, None, :], h, self.ln_weight[:, None, :]))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``[..., C, I]`` -> each group's MLP output ``[..., C, D]``."""
        out = torch.baddbmm(self.b2[:, None, :], self._hidden(x), self.w2.transpose(1, 2))  # [C, N, D]
        return out.transpose(0, 1).reshape(*x.shape[:-1], self.dim)

    def summed(self, x: torch.Tensor) -> torch.Tensor:
        """``[..., C, I]`` -> the sum over the groups of their MLP outputs ``[..., D]``."""
        out = torch.bmm(self._hidden(x), self.w2.transpose(1, 2)).sum(dim=0) + self.b2.sum(dim=0)  # [N, D]
        return out.reshape(*x.shape[:-2], self.dim)

    # --- the state dict in the per-group layout -------------------------------------------------------
    def _save_to_state_dict(self, destination: dict[str, torch.Tensor], prefix: str, keep_vars: bool) -> None:
        for c in range(self.groups):
            for name, key in self._SLOTS:
                value = getattr(self, name)[c]
                destination[f"{prefix}{c}.{key}"] = value if keep_vars else value.detach().clone()

    def _load_from_state_dict(self, state_dict: dict[str, torch.Tensor], prefix: str, local_metadata: dict,
                              strict: bool, missing_keys: list[str], unexpected_keys: list[str],
                              error_msgs: list[str]) -> None:
        keys = {name: [f"{prefix}{c}.{key}" for c in range(self.groups)] for name, key in self._SLOTS}
        if all(k in state_dict for names in keys.values() for k in names):
            for name, names in keys.items():
                parts = [state_dict.pop(k) for k in names]
                if all(p.shape == parts[0].shape for p in parts):
                    state_dict[prefix + name] = torch.stack(parts)
                else:  # leave a shape error to the default loader
                    state_dict[prefix + name] = parts[0]
        super()._load_from_state_dict(state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys,
                                      error_msgs)


def fourier_features(x: torch.Tensor, freqs: torch.Tensor) -> torch.Tensor:
    """``[..., C]`` scalars and ``freqs [C, F]`` -> ``[..., C, 2F+1]``: cos and sin of
    ``2 pi x f`` and the raw value."""
    phase = x.unsqueeze(-1) * freqs * (2 * math.pi)  # [..., C, F]; the same bits as * 2 * pi (x 2 is exact)
    return torch.cat([phase.cos(), phase.sin(), x.unsqueeze(-1)], dim=-1)


class FourierEmbedding(nn.Module):
    """Fourier features of ``C`` scalars: per scalar, learnable frequencies -> [cos, sin, raw] -> MLP;
    summed over scalars, then LayerNorm-ReLU-Linear. The per-scalar MLPs run as one
    :class:`GroupedMLP`."""

    def __init__(self, inputs: int, dim: int, frequencies: int) -> None:
        super().__init__()
        self.freqs = nn.Parameter(torch.randn(inputs, frequencies) * 0.1)
        self.mlps = GroupedMLP(inputs, 2 * frequencies + 1, dim)
        self.out = nn.Sequential(nn.LayerNorm(dim), nn.ReLU(), nn.Linear(dim, dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # x: [..., C]
        """``[..., C]`` scalars -> ``[..., D]`` embeddings."""
        return self.out(self.mlps.summed(fourier_features(x, self.freqs)))


class StateEncoder(nn.Module):
    """The planning vehicle's state (speed [m/s], acceleration [m/s2], steering [rad]): per component,
    learnable Fourier frequencies -> [cos, sin, raw] -> MLP (one :class:`GroupedMLP`); a learned
    embedding stands in for a component hidden by state dropout; summed, then LayerNorm-ReLU-Linear.

    Unlike an MLP on the raw values, whose output grows along one direction with the speed (and so
    looks the same after the transformer's LayerNorms once the speed is above a few m/s), the Fourier
    features change the token's direction with the speed up to motorway speeds; and a hidden
    component is not mistaken for a zero value (a stopped vehicle).
    """

    def __init__(self, inputs: int, dim: int, frequencies: int) -> None:
        super().__init__()
        self.freqs = nn.Parameter(torch.randn(inputs, frequencies) * 0.1)
        self.mlps = GroupedMLP(inputs, 2 * frequencies + 1, dim)
        self.hidden = nn.Parameter(torch.randn(inputs, dim) * 0.02)
        self.out = nn.Sequential(nn.LayerNorm(dim), nn.ReLU(), nn.Linear(dim, dim))

    def forward(self, x: torch.Tensor, keep: torch.Tensor) -> torch.Tensor:  # x, keep: [..., C]
        """``[..., C]`` state components and ``keep [..., C]`` (False: hidden by state dropout) ->
        ``[..., D]`` embeddings."""
        parts = self.mlps(fourier_features(x, self.freqs))  # [..., C, D]
        parts = torch.where(keep.unsqueeze(-1), parts, self.hidden)
        return self.out(parts.sum(dim=-2))


def masked_max(x: torch.Tensor, mask: torch.Tensor, dim: int) -> torch.Tensor:
    """Max over ``dim`` of the entries where ``mask``; 0 where nothing is valid."""
    filled = x.masked_fill(~mask.unsqueeze(-1), float("-inf"))
    out = filled.max(dim=dim).values
    return torch.where(torch.isfinite(out), out, torch.zeros_like(out))


class PointNet(nn.Module):
    """Per-point MLP, masked max-pool, the pooled vector concatenated back, MLP, masked max-pool."""

    def __init__(self, inputs: int, dim: int) -> None:
        super().__init__()
        self.first = nn.Sequential(nn.Linear(inputs, dim), nn.LayerNorm(dim), nn.ReLU(), nn.Linear(dim, dim))
        self.second = nn.Sequential(nn.Linear(2 * dim, dim), nn.LayerNorm(dim), nn.ReLU(), nn.Linear(dim, dim))

    def forward(self, points: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:  # [..., K, C], [..., K]
        """``[..., K, C]`` points with ``mask [..., K]`` -> ``[..., D]`` (0 where no point is valid)."""
        h = self.first(points)  # [..., K, D]
        pooled = masked_max(h, mask, dim=-2)  # [..., D]
        h = self.second(torch.cat([h, pooled.unsqueeze(-2).expand_as(h)], dim=-1))
        return masked_max(h, mask, dim=-2)


class AgentEncoder(nn.Module):
    """1-D convolutions over the step-to-step differences of an agent's history, last-step feature.

    Per step (``T - 1`` differences): displacement (2), velocity change (2), cos/sin of the heading
    change (2), length, width, and whether both frames are valid: 9 channels.
    """

    CHANNELS = 9

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.conv = nn.Sequential(
            nn.Conv1d(self.CHANNELS, dim, kernel_size=3, padding=1), nn.ReLU(),
            nn.Conv1d(dim, dim, kernel_size=3, padding=1), nn.ReLU(),
            nn.Conv1d(dim, dim, kernel_size=3, padding=1))
        self.category = nn.Embedding(3, dim)

    @staticmethod
    def differences(history: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """``(B, A, T, 8)`` history -> ``(B, A, T-1, 9)`` difference features (zero where invalid)."""
        prev, nxt = history[..., :-1, :], history[..., 1:, :]
        both = (mask[..., :-1] & mask[..., 1:]).unsqueeze(-1).float()
        cos_d = nxt[..., 2] * prev[..., 2] + nxt[..., 3] * prev[..., 3]
        sin_d = nxt[..., 3] * prev[..., 2] - nxt[..., 2] * prev[..., 3]
        feats = torch.cat([nxt[..., 0:2] - prev[..., 0:2], nxt[..., 4:6] - prev[..., 4:6],
                           torch.stack([cos_d, sin_d], dim=-1), nxt[..., 6:8]], dim=-1)
        return torch.cat([feats * both, both], dim=-1)

    def forward(self, history: torch.Tensor, mask: torch.Tensor, category: torch.Tensor) -> torch.Tensor:
        """Histories ``(B, A, T, 8)`` with their step masks ``(B, A, T)`` and agent categories ``(B, A)``
        -> ``(B, A, D)`` features."""
        b, a, t, _ = history.shape
        x = self.differences(history, mask).reshape(b * a, t - 1, self.CHANNELS).transpose(1, 2)
        h = self.conv(x)[..., -1].reshape(b, a, -1)  # feature of the last step
        return h + self.category(category.clamp(0, 2))


class DecoderLayer(nn.Module):
    """Self-attention across reference lines, then across modes, then cross-attention to the scene;
    pre-norm and residual everywhere."""

    def __init__(self, dim: int, heads: int, dropout: float, n_lon: int) -> None:
        super().__init__()
        self.norm_r, self.norm_m, self.norm_x, self.norm_f = (nn.LayerNorm(dim) for _ in range(4))
        self.attn_r = nn.MultiheadAttention(dim, heads, dropout=dropout, batch_first=True)
        self.attn_m = nn.MultiheadAttention(dim, heads, dropout=dropout, batch_first=True)
        self.attn_x = nn.MultiheadAttention(dim, heads, dropout=dropout, batch_first=True)
        self.ffn = nn.Sequential(nn.Linear(dim, 4 * dim), nn.ReLU(), nn.Dropout(dropout), nn.Linear(4 * dim, dim))
        self.mode_pos = nn.Parameter(torch.randn(n_lon, dim) * 0.02)
        self.drop = nn.Dropout(dropout)

    def forward(self, q: torch.Tensor, line_mask: torch.Tensor, memory: torch.Tensor,
                memory_mask: torch.Tensor) -> torch.Tensor:
        """Queries ``(B, R, M, D)`` (reference lines x modes) with the line mask ``(B, R)`` and the scene
        ``memory (B, S, D)`` with its mask ``(B, S)`` -> ``(B, R, M, D)``."""
        b, r, m, d = q.shape
        # across reference lines, for each mode: keys of padded lines are masked per (sample, mode) row
        x = q.permute(0, 2, 1, 3).reshape(b * m, r, d)
        pad = (~line_mask).unsqueeze(1).expand(b, m, r).reshape(b * m, r)
        h = self.norm_r(x)
        x = x + self.drop(self.attn_r(h, h, h, key_padding_mask=pad, need_weights=False)[0])
        q = x.reshape(b, m, r, d).permute(0, 2, 1, 3)
        # across modes, for each line, with a learnable mode embedding on queries and keys
        x = q.reshape(b * r, m, d)
        h = self.norm_m(x)
        hp = h + self.mode_pos
        x = x + self.drop(self.attn_m(hp, hp, h, need_weights=False)[0])
        # cross-attention of every (line, mode) query to the scene
        x = x.reshape(b, r * m, d)
        h = self.norm_x(x)
        x = x + self.drop(self.attn_x(h, memory, memory, key_padding_mask=~memory_mask, need_weights=False)[0])
        x = x + self.drop(self.ffn(self.norm_f(x)))
        return x.reshape(b, r, m, d)
