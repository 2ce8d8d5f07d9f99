r"""Where the env side of collection and evaluation runs: the local process pool or a Ray cluster.

A :class:`BackendConfig` names the backend (``kind``), the number of env workers and, for Ray, the
cluster to join; :func:`make_executor` turns it into an :class:`Executor`, the one object that
:func:`rift_agents.collection.collector.collect` (through the runner pool it makes), :func:`rift_agents.evaluation.evaluator.evaluate`
and :func:`rift_agents.finetune.finetune` use, so none of them knows which backend runs it:

* :meth:`Executor.runner_pool`: stateful :class:`~rift_agents.collection.runners.ScenarioRunner`\ s, as many as
  the collection runs scenarios at once, hosted by ``workers`` workers and stepped in lock step
  (collection and the planner path of evaluation). Local: a :class:`~rift_agents.collection.runners.RunnerPool`
  (in this process for one worker, else one process per worker, forked from a server that has
  imported the env once, :func:`~rift_agents.collection.runners.worker_context`); Ray: one
  :class:`~rift_agents.collection.runners.RunnerHost` actor per worker (:class:`RayRunnerPool`).
* :meth:`Executor.submit` / :meth:`Executor.map`: stateless picklable tasks (the callable-policy path of
  evaluation: one chunk of episodes per worker). Local: this process for one worker, else a
  :class:`concurrent.futures.ProcessPoolExecutor` of such processes; Ray: remote tasks.

Determinism: a runner's results depend only on its settings and seeds, and the runners are stepped
in lock step whatever hosts them, so the same seeds and the same number of runners give bit-identical
transitions and reports on either backend and for any ``workers`` (``tests/rift_agents/test_executors.py``).

Ray is an optional extra (``pip install -e '.[ray]'``, Ray core only); this module imports it only
when the Ray backend is asked for, and then raises :class:`BackendUnavailableError` (an
``ImportError``) naming the extra when it is missing. ``address=None`` starts a Ray instance on this
machine for the executor's lifetime (shut down by :meth:`Executor.close`); ``"auto"`` or
``"ray://host:10001"`` joins a running cluster (``ray start --head``), which stays up. A Ray instance
already initialised in this process (``ray.init`` by the caller) is used as it is. Every node needs
the same ``rift-sim`` installed (docs/ray.md).
"""

from __future__ import annotations

import abc
import concurrent.futures
import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, Literal, Protocol, cast

from rift_agents.collection.runners import (
    EpisodeJob,
    RunnerConfig,
    RunnerHost,
    RunnerPool,
    hosted_by,
    worker_context,
)

BackendKind = Literal["local", "ray"]
BACKENDS: tuple[str, ...] = ("local", "ray")
RAY_EXTRA = "ray"
RAY_INSTALL_HINT = "pip install -e '.[ray]' (or pip install 'rift-sim[ray]')"


class BackendUnavailableError(ImportError):
    """The Ray backend was asked for, but Ray is not installed."""


@dataclass(frozen=True)
class BackendConfig:
    """Which backend runs the env workers.

    Attributes:
        kind: ``"local"`` (this machine's process pool, the default) or ``"ray"``.
        workers: env workers (runners, or task chunks); local with 1: everything in this process.
        address: Ray only: the cluster to join (``"auto"``: the one ``ray start`` runs on this
            machine; ``"ray://host:10001"``: a remote one through Ray Client); None starts a local
            Ray instance for the executor's lifetime.
        num_cpus: Ray only, with ``address`` None: CPUs of the local Ray instance (None: the
            machine's, at least ``workers``).
    """

    kind: BackendKind = "local"
    workers: int = 1
    address: str | None = None
    num_cpus: int | None = None

    def __post_init__(self) -> None:
        if self.kind not in BACKENDS:
            raise ValueError(f"backend kind must be one of {list(BACKENDS)}, got {self.kind!r}")
        if isinstance(self.workers, bool) or not isinstance(self.workers, int) or self.workers < 1:
            raise ValueError(f"workers must be an int >= 1, got {self.workers!r}")
        if self.kind != "ray" and (self.address is not None or self.num_cpus is not None):
            raise ValueError(f"address and num_cpus are settings of the Ray backend, not of {self.kind!r} "
                             f"(got address={self.address!r}, num_cpus={self.num_cpus!r})")
        if self.address is not None and (not isinstance(self.address, str) or not self.address):
            raise ValueError(f"address must be None or a non-empty string, got {self.address!r}")
        if self.num_cpus is not None and (isinstance(self.num_cpus, bool) or not isinstance(self.num_cpus, int)
                                          or self.num_cpus < 1):
            raise ValueError(f"num_cpus must be None or an int >= 1, got {self.num_cpus!r}")
        if self.num_cpus is not None and self.address is not None:
            raise ValueError("num_cpus sizes a local Ray instance; a cluster (address) has its own CPUs")

    @property
    def remote(self) -> bool:
        """Whether the workers run outside this process (every Ray run; a local one with ``workers > 1``)."""
        return self.kind == "ray" or self.workers > 1


