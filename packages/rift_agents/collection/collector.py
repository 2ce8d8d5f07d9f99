"""Closed-loop collection for RL fine-tuning (SPEC section 12, paper Algorithm 1).

The old policy (eval mode) drives every CBV of one or more :func:`rift_env.parallel_env` scenarios
(:class:`~rift_agents.collection.runners.RunnerPool`: in this process or in worker processes, or Ray actors,
:mod:`rift_agents.collection.backends`; one batched planner call per step across all of them). :attr:`CollectConfig.scenarios` may name several scenarios: seed
``s`` then runs ``scenarios[s % len(scenarios)]`` (:func:`~rift_agents.scenarios.scenario_of`), so
consecutive seeds cycle through them and a collection stays deterministic. At each CBV step it outputs ``G = R x M`` candidates and their
scores; all ``G`` are forward-simulated (SPEC section 7) and their returns become group advantages.
The executed candidate is the greedy one (``CollectConfig.exploration = "greedy"``: RIFT, GRPO, SFT
and every evaluation) or drawn from the policy's softmax over the candidates (``"sample"``: PPO,
REINFORCE, RTR, RS), by the runner of the scenario from a generator seeded with
``CollectConfig.exploration_seed`` and the scenario's seed, so that a run is deterministic whatever the
number of workers. Each transition keeps what every fine-tuning method needs: the frozen generator's
decoder states (so the generator runs once per sample), the old logits, the candidate mask, the returns
and advantages, the executed index and its behaviour log-probability, the env reward, the step's
collision and off-road flags, the rule-based teacher's speed and the candidates' speeds, which CBV life
the step belongs to, and, for the last row of a life cut short (the scenario ended or the buffer
filled up), the mean decoder state of the state after it (the value bootstrap ``V(s_{t+1})``).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
import torch

from rift_agents.collection.backends import BackendConfig, Pool, make_executor
from rift_agents.collection.runners import (
    DEFAULT_CONCURRENT_SCENARIOS,
    FORWARD,
    EpisodeJob,
    Plan,
    RunnerConfig,
    RunnerPool,
)
from rift_agents.collection.transitions import Transitions, av_defaults
from rift_agents.planner.batch import collate, concat_batches, to_actions
from rift_agents.planner.model import PlutoPolicy
from rift_agents.planner.value import mean_candidate_state
from rift_agents.scenarios import BUILTIN_SCENARIOS, MIXED, check_scenarios
from rift_agents.targets.advantages import group_advantages
from rift_agents.targets.returns import successor_index
from rift_agents.targets.teacher import path_speed
from rift_env.config import REWARD_STYLES, TRAINING_MAX_CBVS
from rift_env.validation import FrozenDict, check_choice, check_int, check_range, frozen_mapping, store_field


@dataclass(frozen=True)
class CollectConfig:
    """How transitions are collected."""

    horizon: int = FORWARD.horizon
    """Forward-simulation steps (4 s)."""
    gamma: float = FORWARD.gamma
    """Discount of the forward-simulation returns."""
    max_cbvs: int = TRAINING_MAX_CBVS
    """CBVs at a time (3 for training, 2 for evaluation)."""
    reward_style: str = "normal"
    """Driving style of the reward model."""
    teacher_speed: float | None = None
    """Target speed of the rule-based teacher of SFT, RTR and RS [m/s]; None: the ``cruise_speed`` of
    each step's scenario (10 m/s on the Intersection, 20 on the Highway)."""
    scenarios: tuple[str, ...] = ("intersection",)
    """Scenarios of the seeds, cycled (seed ``s`` runs ``scenarios[s % len(scenarios)]``); ``("mixed",)``:
    the five built-in ones (:data:`rift_agents.scenarios.BUILTIN_SCENARIOS`)."""
    exploration: str = "greedy"
    """How the executed candidate is chosen: "greedy" (the argmax of the scores) or "sample" (drawn
    from their softmax); :attr:`rift_agents.methods.MethodConfig.exploration`."""
    exploration_seed: int = 0
    """Seed of the draws (with each scenario's seed); the fine-tuning run's seed."""
    record_teacher: bool = True
    """Run the rule-based teacher on every CBV step (``Transitions.teacher_speed``, which SFT, RTR and RS
    read); a fine-tuning run turns it off for the other methods, an evaluation always. False: the
    teacher speeds are NaN (about 2 ms less per CBV step)."""
    record_av_context: bool = False
    """Record every step as the AV sees it (the ``av_*`` fields of :class:`Transitions`), which the
    adversarial methods need (:attr:`rift_agents.methods.MethodConfig.adversarial`); the fine-tuning
    run sets it for them. False: the fields keep their empty defaults (about 2 ms less per env step)."""
    env_overrides: Mapping[str, Any] = field(default_factory=FrozenDict)
    """Further :class:`rift_env.EnvConfig` overrides for every scenario (e.g. ``av_policy``); not the
    scenario itself (``scenarios``)."""
    concurrent_scenarios: int | None = DEFAULT_CONCURRENT_SCENARIOS
    """Scenarios run at once: ``R`` runners, runner ``r`` taking the seeds ``seeds[r::R]`` in order,
    stepped in lock step with one planner call for the CBVs of all of them (batches of about ``1.5 R``
    CBVs: the planner's cost per CBV falls from about 7 ms alone to 3 ms in a batch of 16) and spread
    over the workers. The transitions depend on ``R`` (the planner's floats depend on its batch), not
    on the number of workers or the backend. None: one runner per worker (the behaviour before this
    field existed; the results then depend on ``workers``)."""
    pipeline_groups: int = 1
    """Groups of runners that take turns (:func:`runner_group`): with 2, the workers run the step of one
    half of the runners while this process plans the other half's, so that planner and envs overlap
    (on 2 cores an evaluation runs about 1.2 to 1.3 times as fast, docs/performance.md). Each planner
    call then plans one group's CBVs, so the transitions differ from those of 1 group by the planner's
    rounding; they still do not depend on the number of workers or the backend. 1: every runner's step
    is planned and run at once (the behaviour before this field existed)."""

    def __post_init__(self) -> None:
        store_field(self, "env_overrides", frozen_mapping("env_overrides", self.env_overrides))
        names = BUILTIN_SCENARIOS if tuple(self.scenarios) == (MIXED,) else self.scenarios
        store_field(self, "scenarios", check_scenarios(names, "CollectConfig.scenarios"))
        check_int("horizon", self.horizon, 0)
        check_range("gamma", self.gamma, 0.0, 1.0)
        check_int("max_cbvs", self.max_cbvs, 1, 16)
        check_choice("reward_style", self.reward_style, REWARD_STYLES)
        check_int("exploration_seed", self.exploration_seed, 0)
        if self.teacher_speed is not None:
            check_range("teacher_speed", self.teacher_speed, 0.0, low_open=True)
        if self.exploration not in ("greedy", "sample"):
            raise ValueError(f"exploration must be 'greedy' or 'sample', got {self.exploration!r}")
        check_concurrency(self.concurrent_scenarios)
        check_int("pipeline_groups", self.pipeline_groups, 1)
        if self.pipeline_groups > 1 and self.concurrent_scenarios is None:
            raise ValueError("pipeline_groups > 1 needs concurrent_scenarios (the runners it splits into groups)")
        if self.concurrent_scenarios is not None and self.pipeline_groups > self.concurrent_scenarios:
            raise ValueError(f"pipeline_groups={self.pipeline_groups} is more than the "
                             f"{self.concurrent_scenarios} concurrent scenarios it splits into groups")

    def runner_config(self, record_metrics: bool) -> RunnerConfig:
        """The settings of the scenario runners of this collection (``record_metrics``: record the
        metrics suite of every episode)."""
        env = {"max_cbvs": self.max_cbvs, "reward_style": self.reward_style, **self.env_overrides}
        return RunnerConfig(env=env, horizon=self.horizon, gamma=self.gamma, teacher_speed=self.teacher_speed,
                            record_metrics=record_metrics, scenarios=tuple(self.scenarios),
                            exploration_seed=int(self.exploration_seed), record_av_context=self.record_av_context,
                            record_teacher=self.record_teacher)


