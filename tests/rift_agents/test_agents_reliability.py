"""Reliability of checkpoints, run state and resume: nothing is unpickled, writes are atomic, damaged or
foreign files are refused with clear errors, and a resumed run equals the uninterrupted one."""

from __future__ import annotations

import dataclasses
import json
import random
import re
import shutil
import time
import warnings
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
from example_loader import load_example

import rift_agents.finetune as finetune_module
from rift_agents import PlannerConfig, PlutoPolicy
from rift_agents.collection import CollectConfig, Transitions, load_transitions, save_transitions
from rift_agents.evaluation import BootstrapConfig, Episode, report_of
from rift_agents.finetune import (
    Evaluation,
    FinetuneConfig,
    config_differences,
    finetune,
    load_evaluations,
    read_evaluation,
    save_evaluation,
)
from rift_agents.planner import PlannerBatch
from rift_agents.planner.model import bundled_checkpoint
from rift_agents.run_state import load_run_state
from rift_agents.update import TrainConfig
from rift_env.io import atomic_path, atomic_write_bytes, atomic_write_json, atomic_write_text
from rift_env.metrics import EpisodeRecord
from rift_env.metrics.recorder import episode_record_from_dict, episode_record_to_dict

REPO = Path(__file__).resolve().parents[2]
BUNDLED = REPO / "packages" / "rift_agents" / "checkpoints" / "pluto_scenarios.pt"  # the default
SMALL = PlannerConfig(dim=32, heads=2, encoder_layers=1, decoder_layers=1, max_agents=9, max_polylines=16,
                      fourier_frequencies=8)


# --- helpers -------------------------------------------------------------------------------------
def _payload(marker: Path) -> bytes:
    """Pickle bytes (protocol 0, written by hand) whose loading calls ``open(marker, "w")``: the file
    appears if and only if something unpickles them."""
    return f"cbuiltins\nopen\n(V{marker}\nVw\ntR.".encode()


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if ".tmp" in p.name)


def _tensor_data_span(path: Path) -> tuple[int, int]:
    """Byte offsets ``[start, end)`` of the largest tensor's raw data inside a torch zip file."""
    with zipfile.ZipFile(path) as zf:
        info = max((i for i in zf.infolist() if "/data/" in i.filename), key=lambda i: i.file_size)
        assert info.compress_type == zipfile.ZIP_STORED
    raw = path.read_bytes()
    header = info.header_offset
    name_length = int.from_bytes(raw[header + 26:header + 28], "little")
    extra_length = int.from_bytes(raw[header + 28:header + 30], "little")
    start = header + 30 + name_length + extra_length
    return start, start + info.file_size


def _flip_bytes(path: Path, count: int, seed: int = 0) -> None:
    """Invert ``count`` bytes of the largest tensor's data (the zip container stays readable)."""
    start, end = _tensor_data_span(path)
    assert end - start >= count
    raw = bytearray(path.read_bytes())
    for i in random.Random(seed).sample(range(start, end), count):
        raw[i] ^= 0xFF
    path.write_bytes(bytes(raw))


def _assert_same_weights(a: dict, b: dict) -> None:
    assert list(a) == list(b)
    for key in a:
        assert torch.equal(a[key], b[key]), key


# --- atomic writes ---------------------------------------------------------------------------------
def test_atomic_writes_replace_the_whole_file_or_nothing(tmp_path):
    target = tmp_path / "report.json"
    atomic_write_json(target, {"a": [1, 2.5]}, indent=1)
    assert json.loads(target.read_text()) == {"a": [1, 2.5]}
    atomic_write_text(tmp_path / "t.md", "± –\n")
    assert (tmp_path / "t.md").read_bytes() == "± –\n".encode()
    atomic_write_bytes(target, b"old")
    with pytest.raises(RuntimeError, match="writer failed"), atomic_path(target) as temporary:
        assert temporary.parent == tmp_path and temporary.suffix == ".json" and temporary != target
        temporary.write_bytes(b"partial")
        raise RuntimeError("writer failed")
    assert target.read_bytes() == b"old" and _leftovers(tmp_path) == []
    # a fresh file gets the permissions of an ordinary write
    (tmp_path / "plain").write_bytes(b"")
    atomic_write_bytes(tmp_path / "atomic", b"")
    assert (tmp_path / "atomic").stat().st_mode == (tmp_path / "plain").stat().st_mode


