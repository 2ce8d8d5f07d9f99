"""Fine-tuning losses on hand-worked numbers, with finite-difference gradient checks."""

import math

import pytest
import torch

from rift_agents import objectives, targets


def test_group_advantages_hand_worked():
    r = torch.tensor([[1.0, 2.0, 3.0, 0.0]])
    m = torch.tensor([[True, True, True, False]])
    adv = targets.group_advantages(r, m, eps=0.0)
    std = math.sqrt(2.0 / 3.0)  # population std of 1, 2, 3
    torch.testing.assert_close(adv, torch.tensor([[-1 / std, 0.0, 1 / std, 0.0]]))


def test_equal_returns_single_candidate_and_empty_rows_give_zero_not_nan():
    r = torch.tensor([[5.0, 5.0, 5.0], [1.0, 9.0, 9.0], [2.0, 3.0, 4.0]])
    m = torch.tensor([[True, True, True], [True, False, False], [False, False, False]])
    adv = targets.group_advantages(r, m)
    assert torch.all(adv == 0.0)
    logp = torch.log_softmax(torch.randn(3, 3), dim=1).requires_grad_()
    loss = objectives.rift_loss(logp, logp.detach(), adv, m)
    loss.backward()
    assert torch.isfinite(loss) and float(loss) == 0.0 and torch.all(torch.isfinite(logp.grad))
    empty = objectives.rift_loss(logp, logp.detach(), adv, torch.zeros(3, 3, dtype=torch.bool))
    assert float(empty) == 0.0


def test_on_policy_gradient_is_the_advantage_weighted_score():
    adv = torch.tensor([[1.0, -1.0, 0.5, -0.5]])
    logp = torch.log(torch.tensor([[0.1, 0.2, 0.3, 0.4]])).requires_grad_()
    loss = objectives.rift_loss(logp, logp.detach(), adv)  # rho = 1: J = mean(A) = 0
    assert float(loss) == pytest.approx(0.0)
    loss.backward()
    torch.testing.assert_close(logp.grad, -adv / 4)  # d(-J)/d logp_i = -A_i / G


def one(rho: float, adv: float, **kw):
    logp_old = torch.tensor([[math.log(0.5)]])
    logp = (logp_old + math.log(rho)).requires_grad_()
    loss = objectives.rift_loss(logp, logp_old, torch.tensor([[adv]]), **kw)
    loss.backward()
    return float(loss), float(logp.grad)


def test_clipping_cases():
    # positive advantage, ratio above 1 + eps: psi = 1.2 A, no gradient
    assert one(1.5, 1.0) == pytest.approx((-1.2, 0.0))
    # positive advantage, ratio inside: psi = rho A, gradient -rho A
    assert one(1.1, 2.0) == pytest.approx((-2.2, -2.2))
    # negative advantage, ratio below 1 - eps: psi = 0.8 A (clipped), no gradient
    assert one(0.5, -1.0) == pytest.approx((0.8, 0.0))
    # negative advantage, ratio 2: psi = rho A = -2 (above c A = -3): gradient -rho A = 2
    assert one(2.0, -1.0) == pytest.approx((2.0, 2.0))
    # dual clip active: rho 4, psi = max(-4, -3) = -3, gradient zero
    assert one(4.0, -1.0) == pytest.approx((3.0, 0.0))
    # without the dual clip (PPO clip only) the same case is unbounded
    assert one(4.0, -1.0, dual_clip=None) == pytest.approx((4.0, 4.0))


def test_old_policy_weighting():
    logp_old = torch.log(torch.tensor([[0.7, 0.2, 0.1]]))
    adv = torch.tensor([[1.0, -2.0, 3.0]])
    loss = objectives.rift_loss(logp_old.clone(), logp_old, adv, weighting="old")
    assert float(loss) == pytest.approx(-(0.7 * 1.0 + 0.2 * -2.0 + 0.1 * 3.0))
    with pytest.raises(ValueError, match="weighting"):
        objectives.rift_loss(logp_old, logp_old, adv, weighting="new")


@pytest.mark.parametrize("weighting", ["equal", "old"])
def test_gradients_match_finite_differences(weighting):
    torch.manual_seed(0)
    logits_old = torch.randn(3, 5, dtype=torch.float64)
    logp_old = torch.log_softmax(logits_old, dim=1)
    adv = targets.group_advantages(torch.randn(3, 5, dtype=torch.float64))
    mask = torch.tensor([[True] * 5, [True, True, True, False, False], [True] * 5])
    # small perturbation: ratios stay inside the clip range, away from the kinks
    logits = (logits_old + 0.05 * torch.randn(3, 5, dtype=torch.float64)).requires_grad_()

    def f(x):
        logp = torch.log_softmax(x.masked_fill(~mask, -1e9), dim=1)
        return objectives.rift_loss(logp, logp_old, adv, mask, weighting=weighting)

    assert torch.autograd.gradcheck(f, (logits,), eps=1e-6, atol=1e-6)


def test_grpo_adds_kl_to_the_reference():
    logp_ref = torch.log(torch.tensor([[0.5, 0.5]]))
    logp = torch.log(torch.tensor([[0.8, 0.2]]))
    adv = torch.zeros(1, 2)
    kl = 0.8 * math.log(0.8 / 0.5) + 0.2 * math.log(0.2 / 0.5)
    assert float(objectives.kl_to_reference(logp, logp_ref)) == pytest.approx(kl)
    assert float(objectives.grpo_loss(logp, logp, adv, logp_ref, beta=0.2)) == pytest.approx(0.2 * kl)


