"""Scenario runners for collection: the env side of a step, in this process or in worker processes.

A :class:`ScenarioRunner` owns one :func:`rift_env.parallel_env` per scenario of its
:attr:`RunnerConfig.scenarios` (built when first needed) and a list of seeds; seed ``s`` runs scenario
:func:`~rift_agents.scenarios.scenario_of` ``(s, scenarios)``. Given a *plan* per acting CBV (all ``G``
candidate trajectories, the executed index and each candidate's reference line) it forward-simulates
the candidates, computes the rule-based teacher's speed (the teacher drives at the running scenario's
``cruise_speed`` unless :attr:`RunnerConfig.teacher_speed` is set), steps the env and reports one
:class:`AgentStep` per CBV. The planner stays in the main process: :func:`collect
<rift_agents.collection.collector.collect>` gathers the observations of every runner and calls it once per step.

:class:`RunnerPool` hosts ``R`` runners on ``W`` workers: all in this process (``W = 1``) or in ``W``
worker processes (:func:`worker_context`, one pipe each, runner ``r`` on worker ``r % W``), stepped in lock step.
What a runner computes depends only on its settings and seeds, so a collection over ``R`` runners is
the same for any ``W``. A step may defer its forward simulations (``step(plans, defer_rollouts=True)``:
their inputs are copied out of the scene before the step, :class:`rift_env.sim.forward.PendingRollout`),
and :meth:`RunnerPool.submit` sends a command without waiting, so that the workers run them
(``rollouts``) while the main process plans the next step, with the same results. A pool can serve
many collections (:meth:`RunnerPool.configure`, which may also change ``R``), so the processes start
once per run.
Nothing on the env side needs torch.
"""

from __future__ import annotations

import multiprocessing as mp
import queue
import threading
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from multiprocessing.context import ForkServerContext, SpawnContext
from multiprocessing.reduction import ForkingPickler
from typing import Any, ClassVar, Literal, cast

import numpy as np

import rift_env
from rift_agents.scenarios import check_scenarios, scenario_of
from rift_env.av_context import AVContext, av_scene, distance_to, features, smallest_gap, touching
from rift_env.metrics import EpisodeRecord, MetricsRecorder
from rift_env.sim.forward import DEFAULT_FORWARD, PendingRollout
from rift_env.validation import FrozenDict, frozen_mapping, store_field

FORWARD = DEFAULT_FORWARD
"""The forward simulation's defaults (:data:`rift_env.sim.forward.DEFAULT_FORWARD`), the horizon and
discount of collection."""

DEFAULT_CONCURRENT_SCENARIOS = 16
"""Scenarios that a collection or an evaluation runs at once by default, stepped in lock step
(:attr:`rift_agents.collection.collector.CollectConfig.concurrent_scenarios`)."""


@dataclass(frozen=True)
class EpisodeJob:
    """One scenario for a runner, named in full: a seed, its scenario and further env settings of that
    episode alone (e.g. a benchmark route's traffic density and time limit) over
    :attr:`RunnerConfig.env`. A runner's seed list may mix jobs and plain seeds; a plain seed ``s`` runs
    :func:`~rift_agents.scenarios.scenario_of` ``(s, RunnerConfig.scenarios)`` with no further settings."""

    seed: int
    scenario: str
    env: tuple[tuple[str, Any], ...] = ()
    """``(name, value)`` pairs of :func:`rift_env.parallel_env` settings, sorted by name (picklable values)."""


