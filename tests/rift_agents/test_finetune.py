"""Collection with forward-simulated candidates and RIFT updates of the scoring head."""

import torch

from rift_agents import PlannerConfig, PlutoPolicy
from rift_agents.losses import rift_loss
from rift_agents.rollout import collect
from rift_agents.trainer import TrainConfig, round_lr, schedule, update_scorer

SMALL = PlannerConfig(dim=32, heads=2, encoder_layers=1, decoder_layers=1, max_agents=9, max_polylines=16,
                      fourier_frequencies=8)


def test_collect_and_update_only_the_scoring_head():
    torch.manual_seed(0)
    policy = PlutoPolicy(SMALL)
    data, stats = collect(policy, 24, seeds=[3, 4, 5])
    assert len(data) == 24 and stats["cbv_steps"] == 24
    g = SMALL.num_candidates
    assert data.hidden.shape == (24, 4, 12, 32) and data.returns.shape == (24, g)
    assert torch.all(torch.isfinite(data.returns[data.candidate_mask]))
    assert torch.all(data.advantages[~data.candidate_mask] == 0)
    torch.testing.assert_close(data.executed, data.old_logits.argmax(dim=1))
    # the old logits are what the cached states give now: ratios start at exactly 1
    logp = torch.log_softmax(policy.score(data.hidden, data.candidate_mask), dim=1)
    logp_old = torch.log_softmax(data.old_logits, dim=1)
    assert torch.allclose(logp[data.candidate_mask], logp_old[data.candidate_mask], atol=1e-6)
    start = -float(rift_loss(logp, logp_old, data.advantages, data.candidate_mask))
    generator_before = {k: v.clone() for k, v in policy.generator.state_dict().items()}
    scorer_before = {k: v.clone() for k, v in policy.scorer.state_dict().items()}
    optimizer = torch.optim.AdamW(policy.scorer.parameters(), lr=1e-2)
    cfg = TrainConfig(epochs=4, batch_size=8, lr=1e-2, warmup_epochs=1)
    log = update_scorer(policy, data, optimizer, cfg, 0, torch.Generator().manual_seed(0))
    assert all(torch.isfinite(torch.tensor(v)) for v in log.values())
    assert all(torch.equal(v, policy.generator.state_dict()[k]) for k, v in generator_before.items())
    assert any(not torch.equal(v, policy.scorer.state_dict()[k]) for k, v in scorer_before.items())
    logp = torch.log_softmax(policy.score(data.hidden, data.candidate_mask), dim=1)
    assert -float(rift_loss(logp, logp_old, data.advantages, data.candidate_mask)) > start  # J improved


def test_learning_rate_schedule():
    cfg = TrainConfig()
    assert round_lr(cfg, 0) == 1e-4 and round_lr(cfg, 2) == 1e-4 * 0.81 and round_lr(cfg, 1000) == 1e-6
    assert schedule(1.0, 0.0, cfg) < schedule(1.0, 2.0, cfg) < 1.0  # warm-up over 3 epochs
    assert schedule(1.0, 3.0, cfg) == 1.0 and abs(schedule(1.0, 16.0, cfg)) < 1e-12  # cosine to 0