def test_a_checkpoint_save_that_fails_midway_leaves_the_old_checkpoint(tmp_path, monkeypatch):
    torch.manual_seed(0)
    policy = PlutoPolicy(SMALL)
    path = tmp_path / "planner.pt"
    policy.save(path)
    before = path.read_bytes()

    def dying_save(obj, f, *args, **kwargs):  # the process dies after writing part of the file
        Path(f).write_bytes(before[:1000])
        raise OSError("no space left on device")

    monkeypatch.setattr(torch, "save", dying_save)
    with pytest.raises(OSError, match="no space"):
        PlutoPolicy(SMALL).save(path)
    monkeypatch.undo()
    assert path.read_bytes() == before and _leftovers(tmp_path) == []
    _assert_same_weights(PlutoPolicy.load(path).state_dict(), policy.state_dict())


# --- checkpoints -----------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["default", "intersection", "av_intersection"])
def test_the_bundled_checkpoints_have_valid_checksums(name):
    data = torch.load(bundled_checkpoint(name), weights_only=True)
    assert re.fullmatch(r"[0-9a-f]{64}", data["sha256"])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        policy = PlutoPolicy.from_pretrained(name)
    _assert_same_weights(policy.state_dict(), data["state_dict"])


def test_flipped_bytes_in_the_bundled_checkpoint_are_refused(tmp_path):
    path = tmp_path / "pluto_scenarios.pt"
    shutil.copy(BUNDLED, path)
    _flip_bytes(path, 4000)
    damaged = torch.load(path, weights_only=True)["state_dict"]  # the container still opens and loads
    intact = torch.load(BUNDLED, weights_only=True)["state_dict"]
    assert sum(not torch.equal(damaged[k], intact[k]) for k in intact) == 1  # so the checksum must catch it
    with pytest.raises(ValueError, match=r"pluto_scenarios\.pt.*corrupted or modified"):
        PlutoPolicy.load(path)


def test_modified_metadata_is_refused(tmp_path):
    data = torch.load(BUNDLED, weights_only=True)
    data["extra"]["report"]["minutes"] = 1.0
    torch.save(data, tmp_path / "edited.pt")
    with pytest.raises(ValueError, match="corrupted or modified"):
        PlutoPolicy.load(tmp_path / "edited.pt")


def test_non_finite_weights_are_refused_even_with_a_valid_checksum(tmp_path):
    policy = PlutoPolicy(SMALL)
    with torch.no_grad():
        for p in policy.parameters():
            p.fill_(float("nan"))
    policy.save(tmp_path / "nan.pt")
    with pytest.raises(ValueError, match=r"nan\.pt holds non-finite weights"):
        PlutoPolicy.load(tmp_path / "nan.pt")


@pytest.mark.parametrize("content", ["empty", "random", "pickle", "truncated"])
def test_a_file_that_is_not_a_checkpoint_gives_a_clear_error(tmp_path, content):
    path, marker = tmp_path / "model.pt", tmp_path / "marker"
    path.write_bytes({"empty": b"", "random": np.random.default_rng(0).bytes(5000), "pickle": _payload(marker),
                      "truncated": BUNDLED.read_bytes()[:100_000]}[content])
    with pytest.raises(ValueError, match=r"model\.pt is not a readable planner checkpoint") as info:
        PlutoPolicy.load(path)
    assert "weights_only=False" not in str(info.value) and not marker.exists()


def test_missing_keys_are_named(tmp_path):
    policy = PlutoPolicy(SMALL)
    torch.save({"state_dict": policy.state_dict()}, tmp_path / "noconfig.pt")
    with pytest.raises(ValueError, match=r"noconfig\.pt is not a planner checkpoint.*'config'"):
        PlutoPolicy.load(tmp_path / "noconfig.pt")
    state = policy.state_dict()
    state.pop(next(iter(state)))
    torch.save({"config": SMALL.to_dict(), "state_dict": state}, tmp_path / "fewer.pt")
    with pytest.raises(ValueError, match=r"fewer\.pt: its weights do not fit its config"), \
            pytest.warns(UserWarning, match="no checksum"):
        PlutoPolicy.load(tmp_path / "fewer.pt")


