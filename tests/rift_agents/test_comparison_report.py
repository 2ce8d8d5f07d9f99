"""The comparison report: differences with intervals worked out independently, the verdict rules by
hand, and the whole markdown from a record folder."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.stats
from synthetic_records import synthetic, write_av_record, write_record_dir

from rift_agents.evaluation import (
    BootstrapConfig,
    Episode,
    Estimate,
    paired_comparison,
    paired_difference,
    report_of,
)
from rift_agents.evaluation.comparison_report import (
    CLAIMS,
    Claim,
    Prediction,
    Records,
    av_claim_result,
    av_difference,
    av_table,
    claims_table,
    delta_totals,
    difference,
    estimate,
    judge,
    load_av_records,
    outcome,
    results_markdown,
    verdict,
)

BOOTSTRAP = BootstrapConfig(resamples=200)
EPISODES = [Episode(("merge", "town")[i % 2], 1_000_000 + i) for i in range(12)]


def _report(rng, scale: float = 1.0):
    records = [synthetic(rng, 30) for _ in EPISODES]
    for r in records:
        r.distance[:] *= scale
    return report_of(records, EPISODES, bootstrap=BOOTSTRAP)


@pytest.fixture(scope="module")
def records(tmp_path_factory):
    rng = np.random.default_rng(11)
    root = tmp_path_factory.mktemp("record")
    base = _report(rng)
    runs = {"rift": [_report(rng, 2.0) for _ in range(3)], "ppo": [_report(rng) for _ in range(3)],
            "rift-kl": [_report(rng)]}
    rounds = [{"clip_fraction": 0.1, "dual_clip_fraction": 0.0, "ratio_max": 1.5},
              {"clip_fraction": 0.3, "dual_clip_fraction": 0.02, "ratio_max": 3.5}]
    write_record_dir(root, base, runs, rounds)
    return Records.load(root), base, runs


def test_a_ratio_metric_difference_is_the_paired_bootstrap_of_the_mean_run(records):
    loaded, base, runs = records
    one = difference(loaded, "rift-kl", "pluto", "CPK", BOOTSTRAP)
    assert one == paired_difference(runs["rift-kl"][0], base, keys=("CPK",), bootstrap=BOOTSTRAP).metrics["CPK"]
    # three runs: RP (the total distance) is the mean run's, against the one pre-trained evaluation
    rp = difference(loaded, "rift", "pluto", "RP", BOOTSTRAP)
    by_hand = np.mean([sum(r.distance.sum() for r in run.records) for run in runs["rift"]]) \
        - sum(r.distance.sum() for r in base.records)
    assert rp.mean == pytest.approx(by_hand) and rp.excludes_zero and rp.ci_low > 0  # twice the distance
    assert estimate(loaded, "rift", "RP", BOOTSTRAP).mean == pytest.approx(
        np.mean([run.metrics["RP"].mean for run in runs["rift"]]))


def test_a_distribution_statistic_difference_is_welchs_interval_over_the_runs(records):
    loaded, base, runs = records
    a = np.array([run.metrics["S-WD"].mean for run in runs["rift"]])
    b = np.array([run.metrics["S-WD"].mean for run in runs["ppo"]])
    diff = difference(loaded, "rift", "ppo", "S-WD", BOOTSTRAP)
    # Welch by hand: the Welch-Satterthwaite degrees of freedom and the t quantile
    va, vb = a.var(ddof=1) / 3, b.var(ddof=1) / 3
    df = (va + vb) ** 2 / (va ** 2 / 2 + vb ** 2 / 2)
    half = scipy.stats.t.ppf(0.975, df) * math.sqrt(va + vb)
    assert diff.mean == pytest.approx(a.mean() - b.mean())
    assert (diff.ci_low, diff.ci_high) == pytest.approx((a.mean() - b.mean() - half, a.mean() - b.mean() + half))
    # against the single pre-trained evaluation: a one-sample interval; two single runs: none
    c = a - base.metrics["S-WD"].mean
    against = difference(loaded, "rift", "pluto", "S-WD", BOOTSTRAP)
    half = scipy.stats.t.ppf(0.975, 2) * c.std(ddof=1) / math.sqrt(3)
    assert (against.ci_low, against.ci_high) == pytest.approx((c.mean() - half, c.mean() + half))
    # one run against the pre-trained planner: the run's own paired comparison; two single runs: no interval
    single = difference(loaded, "rift-kl", "pluto", "S-WD", BOOTSTRAP)
    own = Estimate.from_dict(paired_comparison(runs["rift-kl"][0], base)["difference"]["S-WD"])
    assert single == own and math.isfinite(own.ci_low)
    reverse = difference(loaded, "pluto", "rift-kl", "S-WD", BOOTSTRAP)
    assert (reverse.mean, reverse.ci_low, reverse.ci_high) == (-own.mean, -own.ci_high, -own.ci_low)
    rp_only = Records(loaded.baselines, {"rift-kl": loaded.runs["rift-kl"], "rs": loaded.runs["rift-kl"]})
    assert math.isnan(difference(rp_only, "rift-kl", "rs", "S-WD").ci_low)
    assert difference(loaded, "rs", "pluto", "S-WD") is None  # no run of rs


def test_outcomes_follow_the_metric_direction():
    up, down, zero = Estimate(1.0, 0.5, 1.5, 9), Estimate(-1.0, -1.5, -0.5, 9), Estimate(0.1, -0.5, 0.7, 9)
    assert outcome(Prediction("a", "b", "CPK", "better"), down) == "as claimed"  # fewer collisions
    assert outcome(Prediction("a", "b", "CPK", "better"), up) == "opposite"
    assert outcome(Prediction("a", "b", "RP", "better"), up) == "as claimed"
    assert outcome(Prediction("a", "b", "CPK", "higher"), up) == "as claimed"
    assert outcome(Prediction("a", "b", "RP", "lower"), up) == "opposite"
    assert outcome(Prediction("a", "b", "RP", "better"), zero) == "not significant"
    with pytest.raises(ValueError, match="no better direction"):
        Prediction("a", "b", "Jerk", "better")
    with pytest.raises(ValueError, match="unknown metric"):
        Prediction("a", "b", "XYZ", "higher")


def test_the_verdict_rules_by_hand():
    one = Claim("c", "c", (Prediction("a", "b", "RP", "higher"),) * 2, "all")
    assert verdict(one, ["as claimed", "as claimed"]) == "reproduced"
    assert verdict(one, ["as claimed", "not significant"]) == "inconclusive"
    assert verdict(one, ["as claimed", "opposite"]) == "not reproduced"
    assert verdict(one, ["as claimed", None]) == "pending"
    many = Claim("m", "m", (Prediction("a", "b", "RP", "higher"),) * 4, "majority")
    assert verdict(many, ["as claimed"] * 3 + ["not significant"]) == "reproduced"
    assert verdict(many, ["as claimed"] * 2 + ["not significant"] * 2) == "inconclusive"  # half is no majority
    assert verdict(many, ["as claimed"] * 3 + ["opposite"]) == "inconclusive"
    assert verdict(many, ["as claimed", "opposite"] + ["not significant"] * 2) == "not reproduced"
    assert verdict(many, ["not significant"] * 4) == "inconclusive"
    with pytest.raises(ValueError, match="predictions"):
        verdict(many, ["as claimed"])


def test_claims_name_recorded_methods_and_wait_for_missing_runs(records):
    loaded, _, _ = records
    from rift_agents.methods import METHODS

    assert all(t.a in METHODS or t.a == "pluto" for c in CLAIMS for t in c.predictions)
    assert all(t.b in METHODS or t.b == "pluto" for c in CLAIMS for t in c.predictions)
    results = {r.claim.key: r for r in judge(loaded, bootstrap=BOOTSTRAP)}
    assert results["rift-improves"].verdict != "pending" and results["rift-improves"].missing == ()
    assert results["rift-best"].verdict == "pending" and "grpo" in results["rift-best"].missing
    # rift drives twice the distance of the pre-trained planner: its RP test is as claimed
    rp = [o for t, o in zip(results["rift-improves"].claim.predictions, results["rift-improves"].outcomes, strict=True)
          if t.metric == "RP"]
    assert rp == ["as claimed"]


def test_the_report_has_every_table_and_the_verdicts(records):
    loaded, _, _ = records
    text = results_markdown(loaded, BOOTSTRAP, source="somewhere")
    assert "`python examples/write_results.py --record-dir somewhere`" in text
    assert "| Pluto (pre-trained) | 1 |" in text and "| RIFT-Pluto | 3 |" in text and "| PPO-Pluto | 3 |" in text
    assert "| RIFT, with KL (beta 0.2) | 1 |" in text  # in the ablations, against RIFT
    assert "Difference to RIFT-Pluto on the same scenarios" in text
    assert "| RIFT-Pluto | 3 | 0.1, 0.3 | 0, 0.02 | 3.5 |" in text  # the clip fractions by round
    assert "**pending** | – | waiting for runs of grpo, reinforce, rs, rtr, sft |" in text
    assert "Runs recorded: 7 of 48" in text and "code 0123456" in text
    assert "No run of these methods is recorded yet." in text  # the adversarial baselines
    assert "nan" not in text.lower()


def test_the_write_results_example_writes_the_report(tmp_path):
    from example_loader import load_example

    example = load_example("write_results")
    output = tmp_path / "results.md"
    record_dir = tmp_path / "record"
    rng = np.random.default_rng(3)
    write_record_dir(record_dir, _report(rng), {"rift": [_report(rng)]})
    text = example.main(example.Args(record_dir=str(record_dir), output=str(output), resamples=50))
    assert output.read_text() == text and "| RIFT-Pluto | 1 |" in text


# --- Table 2 -------------------------------------------------------------------------------------------
def _av_report(rng, ds: float):
    return report_of([synthetic(rng, 10, ds=float(np.clip(ds + rng.normal() * 5, 0, 100))) for _ in EPISODES],
                     EPISODES, bootstrap=BOOTSTRAP)


@pytest.fixture(scope="module")
def av_records(tmp_path_factory):
    rng = np.random.default_rng(5)
    root = tmp_path_factory.mktemp("av")
    reports = {}
    for folder, ref_ds, av_ds in (("rift-seed0", 90.0, 40.0), ("rift-seed1", 88.0, 42.0), ("pretrained", 70.0, 65.0)):
        reference, av = _av_report(rng, ref_ds), _av_report(rng, av_ds)
        write_av_record(root, folder, "rift_env.avs:IDMOnlyAV", av, reference)
        reports[folder] = (av, reference)
    return load_av_records(root), reports


def test_table_2_differences_are_paired_by_route(av_records):
    loaded, reports = av_records
    assert set(loaded) == {"rift", "pluto"} and [r.seed for r in loaded["rift"]["rift_env.avs:IDMOnlyAV"]] == [0, 1]
    ds = {k: (np.array([r.driving_score for r in av.records]), np.array([r.driving_score for r in ref.records]))
          for k, (av, ref) in reports.items()}
    # the delta of one run, by hand
    run = loaded["pluto"]["rift_env.avs:IDMOnlyAV"][0]
    delta = delta_totals(run.av_totals, run.reference_totals).estimates(BOOTSTRAP)[0]["DS"]
    assert delta.mean == pytest.approx(np.mean(ds["pretrained"][0] - ds["pretrained"][1]))
    # RIFT's ΔDS (the mean of its two seeds, route by route) minus the pre-trained planner's
    rift_delta = np.mean([ds[k][0] - ds[k][1] for k in ("rift-seed0", "rift-seed1")], axis=0)
    diff = av_difference(loaded, Prediction("rift", "pluto", "DS", "lower", av="rift_env.avs:IDMOnlyAV"), BOOTSTRAP)
    assert diff.mean == pytest.approx(np.mean(rift_delta - (ds["pretrained"][0] - ds["pretrained"][1])))
    assert diff.ci_high < 0  # RIFT's CBVs cost the AV about 45 points more
    reference = av_difference(loaded, Prediction("rift", "pluto", "DS", "better"), BOOTSTRAP)
    assert reference.mean == pytest.approx(np.mean(np.mean([ds[k][1] for k in ("rift-seed0", "rift-seed1")], axis=0)
                                                   - ds["pretrained"][1]))


def test_table_2_rows_and_the_claim(av_records, records):
    loaded, _ = av_records
    rows = av_table(loaded, BOOTSTRAP)
    assert rows[0].startswith("| CBV method | runs | reference AV: DS | reference AV: BR | IDMOnlyAV: DS | IDMOnlyAV: ΔDS |")
    assert rows[2].startswith("| Pluto (pre-trained) | 1 |") and rows[3].startswith("| RIFT-Pluto | 2 |")
    result = av_claim_result(loaded, BOOTSTRAP)
    assert [p.metric for p in result.claim.predictions] == ["DS", "BR", "DS"]
    assert result.outcomes[0] == "as claimed" and result.outcomes[2] == "as claimed"
    assert av_claim_result({}, BOOTSTRAP).verdict == "pending"
    text = results_markdown(records[0], BOOTSTRAP, av_records=loaded)
    assert "## Table 2: the AVs under each CBV method" in text and "| RIFT-Pluto | 2 |" in text
    assert "RIFT traffic gives the reference AV the highest DS" in text
    # the evidence names the reference AV's metrics and each AV's ΔDS apart
    evidence = "\n".join(claims_table([result]))
    assert "DS rift - pluto:" in evidence and "BR rift - pluto:" in evidence and "ΔDS of IDMOnlyAV rift - pluto:" in evidence


def test_the_av_claim_names_the_missing_av_cells(av_records):
    """A learned AV recorded under RIFT's CBVs only: the claim waits for that AV's cell of the other method."""
    loaded, _ = av_records
    partial = {m: dict(by_av) for m, by_av in loaded.items()}
    partial["rift"]["mypkg:OtherAV"] = partial["rift"]["rift_env.avs:IDMOnlyAV"]
    result = av_claim_result(partial, BOOTSTRAP)
    assert result.verdict == "pending" and result.missing == ("pluto with OtherAV",)
    assert "waiting for the AV cells pluto with OtherAV" in "\n".join(claims_table([result]))


def test_a_claim_whose_differences_are_exactly_zero_says_so():
    from rift_agents.evaluation.comparison_report import ClaimResult

    claim = next(c for c in CLAIMS if c.key == "dual-clip")
    zero = Estimate(0.0, 0.0, 0.0, 200, 2)
    result = ClaimResult(claim, (zero,), (outcome(claim.predictions[0], zero),), "inconclusive")
    assert result.outcomes == ("not significant",)
    assert "exactly zero: the two runs gave the same value on every scenario" in "\n".join(claims_table([result]))
    small = Estimate(0.01, -0.02, 0.04, 200, 2)
    assert "exactly zero" not in "\n".join(claims_table([ClaimResult(claim, (small,), ("not significant",),
                                                                     "inconclusive")]))
