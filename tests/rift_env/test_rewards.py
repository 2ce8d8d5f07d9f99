"""The state-wise reward model (SPEC section 8) on hand-worked inputs."""

import numpy as np
import pytest

from rift_env.rewards import STYLES, RewardModel, RewardWeights, StepFeatures


def feats(**kw):
    base = dict(collision=False, offroad=False, speed=10.0, acceleration=0.0, yaw_acceleration=0.0,
                heading_error=0.0, lateral_offset=0.0)
    base.update(kw)
    return StepFeatures(**{k: np.asarray(v) for k, v in base.items()})


def test_presets_equal_the_table():
    assert STYLES["normal"] == RewardWeights(20.0, 5.0, 0.8, 0.5, 0.05, 0.6, 0.0, 0.1, 0.1)
    assert STYLES["aggressive"] == RewardWeights(5.0, 5.0, 0.8, 0.5, 0.05, 0.6, 0.0, 0.2, 0.1)


def test_the_styles_differ_in_the_collision_price_and_the_speed_bonus():
    crash = feats(collision=True, speed=-6.0)  # a collision at 6 m/s (signed speed -6): weight + |v|
    assert RewardModel("normal").terms(crash)["collision"] == pytest.approx(-26.0)
    assert RewardModel("aggressive").terms(crash)["collision"] == pytest.approx(-11.0)
    cruising = feats(speed=10.0)  # 10 m/s, inside (3, 20): weight x 10
    assert RewardModel("normal").terms(cruising)["velocity"] == pytest.approx(1.0)
    assert RewardModel("aggressive").terms(cruising)["velocity"] == pytest.approx(2.0)
    assert {k: v for k, v in RewardModel("normal").terms(cruising).items() if k != "velocity"} == pytest.approx(
        {k: v for k, v in RewardModel("aggressive").terms(cruising).items() if k != "velocity"})


def test_unknown_style_lists_valid_names():
    with pytest.raises(ValueError, match="aggressive") as err:
        RewardModel("sporty")
    assert "normal" in str(err.value)


def test_terms_on_hand_worked_inputs():
    rm = RewardModel("normal")
    t = rm.terms(feats(collision=True, speed=-6.0))
    assert t["collision"] == pytest.approx(-(20.0 + 6.0))
    assert rm.terms(feats(offroad=True))["offroad"] == -5.0
    assert rm.terms(feats(acceleration=4.0, yaw_acceleration=4.0))["comfort"] == 0.0  # boundary: not > 4
    assert rm.terms(feats(acceleration=4.01, yaw_acceleration=-4.01))["comfort"] == pytest.approx(-1.6)
    # velocity: 3 < |v| < 20, strict
    assert rm.terms(feats(speed=3.0))["velocity"] == 0.0
    assert rm.terms(feats(speed=20.0))["velocity"] == 0.0
    assert rm.terms(feats(speed=10.0))["velocity"] == pytest.approx(0.1 * 10.0)
    # align at theta = 0: 0.5 * 0.25
    assert rm.terms(feats())["align"] == pytest.approx(0.125)
    # driving backwards along the line at 10 m/s: 0.5 * (cos pi + 0.05 * 10 cos pi + 0.25 (1 - 2)) by hand
    assert rm.terms(feats(heading_error=np.pi))["align"] == pytest.approx(-0.875)
    # centre: only while cos(theta) > 0.5
    assert rm.terms(feats(heading_error=np.pi / 3 + 1e-6, lateral_offset=1.0))["center"] == 0.0
    assert rm.terms(feats(heading_error=np.pi / 3 - 1e-6, lateral_offset=1.0))["center"] < 0.0
    # 1 m off the line: -0.6 * (1 - 0.05 / e^0.5) = -0.6 * (1 - 0.0303265) by hand
    assert rm.terms(feats(lateral_offset=1.0))["center"] == pytest.approx(-0.5818041, abs=1e-7)
    assert rm.terms(feats(speed=0.0, acceleration=0.0))["timestep"] == 0.0
    assert rm.terms(feats(speed=0.0, acceleration=1.0))["timestep"] == -0.1


def test_total_is_the_sum_and_vectorised():
    rm = RewardModel("aggressive")
    f = StepFeatures(*(np.array(v) for v in ([True, False], [False, True], [5.0, 12.0], [1.0, 5.0], [0.0, 0.0],
                                             [0.1, -0.2], [0.3, -0.4])))
    total = rm(f)
    assert total.shape == (2,)
    np.testing.assert_allclose(total, sum(rm.terms(f).values()))
    assert RewardModel(RewardWeights(a_velocity=0.0)).style == "custom"
    with pytest.raises(ValueError, match="a_bias"):
        RewardWeights(a_bias=float("nan"))