def test_a_checkpoint_without_checksum_loads_with_a_warning(tmp_path):
    torch.manual_seed(0)
    policy = PlutoPolicy(SMALL)
    torch.save({"config": SMALL.to_dict(), "state_dict": policy.state_dict(), "extra": {"note": 1}},
               tmp_path / "old.pt")
    with pytest.warns(UserWarning, match=r"old\.pt has no checksum"):
        loaded = PlutoPolicy.load(tmp_path / "old.pt")
    _assert_same_weights(loaded.state_dict(), policy.state_dict())
    assert loaded.checkpoint_extra == {"note": 1}
    loaded.save(tmp_path / "new.pt", extra=loaded.checkpoint_extra)  # saving again adds the checksum
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        PlutoPolicy.load(tmp_path / "new.pt")


def _fine_tuned_head() -> PlutoPolicy:
    policy = PlutoPolicy.from_pretrained("scenarios")
    with torch.no_grad():
        policy.scorer.mlp[0].weight.add_(0.01)
        policy.scorer.mlp[2].bias.sub_(0.5)
    return policy


def test_a_checkpoint_of_changes_to_a_bundled_planner_rebuilds_it_exactly(tmp_path):
    policy = _fine_tuned_head()
    policy.save(tmp_path / "head.pt", extra={"method": "rift"}, base="scenarios")
    stored = torch.load(tmp_path / "head.pt", weights_only=True)
    assert sorted(stored["state_dict"]) == ["scorer.mlp.0.weight", "scorer.mlp.2.bias"]  # the changed tensors only
    assert (tmp_path / "head.pt").stat().st_size < BUNDLED.stat().st_size / 20
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        loaded = PlutoPolicy.load(tmp_path / "head.pt")
    _assert_same_weights(loaded.state_dict(), policy.state_dict())
    assert loaded.checkpoint_extra == {"method": "rift"} and not loaded.training


def test_a_changes_checkpoint_is_refused_when_the_bundled_planner_changed_or_the_file_was_edited(tmp_path, monkeypatch):
    _fine_tuned_head().save(tmp_path / "head.pt", base="scenarios")
    data = torch.load(tmp_path / "head.pt", weights_only=True)
    data["base"]["name"] = "intersection"  # an edit of the header: the checksum covers it
    torch.save(data, tmp_path / "edited.pt")
    with pytest.raises(ValueError, match=r"edited\.pt fails its SHA-256 checksum"):
        PlutoPolicy.load(tmp_path / "edited.pt")
    other = tmp_path / "checkpoints"  # a release whose bundled planner has other weights
    other.mkdir()
    changed = _fine_tuned_head()
    with torch.no_grad():
        changed.generator.parameters().__next__().mul_(2.0)
    changed.save(other / "pluto_scenarios.pt")
    monkeypatch.setattr("rift_agents.planner.model.bundled_checkpoint", lambda name="scenarios": other / f"pluto_{name}.pt")
    with pytest.raises(ValueError, match=r"head\.pt holds changes to the bundled planner 'scenarios' as it was"):
        PlutoPolicy.load(tmp_path / "head.pt")
    with pytest.raises(ValueError, match="cannot be saved as changes"):
        PlutoPolicy(SMALL).save(tmp_path / "small.pt", base="scenarios")


