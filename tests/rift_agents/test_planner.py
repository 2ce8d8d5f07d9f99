"""The Pluto-style planner: shapes, masks, determinism, overfitting, checkpoints, collation."""

import numpy as np
import pytest
import torch

import rift_env
from rift_agents import PlannerConfig, PlutoPolicy, collate, to_actions
from rift_agents.finetune import FinetuneConfig
from rift_agents.planner.batch import concat_batches

SMALL = PlannerConfig(dim=32, heads=2, encoder_layers=1, decoder_layers=1, max_agents=9, max_polylines=16,
                      fourier_frequencies=8)


@pytest.fixture(scope="module")
def observations():
    """First observations of the first CBV of six scenarios (distinct scenes)."""
    env = rift_env.parallel_env()
    out = []
    for seed in range(6):
        obs, _ = env.reset(seed=seed)
        out.append(obs[env.agents[0]])
    return out


def test_shapes_and_candidate_mask(observations):
    torch.manual_seed(0)
    policy = PlutoPolicy(SMALL).eval()
    batch = collate(observations, SMALL)
    out = policy(batch)
    b = len(observations)
    assert out.trajectories.shape == (b, 4, 12, 80, 6) and out.logits.shape == (b, 48)
    assert out.hidden.shape == (b, 4, 12, 32)
    line_mask = torch.as_tensor(np.stack([o["reference_lines_mask"] for o in observations]) > 0)
    assert torch.equal(out.candidate_mask, line_mask.repeat_interleave(12, dim=1))
    probs = out.probabilities
    assert torch.all(probs[~out.candidate_mask] == 0)  # padded candidates get probability 0
    assert torch.allclose(probs.sum(dim=1), torch.ones(b))
    assert torch.isfinite(out.trajectories).all()


def test_padded_values_change_no_output(observations):
    torch.manual_seed(0)
    policy = PlutoPolicy(SMALL).eval()
    batch = collate(observations, SMALL)
    batch.map_mask[:, -4:] = False  # the nearest segments fill the planner's rows: pad the last ones
    out = policy(batch)
    noisy = collate(observations, SMALL)
    noisy.map_mask[:, -4:] = False
    g = torch.Generator().manual_seed(1)
    for name, mask in (("agent_history", ~noisy.agent_mask[..., None, None].expand_as(noisy.agent_history)),
                       ("map", ~noisy.map_mask[..., None, None].expand_as(noisy.map)),
                       ("reference_lines", ~noisy.reference_line_points_mask[..., None].expand_as(noisy.reference_lines))):
        tensor = getattr(noisy, name)
        assert mask.any(), name  # the observation really has padding there
        tensor[mask] = torch.randn(int(mask.sum()), generator=g) * 100
    noisy.agent_history_mask[~noisy.agent_mask] = True
    noisy.agent_category[~noisy.agent_mask] = 2
    out2 = policy(noisy)
    valid = out.candidate_mask
    torch.testing.assert_close(out2.logits[valid], out.logits[valid], rtol=1e-5, atol=1e-5)
    traj_valid = valid.reshape(len(observations), 4, 12)
    torch.testing.assert_close(out2.trajectories[traj_valid], out.trajectories[traj_valid], rtol=1e-5, atol=1e-4)


def test_batch_results_equal_single_results(observations):
    """Masks are built per sample: a batch gives what each sample gives alone (B > 1 mask pitfall)."""
    torch.manual_seed(0)
    policy = PlutoPolicy(SMALL).eval()
    both = policy(collate(observations, SMALL))
    for i, o in enumerate(observations):
        one = policy(collate(o, SMALL))
        torch.testing.assert_close(one.logits[0], both.logits[i], rtol=1e-4, atol=1e-4)


def test_inference_is_deterministic(observations):
    torch.manual_seed(0)
    policy = PlutoPolicy(SMALL).eval()
    batch = collate(observations, SMALL)
    a, b = policy(batch), policy(batch)
    assert torch.equal(a.logits, b.logits) and torch.equal(a.trajectories, b.trajectories)


