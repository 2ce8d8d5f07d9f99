"""One evaluator for every caller: metrics with bootstrap confidence intervals over scenario instances.

:func:`evaluate` runs a CBV policy on evaluation *episodes* (a scenario and a seed each), records
every episode with :class:`rift_env.metrics.MetricsRecorder` and returns an :class:`EvaluationReport`:
``report.metrics[KEY]`` and ``report.per_scenario[NAME][KEY]`` are :class:`Estimate` objects (``mean``,
``ci_low``, ``ci_high``) for every metric of :data:`rift_env.metrics.METRICS`. :func:`paired_difference`
compares two reports on identical episodes.

Policies:

* a planner (:class:`~rift_agents.planner.model.PlutoPolicy`, or a greedy
  :class:`~rift_agents.agent.PlannerAgent`): ``concurrent_scenarios`` scenarios run at once, each a
  stream of the episodes (:func:`rift_agents.collection.collector.collect`), spread over the env workers and stepped
  in lock step, and the CBVs of all of them are planned in one batched call per step; the greedy
  candidate is executed. The planner's floats depend on its batch, so the report depends on
  ``concurrent_scenarios`` (to rounding, seen as a near-tie decided the other way now and then), never
  on the number of workers or the backend. ``concurrent_scenarios=None`` plans each scenario's CBVs in
  a call of their own, whatever runs beside it: the evaluations recorded before the option existed,
  reproduced bit for bit, and about half as fast;
  ``horizon > 0`` also forward-simulates every candidate for the mean executed return (a diagnostic);
* any callable from one CBV observation to its action (e.g. :class:`rift_env.ReferenceLineFollower`,
  a sampling :class:`~rift_agents.agent.PlannerAgent`, a Stable-Baselines3 ``predict`` wrapper with
  ``env_overrides`` for its action and observation layout); with ``workers > 1`` it runs in ``spawn``
  worker processes and must be picklable.

Determinism: everything runs under ``torch.inference_mode()`` with the planner in eval mode and every
parameter's ``requires_grad`` off for the duration (restored afterwards), so a planner gives the same
numbers whatever its training state, wherever it is evaluated. A seeded reset determines a scenario, a
planner's choices do not depend on how the episodes are split over workers, and the bootstrap is
seeded: the same policy, episodes and settings give an identical report.

Confidence intervals: a bootstrap over scenario instances
(:class:`~rift_agents.evaluation.reports.BootstrapConfig`, :mod:`rift_agents.evaluation.reports`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable, Mapping, Sequence
from contextlib import contextmanager
from typing import Any, Literal, cast

import torch

from rift_agents.collection.backends import BackendConfig, backend_config, make_executor
from rift_agents.collection.runners import DEFAULT_CONCURRENT_SCENARIOS
from rift_agents.evaluation.reports import (
    DEFAULT_BOOTSTRAP,
    BootstrapConfig,
    Episode,
    EvaluationReport,
    episodes_for,
    report_of,
)
from rift_agents.planner.model import PlutoPolicy
from rift_env.config import EVALUATION_MAX_CBVS
from rift_env.metrics import PAPER, EpisodeRecord, MetricOptions, MetricsRecorder

EVAL_SEED_OFFSET = 1_000_000
"""Evaluation seeds start here, disjoint from the training seeds (below 1,000,000)."""


def as_planner(policy: Any) -> PlutoPolicy | None:
    """The planner behind ``policy`` when it is one (a PlutoPolicy, or a greedy PlannerAgent), else None."""
    from rift_agents.agent import PlannerAgent

    if isinstance(policy, PlutoPolicy):
        return policy
    if isinstance(policy, PlannerAgent) and policy.deterministic:
        return policy.policy
    return None


@contextmanager
def fixed_parameter_state(policy: torch.nn.Module):
    """Eval mode and ``requires_grad`` off for every parameter, inside ``torch.inference_mode()``;
    the previous modes and flags are restored on exit."""
    modes = {m: m.training for m in policy.modules()}
    flags = {p: p.requires_grad for p in policy.parameters()}
    policy.eval()
    policy.requires_grad_(False)
    try:
        with torch.inference_mode():
            yield policy
    finally:
        for module, mode in modes.items():
            module.training = mode
        for parameter, flag in flags.items():
            parameter.requires_grad_(flag)


def _clone_out_of_inference(data):
    """Transitions made under inference mode, as ordinary tensors (usable with autograd later)."""
    import dataclasses

    from rift_agents.planner.batch import PlannerBatch

    values = {}
    for f in dataclasses.fields(data):
        value = getattr(data, f.name)
        if isinstance(value, torch.Tensor):
            value = value.clone()
        elif isinstance(value, PlannerBatch):
            value = PlannerBatch(**{g.name: getattr(value, g.name).clone() for g in dataclasses.fields(value)})
        values[f.name] = value
    return type(data)(**values)


def _overrides_key(overrides: Mapping[str, Any] | None) -> tuple:
    return tuple(sorted((overrides or {}).items()))


def _run_planner(planner: PlutoPolicy, episodes: Sequence[Episode], env: dict[str, Any], horizon: int,
                 workers: int, pool, keep_transitions: bool,
                 episode_overrides: Mapping[Episode, Mapping[str, Any]] | None = None,
                 backend: BackendConfig | None = None, concurrent_scenarios: int | None = None,
                 pipeline_groups: int = 1):
    from rift_agents.collection.collector import CollectConfig, collect
    from rift_agents.collection.runners import EpisodeJob
    from rift_agents.scenarios import scenario_of

    max_cbvs = env.pop("max_cbvs")
    style = env.pop("reward_style")
    episode_overrides = episode_overrides or {}
    names = tuple(dict.fromkeys(e.scenario for e in episodes))
    cycled = not episode_overrides and all(scenario_of(e.seed, names) == e.scenario for e in episodes)
    # one collection over every episode: plain seeds where seed s runs names[s % n], else jobs that name
    # their scenario and settings (a route's density and time limit), so that all run concurrently
    jobs = [e.seed if cycled else EpisodeJob(e.seed, e.scenario, _overrides_key(episode_overrides.get(e)))
            for e in episodes]
    backend = backend_config(backend, workers)
    own = pool is None and backend.remote
    executor = make_executor(backend) if own else None
    if own:
        assert executor is not None  # made just above
        pool = executor.runner_pool(CollectConfig(max_cbvs=max_cbvs, reward_style=style, env_overrides=env,
                                                  horizon=horizon).runner_config(True))
    by_episode: dict[Episode, EpisodeRecord] = {}
    try:
        with fixed_parameter_state(planner):
            config = CollectConfig(horizon=horizon, max_cbvs=max_cbvs, reward_style=style, env_overrides=env,
                                   scenarios=names, record_teacher=False, concurrent_scenarios=concurrent_scenarios,
                                   pipeline_groups=pipeline_groups)
            data, stats = collect(planner, 0, jobs, config, whole_episodes=True, workers=workers,
                                  record_metrics=True, pool=pool, batch_per_runner=concurrent_scenarios is None)
            for seed, scenario, record in zip(stats["episode_seeds"], stats["episode_scenarios"],
                                              stats["episode_records"], strict=True):
                by_episode[Episode(scenario, seed)] = record
    finally:
        if own:
            assert pool is not None and executor is not None  # made above
            pool.close()
            executor.close()
    steps = len(data)
    executed = float(data.executed_returns.mean()) if horizon > 0 and steps else float("nan")
    transitions = _clone_out_of_inference(data) if keep_transitions else None
    return by_episode, {}, executed, steps, transitions


_WORKER_ENVS: dict[tuple, Any] = {}


def _callable_episode(policy: Callable, env_kwargs: dict[str, Any], episode: Episode,
                      overrides: Mapping[str, Any] | None = None) -> tuple[EpisodeRecord | None, dict[str, int]]:
    """Run one episode with a per-observation policy (in this process); None when no CBV ran. A policy
    with a ``for_scenario(name)`` method (e.g. :class:`rift_env.benchmark.RuleBasedCBVs`) drives with
    the policy it returns for the episode's scenario."""
    import rift_env

    key = (episode.scenario, id(env_kwargs), _overrides_key(overrides))
    entry = _WORKER_ENVS.get(key)
    if entry is None:
        env = rift_env.parallel_env(scenario=episode.scenario, **{**env_kwargs, **(overrides or {})})
        recorder = MetricsRecorder()
        recorder.attach(env.sim)
        entry = _WORKER_ENVS[key] = (env, recorder, env_kwargs)
    env, recorder, _ = entry
    recorder.clear()
    if callable(getattr(policy, "for_scenario", None)):
        policy = cast(Any, policy).for_scenario(episode.scenario)
    releases: dict[str, int] = {}
    obs, _ = env.reset(seed=episode.seed)
    ran = bool(env.agents)
    while env.agents:
        obs, _, terms, truncs, infos = env.step({agent: policy(obs[agent]) for agent in env.agents})
        for agent in terms:
            if terms[agent] or truncs[agent]:
                reason = infos[agent].get("release_reason", "truncated")
                releases[reason] = releases.get(reason, 0) + 1
    if not ran or not recorder.episodes:
        return None, releases
    return recorder.episodes[-1], releases


