"""The backends of collection and evaluation: the local pool and Ray give the same results for the
same seeds; Ray stays optional."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import pytest
import torch

import rift_env
from rift_agents import PlannerConfig, PlutoPolicy
from rift_agents.collection import (
    BackendConfig,
    CollectConfig,
    RunnerConfig,
    RunnerPool,
    collect,
    make_executor,
)
from rift_agents.collection.backends import (
    BackendUnavailableError,
    LocalExecutor,
    backend_config,
    ray_available,
)
from rift_agents.evaluation import BootstrapConfig, evaluate

SMALL = PlannerConfig(dim=32, heads=2, encoder_layers=1, decoder_layers=1, max_agents=9, max_polylines=16,
                      fourier_frequencies=8)
NO_RAY = "Ray is not installed (pip install -e '.[ray]'): the Ray backend is not tested"


def _square(x: int) -> int:
    return x * x


def assert_same_transitions(a, b) -> None:
    """Field by field, bit for bit; NaN (a value not recorded, e.g. evaluation's teacher speeds) equals NaN."""
    for field in dataclasses.fields(a):
        if field.name != "observations":
            x, y = getattr(a, field.name), getattr(b, field.name)
            if x.is_floating_point():
                assert torch.equal(x.isnan(), y.isnan()) and torch.equal(x[~x.isnan()], y[~y.isnan()]), field.name
            else:
                assert torch.equal(x, y), field.name


def test_backend_config_checks_its_fields():
    assert BackendConfig() == BackendConfig("local", 1) and not BackendConfig().remote
    assert BackendConfig(workers=2).remote and BackendConfig("ray").remote
    assert backend_config("ray", 3, "auto") == BackendConfig("ray", 3, "auto")
    assert backend_config(None, 2) == BackendConfig("local", 2)
    for bad in ({"kind": "dask"}, {"workers": 0}, {"workers": True}, {"address": "auto"},
                {"kind": "ray", "address": ""}, {"kind": "ray", "num_cpus": 0},
                {"kind": "ray", "address": "auto", "num_cpus": 2}):
        with pytest.raises(ValueError):
            BackendConfig(**bad)


def test_the_local_executor_runs_tasks_in_order():
    with make_executor(BackendConfig()) as executor:
        assert isinstance(executor, LocalExecutor)
        assert executor.map(_square, [3, 1, 2]) == [9, 1, 4] and executor.submit(_square, 5).result() == 25


def test_the_ray_backend_without_ray_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray now raises ImportError
    assert not ray_available()
    with pytest.raises(BackendUnavailableError, match=r"\[ray\]"):
        make_executor(BackendConfig("ray", workers=2))
    policy = PlutoPolicy(SMALL)
    with pytest.raises(ImportError, match=r"extra 'ray'"):
        collect(policy, 4, [1], backend=BackendConfig("ray"))
    with pytest.raises(ImportError, match=r"extra 'ray'"):
        evaluate(policy, "intersection", [1_000_000], backend=BackendConfig("ray", workers=2))


def test_workers_fork_from_a_server_that_imported_the_env_where_the_platform_allows():
    import multiprocessing as mp

    from rift_agents.collection.runners import WORKER_PRELOAD, worker_context

    ctx = worker_context()
    expected = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
    assert ctx.get_start_method() == expected
    assert "rift_agents.collection.runners" in WORKER_PRELOAD
    assert worker_context("spawn").get_start_method() == "spawn"
    with pytest.raises(ValueError, match="start_method"):
        worker_context("fork")  # type: ignore[arg-type]
    if expected == "forkserver":  # the server imports the env once; each worker is forked from it
        from multiprocessing import forkserver

        assert "rift_agents.collection.runners" in forkserver._forkserver._preload_modules


def test_nothing_imports_ray_unless_asked():
    code = ("import sys, rift_env\n"
            "assert 'ray' not in sys.modules and 'torch' not in sys.modules\n"
            "sys.modules['ray'] = None  # import ray now raises ImportError\n"
            "import rift_agents, rift_agents.collection.backends, rift_agents.collection.collector, rift_agents.evaluation, "
            "rift_agents.finetune\n"
            "from rift_agents.finetune import FinetuneConfig\n"
            "assert FinetuneConfig(backend='ray').backend_config().kind == 'ray'\n")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_workers_and_a_backend_must_agree():
    with pytest.raises(ValueError, match="give one of them"):
        collect(PlutoPolicy(SMALL), 4, [1], workers=3, backend=BackendConfig(workers=2))
    with pytest.raises(ValueError, match="give one of them"):
        evaluate(PlutoPolicy(SMALL), "intersection", [1_000_000], workers=3, backend=BackendConfig(workers=2))


# --- Ray, locally with 2 workers ---------------------------------------------------------------------
@pytest.fixture(scope="module")
def local_ray():
    if not ray_available():
        pytest.skip(NO_RAY)
    import ray

    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)  # not a running cluster
    try:
        yield ray
    finally:
        ray.shutdown()