# --- JSON and tensor codecs --------------------------------------------------------------------------
def _record(rng: np.random.Generator, n: int) -> EpisodeRecord:
    jerk = rng.normal(size=n)
    jerk[:1] = np.nan
    return EpisodeRecord(
        cbv_id=rng.integers(0, 9, n), step=np.arange(n, dtype=np.int64), speed=rng.random(n) * 10,
        acceleration=rng.normal(size=n), lateral_acceleration=rng.normal(size=n), jerk=jerk,
        speed_limit=np.full(n, 13.9), offroad=rng.random(n) < 0.5, distance=rng.random(n),
        cbv_collisions=1, pair_step=np.array([1, 1, 2]), pair_actor=np.array([3, 4, 3]),
        pair_cbv=np.array([True, False, True]), pair_distance=np.array([1.5, 70.0, 2.0]),
        pair_ttc=np.array([np.nan, np.inf, 0.1 + 0.2]), pair_act=np.array([-np.inf, 1e-300, np.nan]),
        interaction_radius=60.0, bv_samples=3 * n, bv_harsh=n, harsh_acceleration=3.0, av_speed=rng.random(n).astype(np.float32), av_route_length=123.456789, av_route_remaining=float("nan"),
        route_completion=87.5, av_collisions=0, blocked=np.bool_(True), driving_score=1 / 3,
        end_reason=None if n == 0 else "av_goal", note="")


def _assert_same_record(a: EpisodeRecord, b: EpisodeRecord) -> None:
    for f in dataclasses.fields(EpisodeRecord):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and x.shape == y.shape and np.array_equal(x, y, equal_nan=True), f.name
        elif isinstance(x, float) and np.isnan(x):
            assert np.isnan(y), f.name
        else:
            assert x == y and type(y) in (type(x), bool), f.name


def test_episode_records_round_trip_exactly_through_strict_json():
    rng = np.random.default_rng(0)
    for record in (_record(rng, 7), _record(rng, 0)):
        text = json.dumps(episode_record_to_dict(record), allow_nan=False)
        _assert_same_record(record, episode_record_from_dict(json.loads(text)))
    with pytest.raises(ValueError, match="missing fields"):
        episode_record_from_dict({"speed": {}})


def _transitions(rng: torch.Generator, n: int, with_observations: bool) -> Transitions:
    def r(*shape):
        return torch.randn(*shape, generator=rng)

    observations = None
    if with_observations:
        observations = PlannerBatch(
            agent_history=r(n, 3, 5, 8), agent_history_mask=r(n, 3, 5) > 0, agent_mask=r(n, 3) > 0,
            agent_category=torch.randint(0, 3, (n, 3), generator=rng), current_state=r(n, 4), map=r(n, 4, 6, 7),
            map_mask=r(n, 4) > 0, reference_lines=r(n, 2, 6, 4), reference_lines_mask=r(n, 2) > 0,
            reference_line_points_mask=r(n, 2, 6) > 0)
    return Transitions(hidden=r(n, 2, 3, 4), candidate_mask=r(n, 6) > 0, old_logits=r(n, 6), returns=r(n, 6),
                       advantages=r(n, 6), executed=torch.randint(0, 6, (n,), generator=rng), env_reward=r(n),
                       done=r(n) > 0, terminated=r(n) > 0, collision=r(n) > 0, offroad=r(n) > 0,
                       teacher_speed=r(n), candidate_speed=r(n, 6), track=torch.arange(n), observations=observations,
                       behaviour_logp=r(n), bootstrap_state=r(n, 4), bootstrap=r(n) > 0)


def _assert_same_transitions(a: Transitions, b: Transitions) -> None:
    for f in dataclasses.fields(Transitions):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if f.name == "observations":
            assert (x is None) == (y is None)
            if x is not None:
                for g in dataclasses.fields(PlannerBatch):
                    assert torch.equal(getattr(x, g.name), getattr(y, g.name)), g.name
        else:
            assert x.dtype == y.dtype and torch.equal(x, y), f.name


@pytest.mark.parametrize("with_observations", [False, True])
def test_transitions_round_trip_and_damage_is_detected(tmp_path, with_observations):
    data = _transitions(torch.Generator().manual_seed(0), 50, with_observations)
    save_transitions(tmp_path / "t.pt", data.index(slice(10, 20)))
    _assert_same_transitions(load_transitions(tmp_path / "t.pt"), data.index(slice(10, 20)))
    part = (tmp_path / "t.pt").stat().st_size
    save_transitions(tmp_path / "t.pt", data)
    assert part < (tmp_path / "t.pt").stat().st_size / 2  # views save their rows, not their whole storage
    _flip_bytes(tmp_path / "t.pt", 16)
    with pytest.raises(ValueError, match=r"t\.pt fails its SHA-256 checksum"):
        load_transitions(tmp_path / "t.pt")