@dataclass(frozen=True)
class RunnerConfig:
    """What every runner of a collection shares.

    Attributes:
        env: keyword overrides of :func:`rift_env.parallel_env` (picklable values), for every scenario;
            not ``scenario`` (see ``scenarios``).
        horizon: forward-simulation steps of each candidate (0: no forward simulation, returns and
            teacher speeds are 0).
        gamma: discount of the forward-simulation returns.
        teacher_speed: target speed of the rule-based teacher (SFT, RTR, RS) [m/s]; None: the
            ``cruise_speed`` of the scenario being run (10 m/s on the Intersection).
        record_metrics: attach a :class:`~rift_env.metrics.MetricsRecorder` to the simulation.
        scenarios: the scenarios of the seeds (:func:`~rift_agents.scenarios.scenario_of`).
        exploration_seed: with the scenario seed, the seed of the draws of executed candidates
            (plans with ``probabilities``).
        record_teacher: run the rule-based teacher on every CBV step (its mean speed, for SFT, RTR and
            RS); False: ``AgentStep.teacher_speed`` is NaN (about 2 ms less per CBV step).
        record_av_context: record every step as the AV sees it (:class:`AgentStep.av`, for the
            adversarial methods' rewards; about 2 ms per env step); False: ``AgentStep.av`` is None.
    """

    env: Mapping[str, Any] = field(default_factory=FrozenDict)
    horizon: int = FORWARD.horizon
    gamma: float = FORWARD.gamma
    teacher_speed: float | None = None
    record_metrics: bool = False
    scenarios: tuple[str, ...] = ("intersection",)
    exploration_seed: int = 0
    record_av_context: bool = False
    record_teacher: bool = True

    def __post_init__(self) -> None:
        store_field(self, "env", frozen_mapping("env", self.env))
        for name in ("record_av_context", "record_teacher"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be a bool, got {getattr(self, name)!r}")
        store_field(self, "scenarios", check_scenarios(self.scenarios, "RunnerConfig.scenarios"))
        if isinstance(self.exploration_seed, bool) or not isinstance(self.exploration_seed, int) \
                or self.exploration_seed < 0:
            raise ValueError(f"exploration_seed must be an int >= 0, got {self.exploration_seed!r}")
        if "scenario" in self.env or "scenario_config" in self.env:
            raise ValueError("the env overrides must not name the scenario; give it in scenarios "
                             f"(got env overrides {sorted(self.env)})")
        if self.teacher_speed is not None and not self.teacher_speed > 0:
            raise ValueError(f"teacher_speed must be None or > 0 [m/s], got {self.teacher_speed!r}")


def sample_index(probabilities: np.ndarray, u: float) -> int:
    """The candidate that a uniform draw ``u`` in ``[0, 1)`` picks from ``probabilities`` ``(G,)`` (inverse
    CDF; they need not sum to exactly 1): the first index whose cumulative probability exceeds
    ``u * total``; a candidate of probability 0 is never picked."""
    p = np.asarray(probabilities, dtype=np.float64)
    if p.ndim != 1 or not np.all(np.isfinite(p)) or np.any(p < 0) or not p.sum() > 0:
        raise ValueError("probabilities must be a finite, non-negative 1-D array with a positive sum")
    cumulative = np.cumsum(p)
    index = int(np.searchsorted(cumulative, u * cumulative[-1], side="right"))
    return min(index, int(np.flatnonzero(p > 0)[-1]))


@dataclass(frozen=True)
class Plan:
    """The planner's output for one CBV: ``candidates`` ``(G, T, 2)`` (vehicle frame), ``executed``
    index (the greedy one), ``line_of`` ``(G,)`` reference line of each candidate, and, to draw the
    executed candidate instead (``exploration="sample"``), the policy's ``probabilities`` ``(G,)``."""

    candidates: np.ndarray
    executed: int
    line_of: np.ndarray
    probabilities: np.ndarray | None = None


@dataclass(frozen=True)
class AgentStep:
    """What one env step gave one CBV."""

    agent: str
    scenario: str
    """The scenario the step ran on."""
    returns: np.ndarray | None
    """``(G,)`` forward-simulation returns (zeros without forward simulation); None for a step that
    deferred its rollouts (:meth:`ScenarioRunner.step` with ``defer_rollouts``: :meth:`ScenarioRunner.rollouts`
    gives them)."""
    teacher_speed: float
    """Mean speed of the teacher's plan over the forward-simulation horizon [m/s]."""
    reward: float
    collision: bool
    offroad: bool
    terminated: bool
    truncated: bool
    executed: int = 0
    """The candidate executed (the plan's, or the one drawn from its probabilities)."""
    final_observation: dict | None = None
    """The observation after the step of a CBV whose life was truncated (the scenario ended), for the
    value bootstrap ``V(s_{t+1})``; None otherwise."""
    av: AVContext | None = None
    """The step seen from the AV (:mod:`rift_env.av_context`), for the adversarial rewards."""


class ScenarioRunner:
    """One env and its seeds (see the module docstring)."""

    def __init__(self, config: RunnerConfig, seeds: list[int | EpisodeJob]) -> None:
        self.config: RunnerConfig | None = None
        self.envs: dict[tuple, Any] = {}
        self.recorders: dict[tuple, MetricsRecorder] = {}
        self.configure(config, seeds)

    def configure(self, config: RunnerConfig, seeds: list[int | EpisodeJob]) -> None:
        """New settings and seeds; the envs are rebuilt only when their settings change (a seeded reset
        fully determines a scenario, so reusing an env changes nothing)."""
        if self.config is None or config.env != self.config.env or config.record_metrics != self.config.record_metrics:
            self.envs, self.recorders = {}, {}
        self.config = config
        self.seeds = [s if isinstance(s, EpisodeJob) else int(s) for s in seeds]
        self.next_seed = 0
        self.current_seed: int | None = None
        self.scenario: str | None = None
        self.records: list[tuple[int, str, EpisodeRecord]] = []
        self.obs: dict[str, dict] = {}
        self.pending: dict[str, PendingRollout] = {}
        """The rollouts that the last step deferred, by agent (:meth:`rollouts` runs them)."""

    def _use(self, scenario: str, extra: tuple[tuple[str, Any], ...] = ()) -> None:
        """Make the env of ``scenario`` with the settings ``extra`` (built on first use), its recorder
        and teacher the current ones."""
        assert self.config is not None  # set by configure()
        key = (scenario, extra)
        if key not in self.envs:
            env = rift_env.parallel_env(scenario=scenario, **{**self.config.env, **dict(extra)})
            self.envs[key] = env
            if self.config.record_metrics:
                self.recorders[key] = MetricsRecorder()
                self.recorders[key].attach(env.sim)
        self.scenario = scenario
        self.env = self.envs[key]
        self.recorder = self.recorders.get(key)
        speed = self.config.teacher_speed
        self.teacher_speed = float(self.env.sim.scenario.cruise_speed) if speed is None else float(speed)
        """Target speed of the teacher (the rule-based driver on the CBV's route) [m/s]."""

    def next_scenario(self) -> dict[str, dict] | None:
        """Reset with the next seed that selects a CBV; the acting CBVs' observations, or None when
        the seeds are used up."""
        assert self.config is not None  # set by configure()
        while self.next_seed < len(self.seeds):
            job = self.seeds[self.next_seed]
            self.next_seed += 1
            if isinstance(job, EpisodeJob):
                self.current_seed = job.seed
                self._use(job.scenario, job.env)
            else:
                self.current_seed = job
                self._use(scenario_of(job, self.config.scenarios))
            self.rng = np.random.default_rng([self.config.exploration_seed, self.current_seed])
            self.obs, _ = self.env.reset(seed=self.current_seed)
            if self.env.agents:
                return {a: self.obs[a] for a in self.env.agents}
        return None

    def step(self, plans: dict[str, Plan], defer_rollouts: bool = False
             ) -> tuple[list[AgentStep], dict[str, dict] | None]:
        """Forward-simulate every plan's candidates, execute the chosen ones (drawn, in sorted agent order,
        for plans with probabilities) and step the env.

        With ``defer_rollouts`` the forward simulations are only prepared (their inputs copied out of the
        scene before the step): the steps' ``returns`` are None, and :meth:`rollouts` runs them later with
        the same results (a worker runs them while the planner of the main process works). They must be
        fetched before the next step.

        Returns:
            One :class:`AgentStep` per planned CBV, and the next observations of the acting CBVs
            (None when the scenario is over).

        Raises:
            RuntimeError: when the rollouts that the previous step deferred were not fetched.
        """
        cfg = self.config
        assert cfg is not None  # set by configure()
        if self.pending:
            raise RuntimeError(f"the rollouts deferred by the previous step ({sorted(self.pending)}) were not "
                               "fetched; call rollouts() before the next step")
        returns: dict[str, np.ndarray | None] = {}
        teacher, actions, executed = {}, {}, {}
        for agent in sorted(plans):
            plan = plans[agent]
            executed[agent] = (plan.executed if plan.probabilities is None
                               else sample_index(plan.probabilities, float(self.rng.random())))
        for agent, plan in plans.items():
            if cfg.horizon > 0:
                rollout = self.env.prepare_rollout(agent, plan.candidates, horizon=cfg.horizon, gamma=cfg.gamma,
                                                   line_of=plan.line_of)
                if defer_rollouts:
                    self.pending[agent], returns[agent] = rollout, None
                else:
                    returns[agent] = _returns(rollout)
                teacher[agent] = (self.env.rule_based_plan(agent, cfg.horizon, self.teacher_speed).mean_speed
                                  if cfg.record_teacher else float("nan"))
            else:
                returns[agent], teacher[agent] = np.zeros(len(plan.candidates), dtype=np.float32), 0.0
            actions[agent] = plan.candidates[executed[agent]]
        world = self.env.sim.world
        vehicles = {agent: self.env.vehicle_of(agent) for agent in plans}
        before = av_scene(world) if cfg.record_av_context else None
        obs, rewards, terms, truncs, infos = self.env.step(actions)
        context = dict.fromkeys(plans)
        if before is not None:
            after = av_scene(world)
            context = {agent: AVContext(features=features(before, vid), next_features=features(after, vid),
                                        distance=distance_to(before, vid), next_distance=distance_to(after, vid),
                                        collision=bool(infos[agent].get("collision", False)) and touching(after, vid),
                                        gap=smallest_gap(before), next_gap=smallest_gap(after))
                       for agent, vid in vehicles.items()}
        steps = [AgentStep(agent=a, scenario=cast(str, self.scenario), returns=returns[a], teacher_speed=teacher[a], reward=float(rewards[a]),
                           collision=bool(infos[a].get("collision", False)), offroad=bool(infos[a].get("offroad", False)),
                           terminated=bool(terms[a]), truncated=bool(truncs[a]), executed=int(executed[a]),
                           final_observation=obs.get(a) if truncs[a] and not terms[a] else None, av=context[a])
                 for a in plans]
        self.obs = obs
        if not self.env.agents:
            if self.recorder is not None and self.recorder.episodes:
                self.records.append((cast(int, self.current_seed), cast(str, self.scenario),
                                     self.recorder.episodes[-1]))
                self.recorder.clear()
            return steps, None
        return steps, {a: obs[a] for a in self.env.agents}

    def rollouts(self) -> dict[str, np.ndarray]:
        """Run the forward simulations that the last step deferred: their ``(G,)`` returns by agent (empty
        when it deferred none)."""
        done = {agent: _returns(rollout) for agent, rollout in self.pending.items()}
        self.pending = {}
        return done

    def episode_records(self) -> list[tuple[int, str, EpisodeRecord]]:
        """``(seed, scenario, record)`` of every finished scenario (with ``record_metrics``)."""
        return list(self.records)


def _returns(rollout: PendingRollout) -> np.ndarray:
    """The ``(G,)`` forward-simulation returns of a prepared rollout, as collection stores them."""
    return np.asarray(rollout.run().returns, dtype=np.float32)


class RunnerHost:
    """The runners that one worker (a process, a Ray actor, or this process) hosts, by runner index."""

    def __init__(self, config: RunnerConfig, seeds: dict[int, list[int | EpisodeJob]]) -> None:
        self.runners: dict[int, ScenarioRunner] = {}
        self.configure(config, seeds)

    def configure(self, config: RunnerConfig, seeds: dict[int, list[int | EpisodeJob]]) -> None:
        """Host the runners named in ``seeds`` (runner index -> its seeds); runners kept from earlier
        calls keep their envs (see :meth:`ScenarioRunner.configure`), the others are dropped."""
        self.runners = {r: self.runners[r] if r in self.runners else ScenarioRunner(config, s)
                        for r, s in seeds.items()}
        for r, s in seeds.items():
            self.runners[r].configure(config, s)

    def call(self, command: str, payloads: dict[int, tuple]) -> dict[int, Any]:
        """``command(*payload)`` on each runner named in ``payloads``, in index order."""
        return {r: getattr(self.runners[r], command)(*payloads[r]) for r in sorted(payloads)}


WORKER_PRELOAD = ("rift_agents.collection.runners",)
"""What the server of the worker processes imports once (:func:`worker_context`): this module, and with
it rift_env, highway-env and torch."""


def worker_context(start_method: Literal["forkserver", "spawn"] | None = None) -> ForkServerContext | SpawnContext:
    """How worker processes start: ``forkserver`` where the platform has it (Linux, macOS), else
    ``spawn`` (Windows).

    A worker forked from the server starts in milliseconds instead of the several seconds a fresh
    interpreter takes to import :data:`WORKER_PRELOAD`; the server itself starts once per process, on
    first use. Either way a worker is a clean process: no threads and no state of the caller beyond what
    ``spawn`` gives (its ``__main__`` module is imported again). One difference from ``spawn``: a worker
    sees the environment variables of the moment the server started, not those of the moment it starts.
    ``start_method`` forces one of the two.
    """
    if start_method not in (None, "forkserver", "spawn"):
        raise ValueError(f"start_method must be None, 'forkserver' or 'spawn', got {start_method!r}")
    if start_method == "spawn" or (start_method is None and "forkserver" not in mp.get_all_start_methods()):
        return mp.get_context("spawn")
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(list(WORKER_PRELOAD))  # (no effect once the server runs)
    return ctx


def hosted_by(runners: int, workers: int) -> list[list[int]]:
    """The runner indices of each of ``workers`` workers: runner ``r`` runs on worker ``r % workers``."""
    return [list(range(w, runners, workers)) for w in range(workers)]


class _ByValuePickler(ForkingPickler):
    """The pickler of multiprocessing's pipes without the reducers that torch registers on it: tensors
    travel by value, not as shared-memory handles."""

    _extra_reducers: ClassVar[dict] = {}


def _by_value(config: RunnerConfig) -> bytes:
    """``config`` as a message for a worker of this pool, by value: the tensors of a policy in its env
    settings (e.g. a planner ``av_policy``) travel as bytes, not as the shared-memory handles that
    torch's multiprocessing reductions would send, which some sandboxes refuse (``unable to resize
    file``). Only this pool's own messages are read back (:func:`_from_pool`), never a file."""
    return bytes(_ByValuePickler.dumps(config))


def _from_pool(message: bytes) -> RunnerConfig:
    return ForkingPickler.loads(message)


def _serve(conn, config: bytes, seeds: dict[int, list[int | EpisodeJob]]) -> None:
    host = RunnerHost(_from_pool(config), seeds)
    try:
        while True:
            command, payload = conn.recv()
            if command == "close":
                break
            if command == "configure":
                config, runner_seeds = payload
                host.configure(_from_pool(config), runner_seeds)
                conn.send(None)
            else:
                conn.send(host.call(command, payload))
    except (EOFError, KeyboardInterrupt):
        pass
    finally:
        conn.close()


class _Sender:
    """Writes a pipe from a thread of its own, so that this process never blocks on a full pipe: a worker
    busy with one command does not read the next, and one that is writing a large reply waits for this
    process to read it; were this process blocked writing meanwhile, both would wait forever.
    :meth:`RunnerPool.submit` writes through it to a worker that has replies unread (and directly to an
    idle one). Messages are pickled by the caller (pickling errors are raised there) and written in the
    order given."""

    def __init__(self, pipe) -> None:
        self.pipe = pipe
        self._queue: queue.SimpleQueue[bytes | None] = queue.SimpleQueue()
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, daemon=True, name="runner-pool-sender")
        self._thread.start()

    def send(self, message: Any) -> None:
        if self.error is not None:
            raise RuntimeError("a runner worker's pipe failed") from self.error
        self._queue.put(bytes(ForkingPickler.dumps(message)))

    def _run(self) -> None:
        while (data := self._queue.get()) is not None:
            try:
                self.pipe.send_bytes(data)
            except (BrokenPipeError, OSError) as exc:  # the worker is gone; reading its reply raises
                self.error = exc
                return

    def stop(self) -> None:
        """Write what is queued, then end the thread."""
        self._queue.put(None)
        self._thread.join(timeout=10)