def test_single_candidate_losses():
    logp_all = torch.log(torch.tensor([[0.25, 0.75], [0.5, 0.5]])).requires_grad_()
    action = torch.tensor([1, 0])
    returns = torch.tensor([3.0, 1.0])
    loss = objectives.reinforce_loss(logp_all, action, returns)  # baseline 2: advantages +1, -1
    assert float(loss) == pytest.approx(-(1.0 * math.log(0.75) - 1.0 * math.log(0.5)) / 2)
    # importance-weighted: the same gradient while the policy is the behaviour policy ...
    behaviour = logp_all.detach().gather(1, action[:, None]).squeeze(1)
    on_policy = torch.autograd.grad(loss, logp_all)[0]
    weighted = objectives.reinforce_loss(logp_all, action, returns, behaviour)
    assert float(weighted) == pytest.approx(0.0)  # -mean(A * 1), A = +1, -1
    torch.testing.assert_close(torch.autograd.grad(weighted, logp_all)[0], on_policy)
    # ... and, after the policy moved, d/dlogp of -A rho / B = -A rho / B with rho = pi / b, by hand
    drawn_with = torch.log(torch.tensor([0.5, 0.25]))  # rho = 0.75 / 0.5 = 1.5 and 0.5 / 0.25 = 2
    grad = torch.autograd.grad(objectives.reinforce_loss(logp_all, action, returns, drawn_with), logp_all)[0]
    torch.testing.assert_close(grad, torch.tensor([[0.0, -1.0 * 1.5 / 2], [1.0 * 2.0 / 2, 0.0]]))
    ppo = objectives.ppo_loss(logp_all, logp_all.detach().gather(1, action[:, None]).squeeze(1), action,
                          torch.tensor([1.0, -1.0]), torch.tensor([0.0, 0.0]), torch.tensor([1.0, 1.0]),
                          entropy_coef=0.0, normalize_advantages=False)
    assert float(ppo) == pytest.approx(0.0 + 0.5 * 1.0)  # rho = 1: mean(A) = 0; value MSE = 1
    assert float(objectives.sft_loss(torch.tensor([[0.0, 0.0]]), torch.tensor([1]))) == pytest.approx(math.log(2))
    assert float(objectives.rtr_loss(torch.tensor(1.0), torch.tensor(2.0))) == 7.0
    assert float(targets.speed_shaping(torch.tensor(10.0), torch.tensor(7.0))) == pytest.approx(-0.6)


def test_entropy_by_hand_and_finite_gradient_with_masked_candidates():
    from rift_agents.objectives import entropy

    logits = torch.tensor([[0.0, 0.0, float("-inf")], [0.0, math.log(3.0), float("-inf")]],
                          requires_grad=True)
    logp = torch.log_softmax(logits, dim=1)
    h = entropy(logp)
    expected = (math.log(2.0) + -(0.25 * math.log(0.25) + 0.75 * math.log(0.75))) / 2
    assert abs(float(h) - expected) < 1e-6
    h.backward()
    assert torch.all(torch.isfinite(logits.grad))


def test_grpo_weighs_every_candidate_equally_by_default_and_keeps_the_old_weighting_as_a_variant():
    logp_old = torch.log(torch.tensor([[0.7, 0.2, 0.1]]))
    logp = torch.log(torch.tensor([[0.6, 0.3, 0.1]]))  # ratios 6/7, 1.5, 1
    adv = torch.tensor([[1.0, -2.0, 3.0]])
    psi = [6 / 7 * 1.0, 1.5 * -2.0, 1.0 * 3.0]  # inside the clip, or (rho 1.5, A < 0) the unclipped min
    ref = logp_old
    kl = sum(p * math.log(p / q) for p, q in zip([0.6, 0.3, 0.1], [0.7, 0.2, 0.1], strict=True))
    equal = objectives.grpo_loss(logp, logp_old, adv, ref, beta=0.2)
    assert float(equal) == pytest.approx(-sum(psi) / 3 + 0.2 * kl, rel=1e-6)
    old = objectives.grpo_loss(logp, logp_old, adv, ref, beta=0.2, weighting="old")
    assert float(old) == pytest.approx(-(0.7 * psi[0] + 0.2 * psi[1] + 0.1 * psi[2]) + 0.2 * kl, rel=1e-6)
    # GRPO = RIFT without the dual clip, plus the KL term
    rift = objectives.rift_loss(logp, logp_old, adv, dual_clip=None)
    assert float(equal) == pytest.approx(float(rift) + 0.2 * kl, rel=1e-6)


def test_clip_fractions_by_hand():
    ratio = torch.tensor([1.0, 1.3, 0.7, 3.5, 2.5, 4.0])
    adv = torch.tensor([1.0, 1.0, -1.0, -1.0, -1.0, 2.0])
    clipped, dual = objectives.clip_fractions(ratio, adv, clip_eps=0.2, dual_clip=3.0)
    assert float(clipped) == pytest.approx(5 / 6)  # all but the ratio 1
    assert float(dual) == pytest.approx(1 / 6)     # only rho 3.5 with A < 0 is above c = 3
    _, tighter = objectives.clip_fractions(ratio, adv, clip_eps=0.2, dual_clip=2.0)
    assert float(tighter) == pytest.approx(2 / 6)  # rho 3.5 and 2.5
    _, default = objectives.clip_fractions(ratio, adv, clip_eps=0.2, dual_clip=None)
    assert float(default) == pytest.approx(1 / 6)  # would bind at the default c = 3
    assert objectives.DEFAULT_DUAL_CLIP == 3.0
    empty = objectives.clip_fractions(torch.zeros(0), torch.zeros(0), 0.2, 3.0)
    assert float(empty[0]) == 0.0 and float(empty[1]) == 0.0