def _callable_chunk(policy: Callable, env_kwargs: dict[str, Any], episodes: list[Episode],
                    overrides: Sequence[Mapping[str, Any] | None] | None = None):
    overrides = overrides or [None] * len(episodes)
    with torch.inference_mode():
        out = [_callable_episode(policy, env_kwargs, e, o) for e, o in zip(episodes, overrides, strict=True)]
    for env, _, kwargs in list(_WORKER_ENVS.values()):
        if kwargs is env_kwargs:
            env.close()
    for key in [k for k, v in _WORKER_ENVS.items() if v[2] is env_kwargs]:
        del _WORKER_ENVS[key]
    return out


def _run_callable(policy: Callable, episodes: Sequence[Episode], env: dict[str, Any], workers: int,
                  episode_overrides: Mapping[Episode, Mapping[str, Any]] | None = None,
                  backend: BackendConfig | None = None):
    backend = backend_config(backend, workers)
    chunks = [list(episodes[w::workers]) for w in range(workers)]
    extra = [[(episode_overrides or {}).get(e) for e in chunk] for chunk in chunks]
    with make_executor(backend) as executor:  # local with 1 worker: in this process
        try:
            results = executor.map(_callable_chunk, [policy] * workers, [env] * workers, chunks, extra)
        except Exception as err:
            if not backend.remote or not any(word in f"{type(err).__name__} {err}".lower()
                                             for word in ("pickl", "serializ")):
                raise
            raise ValueError(f"workers > 1 and the Ray backend run the policy in worker processes, so it and the "
                             f"env settings must be picklable ({type(err).__name__}: {err}); use workers=1") from None
    releases: dict[str, int]
    by_episode, releases = {}, {}
    for chunk, out in zip(chunks, results, strict=True):
        for episode, (record, rel) in zip(chunk, out, strict=True):
            for k, v in rel.items():
                releases[k] = releases.get(k, 0) + v
            if record is not None:
                by_episode[episode] = record
    return by_episode, dict(sorted(releases.items())), float("nan"), 0, None