def backend_config(backend: str | BackendConfig | None = None, workers: int = 1,
                   address: str | None = None) -> BackendConfig:
    """A :class:`BackendConfig` from a kind name (e.g. a ``--backend`` flag) with ``workers`` and
    ``address``, or the given config as it is (None: the local pool of ``workers``)."""
    if isinstance(backend, BackendConfig):
        return backend
    return BackendConfig(kind=cast(BackendKind, backend or "local"), workers=workers, address=address)


def ray_available() -> bool:
    """Whether Ray can be imported."""
    try:
        import ray  # noqa: F401
    except ImportError:
        return False
    return True


def require_ray():
    """The ``ray`` module.

    Raises:
        BackendUnavailableError: Ray is not installed (the message names the extra).
    """
    try:
        import ray
    except ImportError as err:
        raise BackendUnavailableError(
            f"the Ray backend needs Ray, which is not installed ({err}); install the optional extra "
            f"'{RAY_EXTRA}': {RAY_INSTALL_HINT}") from None
    return ray


class Future(Protocol):
    """What :meth:`Executor.submit` returns (a :class:`concurrent.futures.Future` or a Ray task's)."""

    def result(self) -> Any:
        """The task's value, waiting for it; raises the task's error."""


class Pool(Protocol):
    """What :func:`rift_agents.collection.collector.collect` needs of a runner pool (see :class:`RunnerPool`)."""

    workers: int
    """The workers that host the runners (what the runners compute does not depend on it)."""
    size: int
    """The runners (the seed lists of the last :meth:`configure`)."""

    def configure(self, config: RunnerConfig, seeds: list[list[int | EpisodeJob]]) -> None:
        """Give the pool ``len(seeds)`` runners with new settings and seeds."""

    def call(self, command: str, payloads: dict[int, tuple]) -> dict[int, Any]:
        """Run ``command(*payload)`` on the runners named in ``payloads``; the results by runner index."""

    def submit(self, command: str, payloads: dict[int, tuple]) -> Future:
        """:meth:`call` without waiting: its ``result()`` gives what :meth:`call` returns."""

    def close(self) -> None:
        """Stop the workers (idempotent)."""


class _Done:
    """A finished future (a task run in this process)."""

    def __init__(self, fn: Callable, args: tuple) -> None:
        self._value = fn(*args)

    def result(self) -> Any:
        return self._value


class Executor(abc.ABC):
    """Runner pools and tasks on one backend (module docstring); a context manager. The backends
    implement :meth:`runner_pool` and :meth:`submit`."""

    config: BackendConfig

    @property
    def workers(self) -> int:
        """The env workers (``config.workers``)."""
        return self.config.workers

    @abc.abstractmethod
    def runner_pool(self, config: RunnerConfig, seeds: list[list[int | EpisodeJob]] | None = None) -> Pool:
        """Scenario runners on ``workers`` workers (``seeds``: one list per runner; None: none yet, see
        :meth:`RunnerPool.configure`)."""

    @abc.abstractmethod
    def submit(self, fn: Callable, *args) -> Future:
        """Run ``fn(*args)`` (picklable); ``.result()`` gives its value or raises its error."""

    def map(self, fn: Callable, *iterables: Iterable) -> list:
        """``[fn(*args) for args in zip(*iterables)]``, the calls in parallel, the results in order."""
        futures = [self.submit(fn, *args) for args in zip(*iterables, strict=True)]
        return [f.result() for f in futures]

    def close(self) -> None:  # noqa: B027 - a no-op by default, overridden where something was started
        """Release what the executor started (idempotent)."""

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class LocalExecutor(Executor):
    """This machine: with one worker everything runs in this process, else in worker processes
    (:func:`~rift_agents.collection.runners.worker_context`)."""

    def __init__(self, config: BackendConfig) -> None:
        self.config = config
        self._tasks: concurrent.futures.ProcessPoolExecutor | None = None

    def runner_pool(self, config: RunnerConfig, seeds: list[list[int | EpisodeJob]] | None = None) -> RunnerPool:
        """A :class:`~rift_agents.collection.runners.RunnerPool` of ``workers`` workers (see :meth:`Executor.runner_pool`)."""
        return RunnerPool(config, seeds, self.workers)

    def submit(self, fn: Callable, *args) -> Future:
        """Run ``fn(*args)`` now in this process (one worker), else in the process pool
        (see :meth:`Executor.submit`)."""
        if self.workers == 1:
            return _Done(fn, args)
        if self._tasks is None:
            self._tasks = concurrent.futures.ProcessPoolExecutor(self.workers, mp_context=worker_context())
        return self._tasks.submit(fn, *args)

    def close(self) -> None:
        """Shut the process pool down, when one was started."""
        if self._tasks is not None:
            self._tasks.shutdown()
            self._tasks = None