def check_concurrency(value: int | None) -> None:
    """Raise a ``ValueError`` unless ``value`` is None or an int >= 1 (scenarios run at once)."""
    if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
        raise ValueError(f"concurrent_scenarios must be None or an int >= 1, got {value!r}")


def runner_count(concurrent_scenarios: int | None, workers: int) -> int:
    """The runners of a collection: ``concurrent_scenarios``, or one per worker where it is None."""
    check_concurrency(concurrent_scenarios)
    return workers if concurrent_scenarios is None else concurrent_scenarios


def runner_group(runner: int, runners: int, groups: int) -> int:
    """The group of ``runner`` of ``runners`` split into ``groups`` contiguous blocks of (nearly) equal size
    (:attr:`CollectConfig.pipeline_groups`): runners ``0 .. runners // groups - 1`` are group 0, and so
    on. It depends on the runners, not on the workers, and a block of consecutive runners spreads over
    all workers (runner ``r`` runs on worker ``r % workers``)."""
    if not 0 <= runner < runners or not 1 <= groups <= runners:
        raise ValueError(f"runner {runner} of {runners} in {groups} groups")
    return runner * groups // runners


@dataclass(frozen=True)
class _Planned:
    """A planned step of some runners: the (runner, CBV) keys in row order, the planner's output, the
    plans sent to the runners, the candidate actions, the log-probabilities and the planner inputs
    (when stored)."""

    keys: list[tuple[int, str]]
    out: Any
    plans: dict[int, dict[str, Plan]]
    candidates: np.ndarray
    logp: torch.Tensor
    batch: Any