@pytest.fixture(scope="module")
def one_torch_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_ray_collects_the_transitions_of_the_local_pool(local_ray, one_torch_thread):
    torch.manual_seed(0)
    policy = PlutoPolicy(SMALL)
    seeds = [3, 4, 5, 6]
    config = CollectConfig(exploration="sample", exploration_seed=1, horizon=10,  # the draws are the runners' too
                           env_overrides={"max_cycles": 30})
    local, local_stats = collect(policy, 40, seeds, config, workers=2, in_process=True, record_metrics=True)
    remote, remote_stats = collect(policy, 40, seeds, config, backend=BackendConfig("ray", workers=2),
                                   record_metrics=True)
    assert_same_transitions(local, remote)
    assert local_stats["episode_seeds"] == remote_stats["episode_seeds"]
    assert {k: v for k, v in local_stats.items() if k != "episode_records"} == \
        {k: v for k, v in remote_stats.items() if k != "episode_records"}
    assert local_ray.is_initialized()  # the caller's Ray instance stays up


@pytest.mark.slow  # the collection above runs the same runner pools through Ray
def test_ray_evaluates_a_planner_as_the_local_pool_does(local_ray, one_torch_thread):
    torch.manual_seed(0)
    policy = PlutoPolicy(SMALL)
    seeds = [1_000_000, 1_000_001]
    bootstrap = BootstrapConfig(resamples=100)
    short = {"episode_duration_s": 12.0}  # the equality is what is tested, not whole scenarios
    with RunnerPool(RunnerConfig()) as pool:  # the runners in this process
        local = evaluate(policy, "intersection", seeds, workers=2, horizon=5, bootstrap=bootstrap,
                         keep_transitions=True, pool=pool, env_overrides=short)
    remote = evaluate(policy, "intersection", seeds, backend=BackendConfig("ray", workers=2), horizon=5,
                      bootstrap=bootstrap, keep_transitions=True, env_overrides=short)
    assert remote.to_dict() == local.to_dict() and remote.cbv_steps > 0
    assert_same_transitions(local.transitions, remote.transitions)


@pytest.mark.slow  # the collection above runs the same runner pools through Ray
def test_ray_evaluates_a_callable_as_the_local_pool_does(local_ray):
    follower = rift_env.ReferenceLineFollower()
    seeds = [1_000_000, 1_000_001]
    short = {"episode_duration_s": 12.0}  # the equality is what is tested, not whole scenarios
    local = evaluate(follower, "intersection", seeds, bootstrap=BootstrapConfig(resamples=100), env_overrides=short)
    remote = evaluate(follower, "intersection", seeds, backend=BackendConfig("ray", workers=2),
                      bootstrap=BootstrapConfig(resamples=100), env_overrides=short)
    assert remote.to_dict() == local.to_dict() and sum(remote.releases.values()) > 0