def test_tiny_batch_overfits(observations):
    torch.manual_seed(0)
    # arbitrary targets need the direct regression (the kinematic decoding: test_planner_decoding.py)
    config = PlannerConfig(**{**SMALL.to_dict(), "dropout": 0.0, "state_dropout": 0.0, "decoding": "absolute"})
    policy = PlutoPolicy(config).train()
    batch = collate(observations, SMALL)
    b = len(observations)
    target_traj = torch.randn(b, 80, 6) * 3
    target_idx = torch.randint(0, 12, (b,))  # modes of line 0, always valid
    # lr 1e-3 with clipped gradients: at 3e-3 Adam's loss spikes, and whether it has recovered after a
    # fixed number of steps depends on the thread count's rounding
    opt = torch.optim.Adam(policy.parameters(), lr=1e-3)

    def loss_fn():
        out = policy(batch)
        chosen = PlutoPolicy.gather(out, target_idx)
        return torch.nn.functional.smooth_l1_loss(chosen, target_traj) + torch.nn.functional.cross_entropy(
            out.logits, target_idx)

    first = float(loss_fn().detach())
    for _ in range(250):
        opt.zero_grad()
        loss = loss_fn()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), 1.0)
        opt.step()
    policy.eval()
    with torch.no_grad():
        assert float(loss_fn()) < 0.1 * first


def test_checkpoint_round_trip(tmp_path, observations):
    torch.manual_seed(0)
    policy = PlutoPolicy(SMALL).eval()
    path = tmp_path / "p.pt"
    policy.save(path, extra={"note": "test"})
    loaded = PlutoPolicy.load(path)
    assert loaded.config == SMALL and loaded.checkpoint_extra == {"note": "test"}
    for (k, v), (k2, v2) in zip(policy.state_dict().items(), loaded.state_dict().items(), strict=True):
        assert k == k2 and torch.equal(v, v2)
    batch = collate(observations, SMALL)
    assert torch.equal(policy(batch).logits, loaded(batch).logits)


def test_collation_round_trip(observations):
    batch = collate(observations, SMALL)
    for i, o in enumerate(observations):
        np.testing.assert_array_equal(batch.agent_history[i].numpy(), o["agent_history"][:SMALL.max_agents])
        np.testing.assert_array_equal(batch.map_mask[i].numpy(), o["map_mask"][:SMALL.max_polylines] > 0)
        np.testing.assert_array_equal(batch.reference_lines[i].numpy(), o["reference_lines"])
    stacked = {k: np.stack([o[k] for o in observations]) for k in observations[0]}
    again = collate(stacked, SMALL)
    assert torch.equal(again.agent_history, batch.agent_history)
    assert len(concat_batches([batch.index(slice(0, 2)), batch.index(slice(2, None))])) == len(batch)
    traj = torch.randn(3, 80, 6)
    actions = to_actions(traj, channels=6)
    assert actions.shape == (3, 80, 6) and np.allclose(np.hypot(actions[..., 2], actions[..., 3]), 1.0, atol=1e-5)
    np.testing.assert_array_equal(to_actions(traj, channels=2), traj[..., :2].numpy())
    with pytest.raises(ValueError, match="nested"):
        collate({k: v.reshape(-1) for k, v in observations[0].items()}, SMALL)


def test_planner_drives_cbvs_and_the_av(observations):
    torch.manual_seed(0)
    policy = PlutoPolicy(SMALL).eval()

    def act(obs):
        with torch.no_grad():
            out = policy(collate(obs, SMALL))
        return to_actions(PlutoPolicy.gather(out, PlutoPolicy.select(out)))[0]

    env = rift_env.parallel_env(av_policy=act)
    obs, _ = env.reset(seed=2)
    for _ in range(3):
        if not env.agents:
            break
        obs, rewards, *_ = env.step({a: act(obs[a]) for a in env.agents})
        assert all(np.isfinite(r) for r in rewards.values())


def test_config_validation_and_presets():
    from rift_agents import PRESETS

    with pytest.raises(ValueError, match="divisible"):
        PlannerConfig(dim=30, heads=4)
    with pytest.raises(ValueError, match="unknown"):
        PlannerConfig.from_dict({"width": 3})
    assert PRESETS["published"].dim == 128 and PRESETS["published"].encoder_layers == 4
    with pytest.raises(FileNotFoundError, match="available"):
        PlutoPolicy.from_pretrained("nope")