class _RayFuture:
    def __init__(self, ray, ref) -> None:
        self._ray, self._ref = ray, ref

    def result(self) -> Any:
        return self._ray.get(self._ref)


_RAY_HOST = None  # the RunnerHost actor class, made once per process


def _ray_host_class(ray):
    global _RAY_HOST
    if _RAY_HOST is None:
        _RAY_HOST = ray.remote(num_cpus=1)(RunnerHost)
    return _RAY_HOST


class _RayReply:
    """The results of a command on a Ray pool's actors (:meth:`RayRunnerPool.submit`)."""

    def __init__(self, ray, refs: list) -> None:
        self._ray, self._refs = ray, refs

    def result(self) -> dict[int, Any]:
        results: dict[int, Any] = {}
        for part in self._ray.get(self._refs):
            results.update(part)
        return {r: results[r] for r in sorted(results)}


class RayRunnerPool:
    """Scenario runners hosted by ``workers`` :class:`~rift_agents.collection.runners.RunnerHost` actors (one CPU
    each, runner ``r`` on actor ``r % workers``), stepped in lock step like a
    :class:`~rift_agents.collection.runners.RunnerPool` (same interface, same results)."""

    def __init__(self, config: RunnerConfig, seeds: list[list[int | EpisodeJob]] | None = None, workers: int = 1) -> None:
        self._ray = require_ray()
        actor = _ray_host_class(self._ray)
        seeds = [] if seeds is None else seeds
        self.workers = workers
        self.size = len(seeds)
        self._actors = [actor.remote(config, {r: list(seeds[r]) for r in members})
                        for members in hosted_by(len(seeds), workers)]

    def configure(self, config: RunnerConfig, seeds: list[list[int | EpisodeJob]]) -> None:
        """Give the pool ``len(seeds)`` runners with new settings and seeds (the actors stay)."""
        self.size = len(seeds)
        self._ray.get([a.configure.remote(config, {r: list(seeds[r]) for r in members})
                       for a, members in zip(self._actors, hosted_by(len(seeds), self.workers), strict=True)])

    def call(self, command: str, payloads: dict[int, tuple]) -> dict[int, Any]:
        """Run ``command(*payload)`` on the runners named in ``payloads``, in parallel across actors."""
        return self.submit(command, payloads).result()

    def submit(self, command: str, payloads: dict[int, tuple]) -> _RayReply:
        """:meth:`call` without waiting (an actor runs its calls in the order they were made)."""
        parts = [(a, {r: payloads[r] for r in members if r in payloads})
                 for a, members in zip(self._actors, hosted_by(self.size, self.workers), strict=True)]
        return _RayReply(self._ray, [a.call.remote(command, part) for a, part in parts if part])

    def close(self) -> None:
        """Kill the actors (idempotent; actors already gone are skipped)."""
        for actor in self._actors:
            try:
                self._ray.kill(actor)
            except Exception:  # noqa: BLE001 - the actor or the cluster is gone already
                pass
        self._actors = []

    def __enter__(self) -> RayRunnerPool:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class RayExecutor(Executor):
    """A Ray cluster (module docstring): runners as actors, tasks as remote functions."""

    def __init__(self, config: BackendConfig) -> None:
        self.config = config
        self._ray = ray = require_ray()
        self._owns = False
        self._remote: dict[Callable, Any] = {}
        if not ray.is_initialized():
            if config.address is None:
                cpus = config.num_cpus or max(os.cpu_count() or 1, config.workers)
                # "local": a new instance even where ``ray start`` runs a cluster (None would join it)
                ray.init(address="local", num_cpus=cpus, include_dashboard=False, log_to_driver=True)
            else:
                ray.init(address=config.address)
            self._owns = True

    def runner_pool(self, config: RunnerConfig, seeds: list[list[int | EpisodeJob]] | None = None) -> RayRunnerPool:
        """A :class:`RayRunnerPool` of ``workers`` actors (see :meth:`Executor.runner_pool`)."""
        return RayRunnerPool(config, seeds, self.workers)

    def submit(self, fn: Callable, *args) -> Future:
        """Run ``fn(*args)`` as a Ray remote task of one CPU (see :meth:`Executor.submit`)."""
        remote = self._remote.get(fn)
        if remote is None:
            remote = self._remote[fn] = self._ray.remote(num_cpus=1)(fn)
        return _RayFuture(self._ray, remote.remote(*args))

    def close(self) -> None:
        """Shut Ray down when this executor started it (a joined cluster, or the caller's
        ``ray.init``, stays up)."""
        if self._owns and self._ray.is_initialized():
            self._ray.shutdown()
        self._owns = False


def make_executor(config: BackendConfig | None = None) -> Executor:
    """The executor of ``config`` (None: the local pool of one worker, this process).

    Raises:
        BackendUnavailableError: the Ray backend without Ray installed.
    """
    config = config or BackendConfig()
    return RayExecutor(config) if config.kind == "ray" else LocalExecutor(config)