def test_evaluations_round_trip_with_their_transitions(tmp_path):
    rng = np.random.default_rng(1)
    data = _transitions(torch.Generator().manual_seed(1), 12, False)
    records = [_record(rng, 4), _record(rng, 2)]
    report = report_of(records, [Episode("merge", 1), Episode("town", 2)], bootstrap=BootstrapConfig(resamples=50),
                       executed_return=1.25, cbv_steps=12)
    ev = Evaluation(report=report, data=data)
    save_evaluation(tmp_path / "ev.json", ev, meta={"k": [1]})
    json.loads((tmp_path / "ev.json").read_text(), parse_constant=lambda c: pytest.fail(f"non-strict JSON {c}"))
    loaded, meta = read_evaluation(tmp_path / "ev.json")
    assert meta == {"k": [1]} and loaded.cbv_steps == 12 and loaded.mean_executed_return == 1.25
    assert loaded.metrics["RP"] == report.metrics["RP"].mean and loaded.metrics["S-SW"] == report.metrics["S-SW"].mean
    assert loaded.report.metrics == report.metrics and loaded.report.per_scenario == report.per_scenario
    for a, b in zip(ev.records, loaded.records, strict=True):
        _assert_same_record(a, b)
    _assert_same_transitions(loaded.data, data)
    (tmp_path / "ev.data.pt").unlink()
    with pytest.raises(ValueError, match=r"ev\.data\.pt, which is missing"):
        read_evaluation(tmp_path / "ev.json")


# --- fine-tuning runs: resume --------------------------------------------------------------------------
class Killed(BaseException):
    """The process is killed."""


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """An uninterrupted 2-round run with 1 evaluation episode, and the same run killed while it wrote
    the state of round 2 (folder ``cut``)."""
    root = tmp_path_factory.mktemp("runs")
    torch.manual_seed(0)
    PlutoPolicy(SMALL).save(root / "start.pt")
    base = FinetuneConfig(method="rift", rounds=2, steps_per_round=24, eval_episodes=1,
                          collect=CollectConfig(concurrent_scenarios=2),  # a few steps: few scenarios at once
                          train=TrainConfig(epochs=2, batch_size=8, warmup_epochs=1, lr=1e-3),
                          checkpoint=str(root / "start.pt"), logdir=None, progress=False)
    full = finetune(dataclasses.replace(base, output_dir=str(root / "full")))
    save = finetune_module.save_run_state

    def killed_in_round_2(path, state):
        if state.rounds < 2:
            return save(path, state)
        with atomic_path(path) as temporary:
            temporary.write_bytes(b"half a state")
            raise Killed

    with pytest.MonkeyPatch.context() as patch, pytest.raises(Killed):
        patch.setattr(finetune_module, "save_run_state", killed_in_round_2)
        finetune(dataclasses.replace(base, output_dir=str(root / "cut")))
    return base, root, full


def test_a_run_killed_while_writing_its_state_leaves_the_last_complete_state(runs):
    cut, full = runs[1] / "cut", runs[1] / "full"
    assert _leftovers(cut) == [] and not (cut / "results.json").exists()
    state, first = load_run_state(cut / "state.pt"), load_run_state(full / "state.prev.pt")
    assert state.rounds == 1 and state.history == first.history
    _assert_same_weights(state.policy, first.policy)
    assert torch.equal(state.generator, first.generator)


def _copy(runs, name: str, tmp_path: Path) -> Path:
    folder = tmp_path / name
    shutil.copytree(runs[1] / name, folder)
    return folder


def _assert_equals_the_uninterrupted_run(runs, folder: Path, results: dict) -> None:
    full = runs[1] / "full"
    _assert_same_weights(load_run_state(folder / "state.pt").policy, load_run_state(full / "state.pt").policy)
    _assert_same_weights(PlutoPolicy.load(folder / "rift.pt").state_dict(), PlutoPolicy.load(full / "rift.pt").state_dict())
    assert [r["loss"] for r in results["rounds"]] == [r["loss"] for r in runs[2]["rounds"]]
    assert results["after"]["paired_return"] == runs[2]["after"]["paired_return"]
    for key in ("before", "after", "rounds"):  # as JSON text: NaN equals NaN
        assert json.dumps(results[key], sort_keys=True) == json.dumps(runs[2][key], sort_keys=True), key