def policy_name(policy: Any) -> str:
    """A readable name of a policy (its class, or its ``__name__``)."""
    planner = as_planner(policy)
    if planner is not None:
        return type(policy).__name__ if planner is not policy else "PlutoPolicy"
    return getattr(policy, "__name__", None) or type(policy).__name__


def evaluate(policy: Any, scenarios: str | Sequence[str] | None = None, seeds: Iterable[int] | None = None, *,
             episodes: Sequence[Episode] | None = None,
             episode_overrides: Mapping[Episode, Mapping[str, Any]] | None = None, workers: int = 1,
             av_policy: Any = None, max_cbvs: int = EVALUATION_MAX_CBVS, reward_style: str = "normal",
             env_overrides: Mapping[str, Any] | None = None, pairing: Literal["cross", "cycle"] = "cross",
             horizon: int = 0, options: MetricOptions = PAPER, bootstrap: BootstrapConfig = DEFAULT_BOOTSTRAP,
             pool=None, keep_transitions: bool = False, name: str | None = None,
             meta: Mapping[str, Any] | None = None, backend: BackendConfig | None = None,
             concurrent_scenarios: int | None = DEFAULT_CONCURRENT_SCENARIOS,
             pipeline_groups: int = 1) -> EvaluationReport:
    """Evaluate a CBV policy on seeded episodes; metrics with bootstrap intervals (module docstring).

    Args:
        policy: a planner (PlutoPolicy, greedy PlannerAgent) or a callable observation -> action (one
            with a ``for_scenario(name)`` method drives each episode with the policy it returns for the
            episode's scenario, e.g. :class:`rift_env.benchmark.RuleBasedCBVs`).
        scenarios: a scenario name or several (with ``seeds``; or give ``episodes``).
        seeds: the seeds (e.g. ``range(1_000_000, 1_000_200)``).
        episodes: the episodes themselves, instead of ``scenarios`` and ``seeds`` (e.g. a route set's,
            :func:`evaluate_routes`).
        episode_overrides: further env settings of single episodes (e.g. a route's traffic density and
            time limit), over ``env_overrides``; the planner path runs all episodes in one collection
            (:class:`~rift_agents.collection.runners.EpisodeJob`), each with its own settings.
        workers: env worker processes (1: all in this process); results do not depend on it.
            With ``backend``, its ``workers`` (this must then be 1 or the same).
        av_policy: the AV's policy (None: the rule-based AV), an ``av_policy`` argument of the environments (:mod:`rift_env.config.policies`).
        max_cbvs: CBVs at a time (2 for evaluation in the paper).
        reward_style: the env's reward style (it changes the CBVs' rewards and the forward-simulation
            returns, not the metrics).
        env_overrides: further :func:`rift_env.parallel_env` settings (not the scenario).
        pairing: how scenarios and seeds make episodes (:func:`episodes_for`).
        horizon: planner path: forward-simulation steps for the executed return (0: none).
        options: metric conventions (default: the paper's).
        bootstrap: interval settings.
        pool: planner path: a runner pool of ``workers`` runners to reuse (a
            :class:`~rift_agents.collection.runners.RunnerPool` or :meth:`rift_agents.collection.backends.Executor.runner_pool`'s).
        keep_transitions: planner path: keep the transitions in ``report.transitions``.
        name: the policy's name in the report (default: from its type).
        meta: free JSON data stored in the report.
        backend: where the env workers run (:class:`~rift_agents.collection.backends.BackendConfig`: the local
            pool, or Ray with ``kind="ray"``); None: the local pool of ``workers``. The report is the same
            on either.
        concurrent_scenarios: planner path: scenarios run at once, their CBVs planned in one call
            (:attr:`rift_agents.collection.collector.CollectConfig.concurrent_scenarios`); the report depends on it
            to rounding, not on ``workers``. None: one planner call per scenario (the earlier
            evaluations, bit for bit).
        pipeline_groups: planner path: groups of the concurrent scenarios that take turns, one group's
            envs stepping while the next group is planned
            (:attr:`rift_agents.collection.collector.CollectConfig.pipeline_groups`; 2 is faster on 2 cores);
            the report depends on it to rounding, not on ``workers``. 1: all planned at once.

    Raises:
        ValueError: bad arguments, or no episode ran a CBV step.
    """
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an int >= 1, got {workers!r}")
    if backend is not None:
        if not isinstance(backend, BackendConfig):
            raise ValueError(f"backend must be a BackendConfig, got {type(backend).__name__}")
        if workers not in (1, backend.workers):
            raise ValueError(f"workers={workers} and a backend of {backend.workers} workers; give one of them")
        workers = backend.workers
    if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 0:
        raise ValueError(f"horizon must be an int >= 0, got {horizon!r}")
    if not isinstance(options, MetricOptions) or not isinstance(bootstrap, BootstrapConfig):
        raise ValueError("options must be a MetricOptions and bootstrap a BootstrapConfig")
    env = dict(env_overrides or {})
    for reserved in ("scenario", "scenario_config"):
        if reserved in env:
            raise ValueError(f"env_overrides must not name {reserved!r}: give the scenarios")
    if av_policy is not None:
        env["av_policy"] = av_policy
    if episodes is not None:
        if scenarios is not None or seeds is not None:
            raise ValueError("give either episodes or scenarios and seeds, not both")
        episodes = tuple(episodes)
        if not episodes or not all(isinstance(e, Episode) for e in episodes):
            raise ValueError("episodes must be a non-empty sequence of Episode objects")
        if len(set(episodes)) != len(episodes):
            raise ValueError("episodes must not repeat")
    elif scenarios is None or seeds is None:
        raise ValueError("give scenarios and seeds, or episodes")
    else:
        episodes = episodes_for(scenarios, seeds, pairing)
    for e, extra in (episode_overrides or {}).items():
        reserved = sorted({"scenario", "scenario_config", "av_policy"} & set(extra))
        if reserved:
            raise ValueError(f"episode_overrides of {e} must not name {reserved}")
    planner = as_planner(policy)
    if planner is not None:
        env.update(max_cbvs=max_cbvs, reward_style=reward_style)
        ran, releases, executed, steps, transitions = _run_planner(planner, episodes, env, horizon, workers, pool,
                                                                   keep_transitions, episode_overrides,
                                                                   backend=backend,
                                                                   concurrent_scenarios=concurrent_scenarios,
                                                                   pipeline_groups=pipeline_groups)
    elif callable(policy):
        if horizon:
            raise ValueError("horizon > 0 needs a planner policy (a callable has no candidates to forward-simulate)")
        ran, releases, executed, steps, transitions = _run_callable(
            policy, episodes, {"max_cbvs": max_cbvs, "reward_style": reward_style, **env}, workers, episode_overrides,
            backend=backend)
    else:
        raise ValueError(f"policy must be a PlutoPolicy, a PlannerAgent or a callable, got {type(policy).__name__}")
    done = tuple(e for e in episodes if e in ran)
    if not done:
        raise ValueError(f"none of the {len(episodes)} episodes ran a CBV step")
    return report_of([ran[e] for e in done], done, options, bootstrap, policy=name or policy_name(policy),
                     executed_return=executed, cbv_steps=steps, releases=releases,
                     skipped=tuple(e for e in episodes if e not in ran), meta=dict(meta or {}),
                     transitions=transitions)