def _store_av_context(store: dict[str, list], contexts: list) -> None:
    """Append the ``av_*`` fields of one step's rows (:class:`rift_env.av_context.AVContext`; the
    defaults of :func:`av_defaults` for rows without one)."""
    if any(c is None for c in contexts):
        for name, value in av_defaults(len(contexts)).items():
            store[name].append(value)
        return
    store["av_features"].append(torch.as_tensor(np.stack([c.features for c in contexts]), dtype=torch.float32))
    store["av_next_features"].append(torch.as_tensor(np.stack([c.next_features for c in contexts]),
                                                     dtype=torch.float32))
    for name, attribute in (("av_distance", "distance"), ("av_next_distance", "next_distance"), ("av_gap", "gap"),
                            ("av_next_gap", "next_gap")):
        store[name].append(torch.tensor([getattr(c, attribute) for c in contexts], dtype=torch.float32))
    store["av_collision"].append(torch.tensor([c.collision for c in contexts], dtype=torch.bool))


def _line_of(reference_lines_mask: np.ndarray, r: int, m: int) -> np.ndarray:
    """Reference line of every candidate; candidates of padded lines use the first valid line."""
    line = np.repeat(np.arange(r), m)
    valid = np.asarray(reference_lines_mask)[:r] > 0
    return np.where(valid[line], line, int(np.argmax(valid)))


def _mean_states(policy: PlutoPolicy, observations: list[dict]) -> torch.Tensor:
    """:func:`mean_candidate_state` of the planner on observations (one batched call)."""
    with torch.no_grad():
        out = policy(collate(observations, policy.config))
    return mean_candidate_state(out.hidden, out.candidate_mask)