def test_the_default_bundled_planner_is_the_five_scenario_one():
    from rift_agents.agent import IntersectionAgent, PlannerAgent, ScenariosAgent
    from rift_agents.planner.model import DEFAULT_PRETRAINED, bundled_checkpoint

    assert DEFAULT_PRETRAINED == "scenarios"
    assert bundled_checkpoint() == bundled_checkpoint("default") == bundled_checkpoint("scenarios")
    assert bundled_checkpoint().name == "pluto_scenarios.pt"
    weights = PlutoPolicy.from_pretrained("scenarios").state_dict()
    for agent in (PlannerAgent(), ScenariosAgent()):
        assert all(torch.equal(v, weights[k]) for k, v in agent.policy.state_dict().items())
    assert IntersectionAgent().policy.config.decoding == "absolute"
    with pytest.raises(FileNotFoundError, match="intersection"):
        FinetuneConfig(pretrained="nope")


@pytest.fixture(scope="module")
def new_demonstrations():
    """Intersection demonstrations of seeds no pre-training run recorded (those start at 0)."""
    from rift_agents.imitation import DemoConfig, collect_demos

    return collect_demos(DemoConfig(episodes=2, seed=90_000, record_every=10, per_step=3, scenarios=("intersection",)),
                         progress=False)


@pytest.mark.parametrize("name", ["intersection", "scenarios"])
def test_bundled_checkpoint_loads_offline_and_drives(observations, new_demonstrations, name):
    from rift_agents.imitation import open_loop_quality

    policy = PlutoPolicy.from_pretrained(name)
    assert policy.config.decoding == {"intersection": "absolute", "scenarios": "anchored"}[name]
    assert not policy.training
    # recomputed on demonstrations it never saw: its top-1 endpoint beats driving on at constant speed
    quality = open_loop_quality(policy, new_demonstrations)
    assert len(quality["fde"]) >= 50
    assert quality["fde"].mean() < 0.75 * quality["cv_fde"].mean(), (quality["fde"].mean(), quality["cv_fde"].mean())
    out = policy(collate(observations, policy.config))
    assert torch.isfinite(out.trajectories).all() and torch.isfinite(out.logits[out.candidate_mask]).all()
    from rift_agents.agent import PlannerAgent

    agent = PlannerAgent(policy)
    action = agent(observations[0])
    assert action.shape == (80, 2) and np.all(np.isfinite(action))
    assert agent.act_batch(observations).shape == (len(observations), 80, 2)


def test_the_state_token_tells_motorway_speeds_apart():
    from rift_agents.planner.layers import StateEncoder

    torch.manual_seed(0)
    enc = StateEncoder(3, 32, 8)
    speeds = torch.tensor([[10.0, 0.0, 0.0], [20.0, 0.0, 0.0], [30.0, 0.0, 0.0]])
    keep = torch.ones_like(speeds, dtype=torch.bool)
    tokens = torch.nn.functional.layer_norm(enc(speeds, keep), (32,))  # as the transformer sees them
    assert torch.cdist(tokens, tokens)[0, 1:].min() > 0.5
    # a hidden component has its own learned stand-in, not the embedding of a zero value
    hidden = keep.clone()
    hidden[:, 0] = False
    zero = speeds.clone()
    zero[:, 0] = 0.0
    assert not torch.allclose(enc(speeds, hidden), enc(zero, keep))
    torch.testing.assert_close(enc(speeds, hidden)[0], enc(speeds, hidden)[2])  # the speed is not seen


def test_checkpoints_without_a_state_encoder_load_as_mlp(tmp_path, observations):
    assert PlannerConfig().state_encoder == "fourier"
    legacy = {k: v for k, v in SMALL.to_dict().items() if k != "state_encoder"}
    assert PlannerConfig.from_dict(legacy).state_encoder == "mlp"
    assert PlannerConfig.from_dict(SMALL.to_dict()).state_encoder == "fourier"
    with pytest.raises(ValueError, match="state_encoder"):
        PlannerConfig(state_encoder="lstm")
    torch.manual_seed(0)
    old = PlutoPolicy(PlannerConfig(**{**SMALL.to_dict(), "state_encoder": "mlp"}))
    old.save(tmp_path / "old.pt")
    loaded = PlutoPolicy.load(tmp_path / "old.pt")
    assert loaded.config.state_encoder == "mlp"
    batch = collate(observations, SMALL)
    torch.testing.assert_close(loaded.eval()(batch).logits, old.eval()(batch).logits)