def route_episodes(routes) -> tuple[tuple[Episode, ...], dict[Episode, dict[str, Any]]]:
    """The episodes of a route set (:class:`rift_env.benchmark.RouteSet` or a sequence of
    :class:`~rift_env.benchmark.BenchmarkRoute`) and each one's env overrides (density, time limit)."""
    episodes = tuple(Episode(r.scenario, r.seed) for r in routes)
    return episodes, {Episode(r.scenario, r.seed): r.env_overrides() for r in routes}


def route_mismatches(report: EvaluationReport, routes, tolerance: float = 1e-6) -> list[str]:
    """The ids of the routes whose episode in ``report`` did not drive the route: the AV's recorded
    route length differs from the route's (a reset rebuilt from a derived seed gives another route)."""
    from rift_env.scenario import build_scenario, default_config

    by_episode = dict(zip(report.episodes, report.records, strict=True))
    bad = []
    for r in routes:
        record = by_episode.get(Episode(r.scenario, r.seed))
        if record is None:
            continue
        expected = r.length(build_scenario(r.scenario, default_config(r.scenario)).graph)
        if not abs(record.av_route_length - expected) <= tolerance * max(expected, 1.0):
            bad.append(r.route_id)
    return bad


def evaluate_routes(policy: Any, routes, *, av_policy: Any = None, env_overrides: Mapping[str, Any] | None = None,
                    meta: Mapping[str, Any] | None = None, **kwargs: Any) -> EvaluationReport:
    """:func:`evaluate` on the routes of a benchmark route set (e.g. :data:`rift_env.benchmark.ROUTES_V1`):
    each route is the episode ``(scenario, seed)`` with its traffic density and time limit.

    Args:
        policy: the CBV policy (as for :func:`evaluate`).
        routes: a :class:`rift_env.benchmark.RouteSet` or a sequence of its routes.
        av_policy: the AV under test (None or :class:`rift_env.avs.RuleBasedAV`: the rule-based reference AV).
        env_overrides: settings of every episode (e.g. ``{"end_on_av_collision": False}``).
        meta: free JSON data; the report's meta also holds ``route_set`` (name, digest when ``routes`` is
            a set, route ids) and ``route_mismatches`` (:func:`route_mismatches`, empty when every
            episode drove its route).
        kwargs: further :func:`evaluate` arguments (workers, bootstrap, name, ...).
    """
    episodes, overrides = route_episodes(routes)
    info: dict[str, Any] = {"route_ids": [r.route_id for r in routes]}
    if hasattr(routes, "digest"):
        info.update(name=routes.name, sha256=routes.digest())
    report = evaluate(policy, episodes=episodes, episode_overrides=overrides, av_policy=av_policy,
                      env_overrides=env_overrides, meta={**dict(meta or {}), "route_set": info}, **kwargs)
    bad = route_mismatches(report, routes)
    return dataclasses.replace(report, meta={**dict(report.meta), "route_mismatches": bad})


def evaluation_seeds(count: int, offset: int = EVAL_SEED_OFFSET) -> list[int]:
    """``count`` held-out seeds from ``offset`` (1,000,000) on."""
    if count < 0:
        raise ValueError(f"count must be >= 0, got {count}")
    return list(range(offset, offset + count))