def test_a_resumed_run_keeps_the_paired_return_and_sums_the_minutes(runs, tmp_path):
    base, _, full = runs
    folder = _copy(runs, "cut", tmp_path)
    first_part_s = load_run_state(folder / "state.pt").elapsed_s
    assert first_part_s > 0
    start = time.monotonic()
    resumed = finetune(dataclasses.replace(base, output_dir=str(folder), resume=True))
    second_part_s = time.monotonic() - start
    assert "paired_return" in full["after"]
    _assert_equals_the_uninterrupted_run(runs, folder, resumed)
    assert resumed["minutes"] * 60 >= first_part_s and resumed["minutes"] * 60 > second_part_s
    assert json.loads((folder / "results.json").read_text())["after"]["paired_return"] == full["after"]["paired_return"]
    records = load_evaluations(folder)["before"].records
    for a, b in zip(records, load_evaluations(runs[1] / "full")["before"].records, strict=True):
        _assert_same_record(a, b)


@pytest.mark.parametrize("change", [{"method": "sft"}, {"seed": 1}, {"method": "ppo"}, {"eval_episodes": 2},
                                    {"train": TrainConfig(epochs=3, batch_size=8, warmup_epochs=1, lr=1e-3)}])
def test_resuming_with_another_configuration_names_the_fields(runs, tmp_path, change):
    base = runs[0]
    folder = _copy(runs, "cut", tmp_path)
    cfg = dataclasses.replace(base, output_dir=str(folder), resume=True, **change)
    stored = {"method": "'rift'", "seed": "0", "eval_episodes": "1", "train": "2"}
    field = next(iter(change))
    name = "train.epochs" if field == "train" else field
    requested = "3" if field == "train" else repr(change[field])
    with pytest.raises(ValueError, match=rf"state\.pt.*{re.escape(name)}: stored {stored[field]}, requested "
                                         rf"{re.escape(requested)}"):
        finetune(cfg)
    assert not (folder / f"{cfg.method}.pt").exists() and not (folder / "results.json").exists()


def test_resume_allows_only_the_resumable_fields_to_differ(runs, tmp_path):
    base = runs[0]
    stored = json.loads(json.dumps(dataclasses.asdict(base)))
    requested = {**stored, "rounds": 5, "resume": True, "progress": False, "workers": 4, "logdir": "x",
                 "output_dir": "moved"}
    assert config_differences(stored, requested) == []
    assert config_differences(stored, {**stored, "collect": {**stored["collect"], "gamma": 0.9}}) == [
        "collect.gamma: stored 0.98, requested 0.9"]
    # a run started before a field existed resumes at that field's default (its behaviour then), not at another
    older = {k: v for k, v in stored.items() if k != "traffic_backend"}
    older["collect"] = {k: v for k, v in stored["collect"].items() if k != "exploration"}
    assert config_differences(older, stored) == []
    assert config_differences(older, {**stored, "traffic_backend": "compiled"}) == [
        "traffic_backend: stored '<absent>', requested 'compiled'"]
    # ... and a run started before `pretrained` existed started from the Intersection planner
    bundled = {**stored, "checkpoint": None}
    before_pretrained = {k: v for k, v in bundled.items() if k != "pretrained"}
    assert config_differences(before_pretrained, {**bundled, "pretrained": "intersection"}) == []
    assert config_differences(before_pretrained, {**bundled, "pretrained": "scenarios"}) == [
        "pretrained: stored '<absent>', requested 'scenarios'"]
    with_file = {**before_pretrained, "checkpoint": "planner.pt"}  # `pretrained` plays no part then
    assert config_differences(with_file, {**bundled, "checkpoint": "planner.pt", "pretrained": "scenarios"}) == []
    folder = _copy(runs, "full", tmp_path)  # output_dir differs from the stored one: the folder moved
    with pytest.raises(ValueError, match="holds 2 finished rounds, more than the 1 requested"):
        finetune(dataclasses.replace(base, output_dir=str(folder), resume=True, rounds=1))
    results = finetune(dataclasses.replace(base, output_dir=str(folder), resume=True, progress=True))
    assert results["after"]["paired_return"] == runs[2]["after"]["paired_return"]


