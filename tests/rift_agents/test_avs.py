"""The bundled learned AVs (rift_agents.avs) load without pickle and drive the AV as av_policy=."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from rift_agents.avs import BUNDLED_PLANNER_AV, BUNDLED_PPO_AV, PPO_AV_FORMAT, PPOAV, PlannerAV, load_ppo_av
from rift_env.config import make_config
from rift_env.envs.core import RiftSimulation
from rift_env.sim.world import AV_ID


def drive(av_policy, steps: int = 30, seed: int = 11) -> tuple[RiftSimulation, float]:
    """The simulation after ``steps`` steps with ``av_policy`` driving the AV, and how far it moved [m]."""
    sim = RiftSimulation(make_config(), av_policy=av_policy)
    sim.reset_traffic(seed)
    start = sim.world.av.position.copy()
    for _ in range(steps):
        sim.advance({})
    return sim, float(np.linalg.norm(sim.world.av.position - start))


def test_the_bundled_ppo_av_is_weights_only_and_drives_on_default_sizes():
    payload = torch.load(BUNDLED_PPO_AV, weights_only=True)  # no pickled code in the file
    assert payload["format"] == PPO_AV_FORMAT
    bundle = load_ppo_av(BUNDLED_PPO_AV)
    defaults = make_config()
    for name in ("max_agents", "history_frames", "reference_line_points"):  # evaluate_av.py's env is larger
        assert getattr(defaults, name) >= bundle.env_fields[name], name
    for name in ("scenario", "dt", "max_reference_lines", "reference_line_spacing"):
        assert getattr(defaults, name) == bundle.env_fields[name], name
    av = PPOAV()
    sim, moved = drive(av)
    assert moved > 1.0
    action = av(sim.observe(AV_ID))
    assert action.shape == (80, 2) and np.all(np.isfinite(action))
    assert 0 <= av.target_speed_index(sim.observe(AV_ID)) < bundle.env_fields["n_lon"]


def test_the_ppo_av_samples_from_the_policy_distribution_reproducibly():
    from scipy.stats import chisquare

    sim, _ = drive(PPOAV(), steps=10)
    obs = sim.observe(AV_ID)
    greedy = PPOAV()
    probs = greedy.action_probabilities(obs)
    assert probs.shape == (greedy.bundle.env_fields["n_lon"],) and abs(probs.sum() - 1.0) < 1e-6
    with torch.no_grad():  # SB3's own deterministic action is the most probable one
        sb3_action, _ = greedy.policy.predict(greedy.features(obs), deterministic=True)
    assert greedy.target_speed_index(obs) == int(np.asarray(sb3_action).reshape(-1)[0]) == int(np.argmax(probs))
    draws = [PPOAV(sample=True, seed=3) for _ in range(2)]
    first = [draws[0].target_speed_index(obs) for _ in range(4000)]
    assert first[:50] == [draws[1].target_speed_index(obs) for _ in range(50)]  # same seed, same actions
    counts = np.bincount(first, minlength=len(probs))
    support = probs > 1e-3
    assert counts[~support].sum() <= 2
    expected = probs[support] / probs[support].sum() * counts[support].sum()
    assert chisquare(counts[support], expected).pvalue > 1e-3


def test_the_agent_set_ppo_av_loads_its_encoder_and_drives():
    from rift_agents.av_encoders import AgentSetEncoder
    from rift_agents.avs import AGENT_SET_PPO_AV

    torch.load(AGENT_SET_PPO_AV, weights_only=True)  # no pickled code in the file
    av = PPOAV(AGENT_SET_PPO_AV, sample=True, seed=0)
    assert av.bundle.encoder == "agent_set" and isinstance(av.policy.features_extractor, AgentSetEncoder)
    sim, moved = drive(av)
    assert moved > 1.0
    probs = av.action_probabilities(sim.observe(AV_ID))
    assert probs.shape == (av.bundle.env_fields["n_lon"],) and abs(probs.sum() - 1.0) < 1e-6


def test_a_file_of_another_format_is_refused(tmp_path):
    path = tmp_path / "other.pt"
    torch.save({"format": "something else"}, path)
    with pytest.raises(ValueError, match="is not a PPO AV bundle"):
        load_ppo_av(path)


@pytest.mark.parametrize("decoding", [None, "anchored"])
def test_the_bundled_planner_av_drives(decoding):
    av = PlannerAV(decoding=decoding)
    assert av.policy.config.decoding == (decoding or av.policy.config.decoding)
    assert av.policy.checkpoint_extra["report"]["args"]["demos"]  # trained on its own demonstrations
    assert BUNDLED_PLANNER_AV.is_file()
    _, moved = drive(av, steps=20)
    assert moved > 1.0


def test_reference_lines_trained_at_a_coarser_spacing_are_read_every_kth_point():
    from rift_agents.avs import line_stride

    fine, coarse = (RiftSimulation(make_config(reference_line_spacing=s, reference_line_points=n))
                    for s, n in ((1.0, 120), (3.0, 10)))
    for sim in (fine, coarse):
        sim.reset_traffic(5)
    a, b = fine.observe(AV_ID), coarse.observe(AV_ID)
    assert line_stride(a, 3.0) == 3 and line_stride(a, 1.0) == 1 and line_stride(b, 3.0) == 1
    with pytest.raises(ValueError, match="reference_line_spacing=2.5"):
        line_stride(a, 2.5)
    # the route's own line (line 0), every point; the other lines can differ in which lanes they are
    # (TRUNCATIONS: lines that part only beyond 30 m are one line at the coarse sizes)
    assert (a["reference_line_points_mask"][0, ::3][:10] > 0).all() and (b["reference_line_points_mask"][0] > 0).all()
    np.testing.assert_allclose(a["reference_lines"][0, ::3][:10], b["reference_lines"][0], atol=0.05)


def test_the_agent_set_av_draws_are_seeded_by_the_observation():
    """``AgentSetPPOAV`` (``seeding="observation"``): an observation gets the same action whatever was
    drawn before, and over seeds the draws follow the policy's probabilities."""
    from scipy.stats import chisquare

    from rift_agents.avs import AGENT_SET_PPO_AV, AgentSetPPOAV
    from rift_env.config import resolve_callable

    av = resolve_callable("--av", "rift_agents.avs:AgentSetPPOAV")
    assert isinstance(av, AgentSetPPOAV) and av.sample and av.seeding == "observation"
    sim, _ = drive(PPOAV(AGENT_SET_PPO_AV), steps=10)
    obs = [sim.observe(AV_ID)]
    sim.advance({})
    obs.append(sim.observe(AV_ID))
    forward = [av.target_speed_index(o) for o in obs * 3]
    backward = [AgentSetPPOAV().target_speed_index(o) for o in (obs * 3)[::-1]]
    assert forward == backward[::-1] and forward[:2] * 3 == forward
    probs = av.action_probabilities(obs[0])
    draws = []
    for seed in range(500):
        av.seed = seed
        draws.append(av.target_speed_index(obs[0]))
    counts = np.bincount(draws, minlength=len(probs))
    support = probs > 1e-3
    assert counts[~support].sum() <= 2
    expected = probs[support] / probs[support].sum() * counts[support].sum()
    assert chisquare(counts[support], expected).pvalue > 1e-3
    with pytest.raises(ValueError, match="seeding"):
        PPOAV(seeding="per call")