class Reply:
    """The results of a command sent to a pool's runners (:meth:`RunnerPool.submit`): ``result()`` waits
    for them."""

    def __init__(self, pool: RunnerPool | None = None, workers: tuple[int, ...] = (),
                 value: dict[int, Any] | None = None) -> None:
        self.pool, self.workers, self.value = pool, workers, value
        self.done = pool is None

    def result(self) -> dict[int, Any]:
        """The results by runner index (waiting for the workers)."""
        if self.done:
            return cast(dict, self.value)
        assert self.pool is not None
        return self.pool._read(self)


class RunnerPool:
    """Scenario runners hosted by ``workers`` workers: all in this process when ``workers`` is 1, else
    one process per worker (:func:`worker_context`), runner ``r`` on worker ``r % workers`` (:func:`hosted_by`).

    The number of runners is the number of seed lists (:meth:`configure` may change it); what they
    compute does not depend on ``workers``, only how it is spread over the processes.

    Args:
        config: shared runner settings.
        seeds: one seed list per runner (None: no runner until :meth:`configure`).
        workers: worker processes (1: none, everything in this process).
        start_method: how the worker processes start, "forkserver" or "spawn" (None: :func:`worker_context`'s
            choice); the results do not depend on it.
    """

    def __init__(self, config: RunnerConfig, seeds: list[list[int | EpisodeJob]] | None = None, workers: int = 1,
                 start_method: Literal["forkserver", "spawn"] | None = None) -> None:
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise ValueError(f"workers must be an int >= 1, got {workers!r}")
        ctx = worker_context(start_method)
        seeds = [] if seeds is None else seeds
        self.workers = workers
        self.size = len(seeds)
        self._unread: deque[Reply] = deque()  # commands sent whose replies are not read yet, in order
        if workers > 1:
            self._pipes, self._procs = [], []
            for members in hosted_by(len(seeds), workers):
                parent, child = ctx.Pipe()
                proc = ctx.Process(target=_serve, args=(child, _by_value(config), {r: list(seeds[r]) for r in members}),
                                   daemon=True)
                proc.start()
                child.close()
                self._pipes.append(parent)
                self._procs.append(proc)
            self._senders = [_Sender(pipe) for pipe in self._pipes]
        else:
            self._host = RunnerHost(config, {r: list(s) for r, s in enumerate(seeds)})

    def configure(self, config: RunnerConfig, seeds: list[list[int | EpisodeJob]]) -> None:
        """Give the pool ``len(seeds)`` runners with new settings and seeds (the worker processes stay,
        and so do the envs of the runners they already hosted)."""
        self.size = len(seeds)
        if self.workers == 1:
            self._host.configure(config, {r: list(s) for r, s in enumerate(seeds)})
            return
        if self._unread:  # the replies of earlier commands come first
            self._read(self._unread[-1])
        for pipe, members in zip(self._pipes, hosted_by(len(seeds), self.workers), strict=True):
            pipe.send(("configure", (_by_value(config), {r: list(seeds[r]) for r in members})))
        for pipe in self._pipes:
            pipe.recv()

    def call(self, command: str, payloads: dict[int, tuple]) -> dict[int, Any]:
        """Run ``command(*payload)`` on the runners named in ``payloads`` (in parallel across processes);
        the results by runner index."""
        return self.submit(command, payloads).result()

    def submit(self, command: str, payloads: dict[int, tuple]) -> Reply:
        """:meth:`call` without waiting: the workers start on it now, and this process may go on with
        other work; the :class:`Reply`'s ``result()`` waits for the results (in this process, with one
        worker, they are computed now). Replies are read in the order the commands were sent, so later
        calls may be made before ``result()``."""
        if self.workers == 1:
            return Reply(value=self._host.call(command, payloads))
        unknown = [r for r in payloads if not 0 <= r < self.size]
        if unknown:
            raise ValueError(f"no runner {unknown} in a pool of {self.size}")
        parts = {w: {r: payloads[r] for r in members if r in payloads}
                 for w, members in enumerate(hosted_by(self.size, self.workers))}
        parts = {w: part for w, part in parts.items() if part}
        busy = {w for reply in self._unread for w in reply.workers}
        for w, part in parts.items():
            if w in busy:  # it may be writing a reply that is not read yet: write from the sender's thread
                self._senders[w].send((command, part))
            else:  # idle, reading its pipe (and the sender's queue is empty: all it sent has been answered)
                self._pipes[w].send((command, part))
        reply = Reply(pool=self, workers=tuple(parts))
        self._unread.append(reply)
        return reply

    def _read(self, reply: Reply) -> dict[int, Any]:
        """Read the replies of the commands sent up to ``reply``, in order; ``reply``'s results."""
        while not reply.done:
            first = self._unread.popleft()
            results: dict[int, Any] = {}
            for w in first.workers:
                results.update(self._pipes[w].recv())
            first.value, first.done = {r: results[r] for r in sorted(results)}, True
        return cast(dict, reply.value)

    def close(self) -> None:
        """Stop the worker processes, if any (one that has not exited within 10 s is terminated)."""
        if self.workers > 1:
            for sender in self._senders:
                try:
                    sender.send(("close", ()))
                except RuntimeError:  # the pipe already failed
                    pass
                sender.stop()
            for proc in self._procs:
                proc.join(timeout=10)
                if proc.is_alive():
                    proc.terminate()

    def __enter__(self) -> RunnerPool:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