def _bootstrap_states(pooled: torch.Tensor, track: torch.Tensor, done: torch.Tensor, after: dict[int, torch.Tensor],
                      keep: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The ``bootstrap_state`` and ``bootstrap`` of the first ``keep`` of the collected rows.

    Args:
        pooled: ``(n, D)`` mean decoder state of every collected row (``n >= keep``).
        track: ``(n,)`` id of the CBV life of every collected row.
        done: ``(n,)`` whether the CBV's life ended with the row (terminated or truncated).
        after: row -> the mean decoder state after it, for rows whose next state is no collected row
            (truncated by the scenario's end, or the last step of a life that goes on).
        keep: rows kept in the buffer.

    The last kept row of a life that is not done bootstraps from its next collected row when there is
    one (the buffer cut the life), else from ``after``; a truncated row from ``after``.
    """
    successor = successor_index(track.numpy())
    state = torch.zeros(keep, pooled.shape[1])
    has = torch.zeros(keep, dtype=torch.bool)
    done_np = done.numpy()
    kept_successor = successor_index(track[:keep].numpy())
    for i in np.flatnonzero(kept_successor[:keep] < 0):
        j = int(successor[i])
        if j >= keep and not done_np[i]:
            state[i], has[i] = pooled[j], True
        elif int(i) in after:
            state[i], has[i] = after[int(i)], True
    return state, has


def collect(policy: PlutoPolicy, steps: int, seeds: Sequence[int | EpisodeJob] | np.ndarray,
            config: CollectConfig | None = None,
            progress=None, whole_episodes: bool = False, workers: int = 1, record_metrics: bool = False,
            store_observations: bool = False, in_process: bool = False,
            pool: Pool | None = None, batch_per_runner: bool = False,
            backend: BackendConfig | None = None) -> tuple[Transitions, dict]:
    """Run scenarios from ``seeds`` until ``steps`` CBV steps are stored.

    A seed ``s`` runs :func:`~rift_agents.scenarios.scenario_of` ``(s, config.scenarios)``; an
    :class:`~rift_agents.collection.runners.EpisodeJob` names its scenario and settings of its own.

    ``R`` runners (:attr:`CollectConfig.concurrent_scenarios`; one per worker where it is None) run
    scenarios at once, runner ``r`` taking ``seeds[r::R]`` in order; ``workers > 1`` spreads them over
    that many processes (runner ``r`` on worker ``r % workers``), with the same results. With a forward
    simulation (``config.horizon > 0``) the workers run a step's rollouts while this process plans the
    next step (deferred rollouts, :meth:`ScenarioRunner.step <rift_agents.collection.runners.ScenarioRunner.step>`),
    which changes when the returns are computed, not what they are. With
    ``workers = 1`` everything runs in this process. ``backend`` runs the runners elsewhere (e.g. on
    Ray actors, :mod:`rift_agents.collection.backends`) with the same results.

    Args:
        policy: the planner that drives the CBVs (greedy or sampled, ``config.exploration``).
        steps: CBV steps to store (with ``whole_episodes``, 0 or less: run every seed).
        seeds: scenario seeds (or :class:`~rift_agents.collection.runners.EpisodeJob` instances), in order.
        config: the collection settings (default :class:`CollectConfig`).
        progress: an optional tqdm bar, advanced by the stored steps.
        whole_episodes: finish the running scenarios after ``steps`` are reached (for evaluation), and
            run every seed when ``steps`` is 0 or less.
        workers: env worker processes (1: all in this process); the results do not depend on it.
        record_metrics: record the metrics suite of every scenario (``stats["episode_records"]``, in
            order of seed and scenario, their seeds ``stats["episode_seeds"]`` and scenarios
            ``stats["episode_scenarios"]``).
        store_observations: keep the planner inputs (for methods that train the generator).
        in_process: run all runners in this process (same results as worker processes).
        pool: a runner pool to reuse (a :class:`~rift_agents.collection.runners.RunnerPool`, or
            :meth:`rift_agents.collection.backends.Executor.runner_pool`'s; it stays open; its workers count as
            ``workers``); by default a pool is made for this call and closed after it.
        batch_per_runner: one planner call per runner and step (the CBVs of one scenario) instead of
            one over all runners: the planner's inputs are then those of the scenario alone, whatever
            runs beside it (the evaluations recorded before ``concurrent_scenarios`` existed); one call
            over all runners is faster.
        backend: where the pool made for this call runs (:class:`~rift_agents.collection.backends.BackendConfig`;
            its ``workers`` are the runners, ``workers`` must then be 1 or the same); None: the local
            pool of ``workers`` (``in_process`` as above).

    Returns:
        The transitions and statistics (episodes used, stored CBV steps in all and per scenario, mean
        executed return, mean env reward).

    Raises:
        ValueError: when the seeds run out before ``steps`` are stored (``whole_episodes`` False).
    """
    config = config or CollectConfig()
    if backend is not None:
        if workers not in (1, backend.workers):
            raise ValueError(f"workers={workers} and a backend of {backend.workers} workers; give one of them")
        workers = backend.workers
    if pool is not None:
        workers = pool.workers
    if workers < 1:
        raise ValueError(f"workers must be at least 1, got {workers}")
    runners = runner_count(config.concurrent_scenarios, workers)
    policy.eval()
    sample = config.exploration == "sample"
    if whole_episodes and steps <= 0:
        steps = 1 << 62
    seeds = [s if isinstance(s, EpisodeJob) else int(s) for s in seeds]
    seed_lists = [seeds[r::runners] for r in range(runners)]
    own_pool = pool is None
    executor = None
    if own_pool and backend is not None and backend.kind != "local":
        executor = make_executor(backend)
        pool = executor.runner_pool(config.runner_config(record_metrics), seed_lists)
    elif own_pool:
        pool = RunnerPool(config.runner_config(record_metrics), seed_lists, 1 if in_process else workers)
    else:
        assert pool is not None  # not own_pool
        pool.configure(config.runner_config(record_metrics), seed_lists)
    store: dict[str, list] = {f.name: [] for f in fields(Transitions)}
    tracks: dict[tuple[int, int, str], int] = {}
    episode_of = [0] * runners
    scenario_rows: list[str] = []
    pooled: list[torch.Tensor] = []
    after: dict[int, torch.Tensor] = {}  # row -> mean decoder state of the state after it (truncated lives)
    defer = config.horizon > 0  # the workers forward-simulate a step while the planner plans the next

    def fill(reply, keys: list[tuple[int, str]], block: int) -> None:
        """The returns of a step whose rollouts were deferred, and their advantages, into its block."""
        done = reply.result()
        returns = torch.as_tensor(np.stack([done[r][a] for r, a in keys]), dtype=torch.float32)
        store["returns"][block] = returns
        store["advantages"][block] = group_advantages(returns, store["candidate_mask"][block])

    n = 0
    group_of = [runner_group(r, runners, config.pipeline_groups) for r in range(runners)]
    groups = range(config.pipeline_groups)
    live_in: list[dict[int, dict]] = [{} for _ in groups]  # group -> runner -> its CBVs' observations
    last_in: list[dict[tuple[int, str], int]] = [{} for _ in groups]  # group -> (runner, CBV) -> last row
    deferred_of: dict[int, tuple[Any, list[tuple[int, str]], int]] = {}  # group -> its last step's rollouts
    in_flight: deque[tuple[int, _Planned, Any]] = deque()  # steps sent to the runners, in order

    def plan(live: dict[int, dict]) -> _Planned:
        """One planner call for the CBVs of ``live`` (runner -> CBV -> observation): the plans of every CBV."""
        keys = [(r, a) for r in sorted(live) for a in live[r]]
        if batch_per_runner:
            batches = [collate([live[r][a] for a in live[r]], policy.config) for r in sorted(live)]
            with torch.no_grad():
                outs = [policy(b) for b in batches]
            out = type(outs[0])(**{f.name: torch.cat([getattr(o, f.name) for o in outs]) for f in fields(outs[0])})
            batch = concat_batches(batches) if store_observations else None
        else:
            batch = collate([live[r][a] for r, a in keys], policy.config)
            with torch.no_grad():
                out = policy(batch)
        b, lines, modes = out.trajectories.shape[:3]
        candidates = to_actions(out.trajectories.reshape(b, lines * modes, *out.trajectories.shape[-2:]))
        greedy = out.logits.argmax(dim=1)
        logp = torch.log_softmax(out.logits, dim=1)
        probabilities = logp.exp().double().numpy() if sample else None
        plans: dict[int, dict[str, Plan]] = {r: {} for r in live}
        for i, (r, a) in enumerate(keys):
            plans[r][a] = Plan(candidates=candidates[i], executed=int(greedy[i]),
                               line_of=_line_of(live[r][a]["reference_lines_mask"], lines, modes),
                               probabilities=None if probabilities is None else probabilities[i])
        return _Planned(keys, out, plans, candidates, logp, batch)

    def store_step(group: int, planned: _Planned, results: dict[int, tuple]) -> None:
        """The transitions of a planned step from the runners' ``results``; the group's next observations,
        new scenarios for its finished runners while steps are missing, and its deferred rollouts."""
        nonlocal n
        keys, out = planned.keys, planned.out
        b = len(keys)
        by_key = {(r, s.agent): s for r, (agent_steps, _) in results.items() for s in agent_steps}
        rows = [by_key[k] for k in keys]
        executed = torch.tensor([s.executed for s in rows], dtype=torch.long)
        scenario_rows.extend(s.scenario for s in rows)
        store["hidden"].append(out.hidden)
        store["candidate_mask"].append(out.candidate_mask)
        store["old_logits"].append(out.logits)
        if defer:  # filled in by fill() when the rollouts arrive
            store["returns"].append(None)
            store["advantages"].append(None)
        else:
            returns = torch.as_tensor(np.stack([s.returns for s in rows]), dtype=torch.float32)
            store["returns"].append(returns)
            store["advantages"].append(group_advantages(returns, out.candidate_mask))
        store["executed"].append(executed)
        store["behaviour_logp"].append(planned.logp.gather(1, executed[:, None]).squeeze(1) if sample
                                       else torch.zeros(b))
        store["env_reward"].append(torch.tensor([s.reward for s in rows], dtype=torch.float32))
        store["done"].append(torch.tensor([s.terminated or s.truncated for s in rows]))
        store["terminated"].append(torch.tensor([s.terminated for s in rows]))
        store["collision"].append(torch.tensor([s.collision for s in rows]))
        store["offroad"].append(torch.tensor([s.offroad for s in rows]))
        store["teacher_speed"].append(torch.tensor([s.teacher_speed for s in rows], dtype=torch.float32))
        store["candidate_speed"].append(torch.as_tensor(path_speed(planned.candidates, max(config.horizon, 1)),
                                                        dtype=torch.float32))
        store["track"].append(torch.tensor([tracks.setdefault((r, episode_of[r], a), len(tracks))
                                            for r, a in keys], dtype=torch.long))
        _store_av_context(store, [s.av for s in rows])
        pooled.append(mean_candidate_state(out.hidden, out.candidate_mask))
        truncated = [i for i, s in enumerate(rows) if s.final_observation is not None]
        if truncated:  # the scenario ended: the state after the step bootstraps these lives
            states = _mean_states(policy, [rows[i].final_observation for i in truncated])
            for i, state in zip(truncated, states, strict=True):
                after[n + i] = state
        last_in[group] = {k: n + i for i, k in enumerate(keys)}
        if store_observations:
            store["observations"].append(planned.batch)
        n += b
        if progress is not None:
            progress.update(min(b, max(steps - (n - b), 0)))
        live = {r: o for r, (_, o) in results.items() if o is not None}
        finished = [r for r, (_, o) in results.items() if o is None]
        if finished and n < steps:  # new scenarios only while steps are missing
            restarted = pool.call("next_scenario", {r: () for r in finished})
            for r, o in restarted.items():
                if o is not None:
                    live[r] = o
                    episode_of[r] += 1
        live_in[group] = live
        if defer:  # the workers run them now, while this process plans the next step
            deferred_of[group] = (pool.submit("rollouts", {r: () for r in planned.plans}), keys,
                                  len(store["returns"]) - 1)

    try:
        started = pool.call("next_scenario", {r: () for r in range(runners)})
        for r, o in started.items():
            if o is not None:
                live_in[group_of[r]][r] = o
                episode_of[r] += 1
        # The groups take turns: a group's step is sent to the runners, and while they run it this process
        # plans the next group's (with one group, every step is planned, run and stored in turn).
        turn = 0
        while in_flight or (any(live_in) and (whole_episodes or n < steps)):
            group = turn % config.pipeline_groups
            turn += 1
            sent = False
            if live_in[group] and (whole_episodes or n < steps):
                planned = plan(live_in[group])
                live_in[group] = {}
                in_flight.append((group, planned, pool.submit("step", {r: (p, defer) for r, p in planned.plans.items()})))
                sent = True
            if in_flight and (len(in_flight) >= config.pipeline_groups or not sent):
                done_group, planned, reply = in_flight.popleft()
                results = reply.result()
                if done_group in deferred_of:  # computed by the workers while this process planned
                    fill(*deferred_of.pop(done_group))
                store_step(done_group, planned, results)
        for pending in deferred_of.values():  # the last rollouts of each group
            fill(*pending)
        live = {r: o for group_live in live_in for r, o in group_live.items()}
        last_keys = {k: row for group_last in last_in for k, row in group_last.items()}
        if n < steps and not whole_episodes:
            raise ValueError(f"{len(seeds)} seeds gave only {n} of {steps} CBV steps; pass more seeds")
        records = [rec for recs in pool.call("episode_records", {r: () for r in range(runners)}).values()
                   for rec in recs] if record_metrics else []
        cut = [(k, row) for k, row in last_keys.items() if k[0] in live and k[1] in live[k[0]]]
        if cut and not whole_episodes:  # lives going on after the last step: their next observation
            states = _mean_states(policy, [live[r][a] for (r, a), _ in cut])
            for (_, row), state in zip(cut, states, strict=True):
                after[row] = state
    finally:
        if own_pool:
            pool.close()
        if executor is not None:
            executor.close()
    if n == 0:
        raise ValueError(f"the {len(seeds)} seeds gave no CBV step")
    keep = n if whole_episodes else steps
    observations = store.pop("observations")
    obs = concat_batches(observations).index(slice(0, keep)) if store_observations else None
    for name in ("bootstrap_state", "bootstrap"):
        store.pop(name)
    full = {k: torch.cat(v) for k, v in store.items()}
    state, has_state = _bootstrap_states(torch.cat(pooled), full["track"], full["done"], after, keep)
    data = Transitions(**{k: v[:keep] for k, v in full.items()}, bootstrap_state=state, bootstrap=has_state,
                       observations=obs)
    kept = scenario_rows[:keep]
    stats = {"episodes": sum(episode_of), "cbv_steps": len(data),
             "cbv_steps_by_scenario": {name: kept.count(name) for name in config.scenarios if name in kept},
             "mean_executed_return": float(data.executed_returns.mean()) if len(data) else float("nan"),
             "mean_env_reward": float(data.env_reward.mean()) if len(data) else float("nan")}
    if record_metrics:
        ordered = sorted(records, key=lambda entry: entry[:2])
        stats["episode_records"] = [rec for *_, rec in ordered]
        stats["episode_seeds"] = [seed for seed, *_ in ordered]
        stats["episode_scenarios"] = [scenario for _, scenario, _ in ordered]
    return data, stats