def test_a_truncated_state_without_a_previous_one_says_what_to_do(runs, tmp_path):
    base = runs[0]
    folder = _copy(runs, "cut", tmp_path)
    (folder / "state.prev.pt").unlink()
    raw = (folder / "state.pt").read_bytes()
    (folder / "state.pt").write_bytes(raw[:len(raw) // 2])
    with pytest.raises(ValueError, match=r"state\.pt is not a readable run-state file.*Delete state\.pt .*restart"
                                         r".*checkpoint='.*round_2\.pt'"):
        finetune(dataclasses.replace(base, output_dir=str(folder), resume=True))


def test_a_damaged_state_falls_back_to_the_previous_one(runs, tmp_path):
    base = runs[0]
    folder = _copy(runs, "full", tmp_path)
    _flip_bytes(folder / "state.pt", 64)
    with pytest.warns(UserWarning, match=r"state\.pt fails its SHA-256 checksum.*resuming from .*state\.prev\.pt"):
        results = finetune(dataclasses.replace(base, output_dir=str(folder), resume=True))
    _assert_equals_the_uninterrupted_run(runs, folder, results)
    assert load_run_state(folder / "state.prev.pt").rounds == 1  # the damaged file was replaced, not kept


def test_a_missing_state_falls_back_to_the_previous_one(runs, tmp_path):
    folder = _copy(runs, "full", tmp_path)
    (folder / "state.pt").unlink()
    with pytest.warns(UserWarning, match=r"state\.pt is missing; resuming from .*after round 1"):
        state, rotate = finetune_module._resume_state(folder)
    assert state.rounds == 1 and not rotate


# --- nothing is unpickled ---------------------------------------------------------------------------------
@pytest.mark.parametrize("target", ["state.pt", "evaluation_before.json", "evaluation_before.data.pt"])
def test_resume_never_unpickles_planted_files(runs, tmp_path, target):
    base = runs[0]
    folder = _copy(runs, "cut", tmp_path)
    marker = tmp_path / "marker"
    planted = (target, "state.prev.pt") if target == "state.pt" else (target,)
    for name in (*planted, "evaluation.pkl"):
        (folder / name).write_bytes(_payload(marker))
    with pytest.raises(ValueError, match=re.escape(target)):
        finetune(dataclasses.replace(base, output_dir=str(folder), resume=True))
    assert not marker.exists()


def test_compare_methods_never_unpickles_its_result_files(tmp_path):
    compare = load_example("compare_methods")
    data = _transitions(torch.Generator().manual_seed(2), 5, False)
    ev = Evaluation(report=report_of([_record(np.random.default_rng(2), 3)], [Episode("intersection", 1)],
                                     bootstrap=BootstrapConfig(resamples=20), cbv_steps=5), data=data)
    compare._save_eval(tmp_path / "eval_normal.json", ev, with_data=True)
    _assert_same_transitions(compare._load_eval(tmp_path / "eval_normal.json").data, data)
    marker = tmp_path / "marker"
    for name in ("eval_normal.data.pt", "eval_normal.json"):
        (tmp_path / name).write_bytes(_payload(marker))
        with pytest.raises(ValueError, match=re.escape(name)):
            compare._load_eval(tmp_path / "eval_normal.json")
        assert not marker.exists()


def test_no_pickle_and_no_unsafe_torch_load_in_the_code_base():
    pattern = re.compile(r"^\s*(import|from)\s+(c?pickle|dill|cloudpickle)\b|\bpickle\.|weights_only\s*=\s*False",
                         re.M)
    offenders = [str(p.relative_to(REPO)) for folder in ("packages", "examples", "benchmarks")
                 for p in (REPO / folder).rglob("*.py") if pattern.search(p.read_text(encoding="utf-8"))]
    assert offenders == []
