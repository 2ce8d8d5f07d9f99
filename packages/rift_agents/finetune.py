"""The fine-tuning loop (paper Algorithm 1, SPEC section 12) for every method, with resume.

:func:`finetune` loads a pre-trained planner, evaluates it on held-out seeds, then runs ``rounds`` of
collection (:func:`~rift_agents.collection.collector.collect`) and updates (:func:`~rift_agents.update.update`),
and evaluates the result. Round ``r`` of training seed ``s`` runs the scenarios of
:func:`training_seeds`; evaluation runs seeds ``1_000_000 + i`` (disjoint). With several scenarios
(``collect.scenarios``), seed ``k`` runs ``scenarios[k % len(scenarios)]`` in training and evaluation
alike (:func:`rift_agents.scenarios.scenario_of`).

Files of ``output_dir`` (every one written atomically, :mod:`rift_env.io`; nothing is ever unpickled):

* ``round_N.pt``: the planner after round ``N``; ``<method>.pt``: the result (planner checkpoints with
  a SHA-256 checksum, :meth:`~rift_agents.planner.model.PlutoPolicy.save`);
* ``state.pt``: everything needed to continue after the last finished round (:class:`RunState`:
  planner, value head, optimizer, the minibatch generator's and torch's RNG states, history, the run's
  configuration and its elapsed time), a checksummed tensor file (:mod:`rift_agents.run_state`);
  ``state.prev.pt``: the state of the round before (a copy of the previous ``state.pt``);
* ``evaluation_before.json`` / ``evaluation_after.json``: the evaluations (an
  :class:`~rift_agents.evaluation.reports.EvaluationReport` with bootstrap intervals and the per-episode
  records; :func:`save_evaluation`), and ``evaluation_before.data.pt``: the transitions of the
  evaluation before, which the paired return of the result is computed on;
* ``results.json``: configuration, rounds, evaluations, paired return and minutes;
* ``feasibility.pt`` (FPPO-RS and FREA): the AV feasibility value, fitted once, in the first round, on
  the pre-trained planner's transitions (the round's buffer and an offline dataset of
  ``FeasibilityConfig.steps`` CBV steps on :func:`feasibility_seeds`) and kept for the run
  (:func:`rift_agents.adversarial.save_feasibility`).

**Resume** (``resume=True``) continues after the last finished round and ends exactly where the
uninterrupted run would (weights, losses, paired return; ``minutes`` sums all parts). The stored
configuration must equal the requested one except :data:`RESUMABLE_FIELDS` (``rounds`` may grow: that
extends a run); any other difference raises a ``ValueError`` naming the fields. After every round the
current ``state.pt`` is copied to ``state.prev.pt`` before the new one replaces it, so both files are
always complete and two states bound the disk use. A ``state.pt`` that is damaged or missing falls
back, with a warning, to ``state.prev.pt`` (the round after it then runs again, with the same result:
seeds and RNG states are restored); when neither can be read, resuming raises a ``ValueError`` naming
the files and saying how to restart. Damaged evaluation files raise likewise. A run without ``resume``
starts afresh: it first deletes the run state, evaluations and ``results.json`` of an earlier run in
``output_dir``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import shutil
import time
import warnings
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Literal, cast

import torch
from tqdm import tqdm

from rift_agents.adversarial import FeasibilityValue, fit_feasibility, load_feasibility, save_feasibility
from rift_agents.collection.backends import BackendConfig, Pool, make_executor
from rift_agents.collection.collector import CollectConfig, collect
from rift_agents.collection.runners import DEFAULT_CONCURRENT_SCENARIOS, FORWARD
from rift_agents.collection.transitions import Transitions, load_transitions, save_transitions
from rift_agents.evaluation.evaluator import evaluate as evaluate_policy
from rift_agents.evaluation.evaluator import evaluation_seeds
from rift_agents.evaluation.paired import EpisodeTotals, paired_comparison
from rift_agents.evaluation.reports import DEFAULT_BOOTSTRAP, BootstrapConfig, EvaluationReport
from rift_agents.methods import MethodConfig, get_method
from rift_agents.planner.model import DEFAULT_PRETRAINED, PlutoPolicy, bundled_checkpoint
from rift_agents.planner.value import ValueHead
from rift_agents.run_state import CorruptFileError, RunState, canonical_json, load_run_state, save_run_state
from rift_agents.update import TrainConfig, trainable_parameters, update
from rift_env.config import EVALUATION_MAX_CBVS, REWARD_STYLES
from rift_env.io import atomic_path, atomic_write_json
from rift_env.metrics import PAPER, EpisodeRecord, MetricOptions
from rift_env.validation import check_choice, check_int

FEASIBILITY_SEED_OFFSET = 2_000_000
SEEDS_PER_ROUND = 1000
STATE_FILE = "state.pt"
PREVIOUS_STATE_FILE = "state.prev.pt"
BEFORE_FILE = "evaluation_before.json"
AFTER_FILE = "evaluation_after.json"
FEASIBILITY_FILE = "feasibility.pt"
EVALUATION_FORMAT = "rift-evaluation/2"
ABSENT_FIELDS = {"pretrained": "intersection", "collect.concurrent_scenarios": None}
"""What a field that a stored run configuration lacks meant when that run started, where it differs from
the field's default today: runs before ``pretrained`` existed started from the Intersection planner, and
runs before ``collect.concurrent_scenarios`` ran one scenario per worker."""
RESUMABLE_FIELDS = frozenset({"rounds", "resume", "progress", "workers", "backend", "ray_address", "logdir",
                              "output_dir"})
"""Configuration fields that may differ between the parts of a resumed run (``rounds``: extend it)."""


def training_seeds(seed: int, round_index: int) -> list[int]:
    """Scenario seeds of one round: ``seed * 100000 + round * 1000 + i`` (below the eval seeds)."""
    if not 0 <= seed < 10 or not 0 <= round_index < 100:
        raise ValueError(f"training seeds need 0 <= seed < 10 and round < 100, got {seed}, {round_index}")
    start = seed * 100_000 + round_index * SEEDS_PER_ROUND
    return list(range(start, start + SEEDS_PER_ROUND))


def feasibility_seeds(seed: int) -> list[int]:
    """Scenario seeds of the AV feasibility value's offline dataset: ``2_000_000 + seed * 100000 + i``
    (disjoint from the training and the evaluation seeds)."""
    if not 0 <= seed < 10:
        raise ValueError(f"feasibility seeds need 0 <= seed < 10, got {seed}")
    start = FEASIBILITY_SEED_OFFSET + seed * 100_000
    return list(range(start, start + 100_000))


@dataclass(frozen=True)
class Evaluation:
    """A planner evaluated on held-out seeds: the :class:`~rift_agents.evaluation.reports.EvaluationReport`
    (metrics with bootstrap intervals over the episodes, per scenario, the per-episode records and
    the mean forward-simulation return of the executed candidates) and, where kept, the transitions."""

    report: EvaluationReport
    data: Transitions | None = field(repr=False, default=None)
    """The evaluation's transitions (saved only where asked: :func:`save_evaluation`)."""

    @property
    def mean_executed_return(self) -> float:
        """Mean forward-simulation return of the executed candidates over the CBV steps (NaN without
        returns)."""
        return self.report.executed_return

    @property
    def cbv_steps(self) -> int:
        """CBV steps planned in the evaluation."""
        return self.report.cbv_steps

    @property
    def metrics(self) -> dict[str, float]:
        """Key -> mean over all episodes."""
        return self.report.means

    @property
    def metrics_by_scenario(self) -> dict[str, dict[str, float]]:
        """The metrics (means) of each scenario's episodes, when the evaluation ran several scenarios."""
        return self.report.scenario_means() if len(self.report.per_scenario) > 1 else {}

    @property
    def records(self) -> list[EpisodeRecord]:
        """The per-episode records of the report."""
        return list(self.report.records)

    def to_dict(self) -> dict:
        """The results.json entry: ``metrics`` (means), ``metrics_ci`` (key -> [low, high]), the
        executed return, the whole report without its records under ``report``, and, where the
        report has its records, their :class:`~rift_agents.evaluation.paired.EpisodeTotals` under
        ``episode_totals`` (about 0.4 kB per episode: the ratio metrics and paired differences of
        two runs on the same episodes can then be recomputed from the two results files alone)."""
        out = {"mean_executed_return": self.mean_executed_return, "cbv_steps": self.cbv_steps,
               "metrics": self.metrics,
               "metrics_ci": {k: [e.ci_low, e.ci_high] for k, e in self.report.metrics.items()}}
        if self.metrics_by_scenario:
            out["metrics_by_scenario"] = self.metrics_by_scenario
        out["report"] = self.report.to_dict(records=False)
        if self.report.records:
            out["episode_totals"] = EpisodeTotals.of(self.report).to_dict()
        return out


def data_path(path: str | Path) -> Path:
    """Where :func:`save_evaluation` puts the transitions of the evaluation file ``path``
    (``eval.json`` -> ``eval.data.pt``)."""
    return Path(path).with_suffix(".data.pt")


def save_evaluation(path: str | Path, evaluation: Evaluation, with_data: bool = True,
                    meta: dict[str, Any] | None = None) -> None:
    """Write an evaluation as strict JSON (its report with the per-episode records, and ``meta``), and,
    with ``with_data`` and transitions, the transitions as a checksummed tensor file at
    :func:`data_path` (written first, so that a JSON file always finds the data it names)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    stored = with_data and evaluation.data is not None
    if stored:
        assert evaluation.data is not None  # stored
        save_transitions(data_path(path), evaluation.data)
    atomic_write_json(path, {"format": EVALUATION_FORMAT, "report": evaluation.report.to_dict(records=True),
                             "data": data_path(path).name if stored else None, "meta": meta or {}},
                      indent=1, allow_nan=False)


def read_evaluation(path: str | Path) -> tuple[Evaluation, dict[str, Any]]:
    """An evaluation written by :func:`save_evaluation` (with its transitions, when stored) and its meta.

    Raises:
        FileNotFoundError: no such file.
        CorruptFileError: (a ``ValueError``) the file or its data file is damaged, not an evaluation
            file of this version, or the data file is missing.
    """
    path = Path(path)
    try:
        stored = json.loads(path.read_bytes().decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as err:
        raise CorruptFileError(f"{path} is not an evaluation file (not JSON: {type(err).__name__}); "
                               "delete it to evaluate again") from None
    if not isinstance(stored, dict) or stored.get("format") != EVALUATION_FORMAT:
        raise CorruptFileError(f"{path} is not an evaluation file of format {EVALUATION_FORMAT!r}; "
                               "delete it to evaluate again")
    try:
        evaluation = Evaluation(report=EvaluationReport.from_dict(stored["report"]))
        name, meta = stored["data"], dict(stored["meta"])
    except (KeyError, TypeError, ValueError, AttributeError) as err:
        raise CorruptFileError(f"{path} is not a complete evaluation file ({type(err).__name__}: {err}); "
                               "delete it to evaluate again") from None
    if name is None:
        return evaluation, meta
    if not isinstance(name, str) or Path(name).name != name:
        raise CorruptFileError(f"{path} names an invalid data file {name!r}; delete it to evaluate again")
    try:
        data = load_transitions(path.parent / name)
    except FileNotFoundError:
        raise CorruptFileError(f"{path} names the data file {name}, which is missing; delete {path.name} "
                               "to evaluate again") from None
    if len(data) != evaluation.cbv_steps:
        raise CorruptFileError(f"{path.parent / name} holds {len(data)} steps, {path.name} says "
                               f"{evaluation.cbv_steps}; delete both to evaluate again")
    return replace(evaluation, data=data), meta


def load_evaluation(path: str | Path) -> Evaluation:
    """The evaluation of :func:`read_evaluation` without its meta data."""
    return read_evaluation(path)[0]


def evaluate(policy: PlutoPolicy, episodes: int, style: str = "normal", workers: int = 1, max_cbvs: int = EVALUATION_MAX_CBVS,
             env_overrides: dict | None = None, horizon: int = FORWARD.horizon, pool: Pool | None = None,
             scenarios: tuple[str, ...] = ("intersection",), bootstrap: BootstrapConfig = DEFAULT_BOOTSTRAP,
             options: MetricOptions = PAPER, backend: BackendConfig | None = None,
             concurrent_scenarios: int | None = DEFAULT_CONCURRENT_SCENARIOS, pipeline_groups: int = 1) -> Evaluation:
    """The planner drives the CBVs of the evaluation seeds (greedy, whole scenarios), through
    :func:`rift_agents.evaluation.evaluator.evaluate` (inference mode, fixed parameter state, bootstrap intervals).

    Args:
        policy: the planner (greedy).
        episodes: evaluation seeds ``1_000_000 + i``, ``i < episodes``.
        style: driving style of the reward model behind the forward-simulation returns.
        workers: env worker processes (1: all in this process); the results do not depend on it.
        max_cbvs: CBVs at a time.
        env_overrides: further env settings (e.g. ``av_policy`` to evaluate another AV).
        horizon: forward-simulation steps (0: metrics only, no returns).
        pool: env workers to reuse (see :func:`~rift_agents.collection.collector.collect`).
        scenarios: the scenarios of the seeds (cycled: seed ``1_000_000 + i`` runs
            ``scenarios[i % len(scenarios)]``); with more than one, the metrics are also given per
            scenario (:attr:`Evaluation.metrics_by_scenario`).
        bootstrap: interval settings.
        options: metric conventions.
        backend: where the env workers run (None: the local pool of ``workers``); the same results.
        concurrent_scenarios: scenarios run at once (:func:`rift_agents.evaluation.evaluator.evaluate`; None: the
            evaluations recorded before it existed, bit for bit).
        pipeline_groups: groups of the concurrent scenarios that take turns (the same function's argument).
    """
    report = evaluate_policy(policy, tuple(scenarios), evaluation_seeds(episodes), workers=workers,
                             max_cbvs=max_cbvs, reward_style=style, env_overrides=env_overrides, pairing="cycle",
                             horizon=horizon, pool=pool, keep_transitions=True, bootstrap=bootstrap, options=options,
                             backend=backend, concurrent_scenarios=concurrent_scenarios,
                             pipeline_groups=pipeline_groups)
    data = report.transitions
    return Evaluation(report=dataclasses.replace(report, transitions=None), data=data)


@torch.no_grad()
def paired_return(policy: PlutoPolicy, data: Transitions) -> dict[str, float]:
    """The fine-tuned scoring head's greedy choice on another planner's evaluation states: the mean
    forward-simulation return of that choice next to the return of the executed one, and the
    fraction of states where the choice differs (a paired, closed-loop-noise-free comparison)."""
    choice = policy.score(data.hidden, data.candidate_mask).argmax(dim=1)
    chosen = data.returns.gather(1, choice[:, None]).squeeze(1)
    return {"before": float(data.executed_returns.mean()), "after": float(chosen.mean()),
            "changed": float((choice != data.executed).float().mean())}


@dataclass(frozen=True)
class FinetuneConfig:
    """A fine-tuning run."""

    method: str = "rift"
    """a name of :data:`rift_agents.methods.METHODS`"""
    style: str | None = None
    """driving style of the reward model; None: the method's (normal, or aggressive for rift-aggressive)"""
    rounds: int = 3
    """rounds of collection + updates"""
    steps_per_round: int = 4096
    """CBV steps collected per round (the buffer)"""
    eval_episodes: int = 10
    """held-out evaluation scenarios before and after (0: no evaluation)"""
    seed: int = 0
    """training seed (0-9): scenario seeds, torch seed, minibatch order"""
    workers: int = 1
    """env workers of the collection and evaluation (local backend: worker processes, 1: in this process;
    Ray: actors)"""
    backend: Literal["local", "ray"] = "local"
    """where the env workers run: "local" (this machine's processes) or "ray" (a Ray cluster, the optional
    extra; :mod:`rift_agents.collection.backends`, docs/ray.md); the results are the same"""
    ray_address: str | None = None
    """Ray backend: the cluster to join ("auto": the one ``ray start`` runs here); None: a Ray instance
    started on this machine for the run"""
    traffic_backend: Literal["python", "compiled"] = "python"
    """how the env steps its rule-based traffic in collection and evaluation (:attr:`rift_env.config.TrafficConfig.traffic_backend`):
    "python" (highway-env's vehicle objects, the default, in which the bundled results were recorded) or
    "compiled" (the array core: the same episodes to floating-point rounding, about 1.4x the collection
    speed; docs/performance.md)"""
    train: TrainConfig = TrainConfig()
    collect: CollectConfig = CollectConfig()
    pretrained: str = DEFAULT_PRETRAINED
    """the bundled planner to start from (:meth:`PlutoPolicy.from_pretrained`: "scenarios", the
    five-scenario planner, or "intersection"), when ``checkpoint`` is None"""
    checkpoint: str | None = None
    """a planner checkpoint file to start from instead of the bundled ``pretrained``"""
    output_dir: str = "outputs/finetune_rift"
    logdir: str | None = "runs/finetune_rift"
    """TensorBoard folder (None: no logs)"""
    resume: bool = False
    """continue after the last finished round in ``output_dir``"""
    progress: bool = True
    """tqdm progress bars"""

    def __post_init__(self) -> None:
        get_method(self.method)  # a ValueError that lists the methods
        if self.style is not None:
            check_choice("style", self.style, REWARD_STYLES)
        check_int("rounds", self.rounds, 0, 99)  # training_seeds: round < 100
        check_int("steps_per_round", self.steps_per_round, 1)
        check_int("eval_episodes", self.eval_episodes, 0)
        check_int("seed", self.seed, 0, 9)  # training_seeds: seed < 10
        check_int("workers", self.workers, 1)
        check_choice("backend", self.backend, ("local", "ray"))
        if self.traffic_backend not in ("python", "compiled"):
            raise ValueError(f"traffic_backend must be 'python' or 'compiled', got {self.traffic_backend!r}")
        if self.checkpoint is None:
            bundled_checkpoint(self.pretrained)  # a FileNotFoundError that lists the bundled names
        if "traffic_backend" in self.collect.env_overrides:
            raise ValueError("give the traffic backend as FinetuneConfig.traffic_backend, not in collect.env_overrides")

    @property
    def env_overrides(self) -> dict[str, Any]:
        """The env settings of the run's collections and evaluations beyond ``collect``'s."""
        return {"traffic_backend": self.traffic_backend}

    def collect_config(self) -> CollectConfig:
        """``collect`` with :attr:`env_overrides` added."""
        return replace(self.collect, env_overrides={**self.collect.env_overrides, **self.env_overrides})

    def backend_config(self) -> BackendConfig:
        """The :class:`~rift_agents.collection.backends.BackendConfig` of ``backend``, ``workers`` and ``ray_address``."""
        return BackendConfig(kind=self.backend, workers=self.workers, address=self.ray_address)

    def method_config(self) -> MethodConfig:
        """The :class:`~rift_agents.methods.MethodConfig` of ``method``, with ``style`` as its reward style
        when given."""
        method = get_method(self.method)
        return method if self.style is None else replace(method, reward_style=self.style)


def _load_planner(cfg: FinetuneConfig) -> PlutoPolicy:
    return PlutoPolicy.from_pretrained(cfg.pretrained) if cfg.checkpoint is None else PlutoPolicy.load(cfg.checkpoint)


def _log_round(writer, record: dict, round_number: int) -> None:
    if writer is None:
        return
    for key, value in record.items():
        if isinstance(value, float) and math.isfinite(value):
            group = "losses" if key in ("loss", "value_loss") else "charts"
            writer.add_scalar(f"{group}/{key}", value, round_number)


def finetune(cfg: FinetuneConfig, before: Evaluation | None = None) -> dict:
    """Run (or continue) a fine-tuning run; returns the results (also written to ``results.json``).

    The loop of Algorithm 1 over the stages of :class:`FinetuneRun` (``examples/finetune_rift.py``
    shows the same loop)::

        run = FinetuneRun(cfg, before, pool)
        for round_index in run.rounds_left:
            data, stats = run.collect(round_index)  # closed loop, all candidates forward-simulated
            log = run.update(round_index, data)  # targets, then the method's objective over the epochs
            run.end_round(round_index, data, stats, log)  # history, checkpoint and run state
        return run.finish()  # the evaluation after, results.json

    Args:
        cfg: the run's settings.
        before: a precomputed evaluation of the starting planner (same episodes and style), to skip it;
            its transitions stay with the caller (only its JSON part is written to ``output_dir``).

    Writes to ``cfg.output_dir`` the files listed in the module docstring.

    Raises:
        ValueError: on resume, when the stored configuration differs from ``cfg`` in a field outside
            :data:`RESUMABLE_FIELDS`, when it holds more rounds than ``cfg.rounds``, or when the run
            state or an evaluation file is damaged beyond the fallback to ``state.prev.pt``.
    """
    with run_pool(cfg) as pool:
        run = FinetuneRun(cfg, before, pool)
        for round_index in run.rounds_left:
            data, stats = run.collect(round_index)
            log = run.update(round_index, data)
            run.end_round(round_index, data, stats, log)
        return run.finish()


@contextlib.contextmanager
def run_pool(cfg: FinetuneConfig) -> Iterator[Pool | None]:
    """The env workers of a run: on a remote backend (Ray) they start once and serve every collection
    and evaluation of the run (yields their pool, closed on exit); locally each collection and
    evaluation starts its own (yields None)."""
    backend = cfg.backend_config()
    with make_executor(backend) as executor:
        pool = executor.runner_pool(cfg.collect_config().runner_config(False)) if backend.remote else None
        try:
            yield pool
        finally:
            if pool is not None:
                pool.close()


class FinetuneRun:
    """One fine-tuning run, stage by stage: what :func:`finetune` loops over.

    Building it loads the planner (or the run state to resume from), makes the value head, the
    reference scores and the optimizer the method needs, and evaluates the starting planner on the
    held-out seeds (unless ``before`` is given or a resumed run stored it). Then, for each round of
    :attr:`rounds_left`: :meth:`collect`, :meth:`update`, :meth:`end_round`; at last :meth:`finish`.

    Args:
        cfg: the run's settings.
        before: a precomputed evaluation of the starting planner, as for :func:`finetune`.
        pool: the env workers of a remote backend (:func:`run_pool`); None: each stage starts its own.
    """

    def __init__(self, cfg: FinetuneConfig, before: Evaluation | None = None, pool: Pool | None = None) -> None:
        self.cfg, self.pool = cfg, pool
        self.method = method = cfg.method_config()
        torch.manual_seed(cfg.seed)
        self.out = out = Path(cfg.output_dir)
        out.mkdir(parents=True, exist_ok=True)
        self._start_time = time.monotonic()
        self.config = config = _config_dict(cfg)
        state, self._rotate = None, True
        if cfg.resume:
            state, self._rotate = _resume_state(out)
            if state is not None:
                check_resumable(state.config, config, out / STATE_FILE)
                if state.rounds > cfg.rounds:
                    raise ValueError(f"cannot resume {out / STATE_FILE}: it holds {state.rounds} finished rounds, "
                                     f"more than the {cfg.rounds} requested")
        self._elapsed_before = 0.0 if state is None else state.elapsed_s
        self.policy = policy = _load_planner(cfg)
        if not cfg.resume:  # a fresh run: no file of an earlier run in this folder may be taken for its own
            for name in (STATE_FILE, PREVIOUS_STATE_FILE, BEFORE_FILE, data_path(BEFORE_FILE).name, AFTER_FILE,
                         "results.json", FEASIBILITY_FILE):
                (out / name).unlink(missing_ok=True)
        self.reference = _load_planner(cfg).scorer.eval().requires_grad_(False) if method.uses_reference else None
        self.value_head = ValueHead(policy.config.dim, method.value_hidden) if method.uses_value_head else None
        self.optimizer = torch.optim.AdamW(trainable_parameters(policy, method, self.value_head), lr=cfg.train.lr,
                                           weight_decay=cfg.train.weight_decay)
        self.generator = torch.Generator().manual_seed(cfg.seed)
        self.collect_cfg = replace(
            cfg.collect_config(), reward_style=method.reward_style,
            teacher_speed=cfg.collect.teacher_speed if method.teacher_speed is None else method.teacher_speed,
            exploration=method.exploration, exploration_seed=cfg.seed,
            record_av_context=method.adversarial is not None, record_teacher=method.uses_teacher)
        self.history: list[dict] = []
        if state is not None:
            policy.load_state_dict(state.policy)
            if self.value_head is not None:
                self.value_head.load_state_dict(cast("dict[str, torch.Tensor]", state.value_head))
            self.optimizer.load_state_dict(state.optimizer)
            self.generator.set_state(state.generator)
            torch.set_rng_state(state.torch_rng)
            self.history = list(state.history)
        self.feasibility = _stored_feasibility(out, len(self.history)) if method.uses_feasibility else None
        self._meta = {"run_config": config}
        self.evaluations: dict[str, Evaluation] = {}
        if before is not None:  # given in memory, with its transitions (for the paired return)
            self.evaluations["before"] = before
            save_evaluation(out / BEFORE_FILE, before, with_data=False, meta=self._meta)
        elif cfg.eval_episodes > 0:
            stored = _stored_before(out, config) if cfg.resume else None
            if stored is None:
                stored = self._evaluate()
                save_evaluation(out / BEFORE_FILE, stored, meta=self._meta)
            self.evaluations["before"] = stored
            print(f"pre-trained: mean executed forward-simulation return {stored.mean_executed_return:.3f}")
        self._writer = None
        if cfg.logdir is not None:
            from torch.utils.tensorboard import SummaryWriter

            self._writer = SummaryWriter(cfg.logdir)

    @property
    def rounds_left(self) -> range:
        """The 0-based indices of the rounds still to run (all of them unless resumed)."""
        return range(len(self.history), self.cfg.rounds)

    def elapsed_s(self) -> float:
        """Wall time of the run so far [s], the parts before a resume included."""
        return self._elapsed_before + time.monotonic() - self._start_time

    def _tag(self, round_index: int) -> str:
        return f"{self.cfg.method} round {round_index + 1}/{self.cfg.rounds}"

    def _evaluate(self) -> Evaluation:
        cfg = self.cfg
        return evaluate(self.policy, cfg.eval_episodes, self.method.reward_style, cfg.workers, pool=self.pool,
                        scenarios=cfg.collect.scenarios, env_overrides=cfg.env_overrides,
                        concurrent_scenarios=cfg.collect.concurrent_scenarios,
                        pipeline_groups=cfg.collect.pipeline_groups)

    def collect(self, round_index: int) -> tuple[Transitions, dict[str, Any]]:
        """Algorithm 1, lines 3 to 8: the current (old) policy drives the CBVs of the round's training
        seeds (:func:`training_seeds`) until ``steps_per_round`` CBV steps are collected, every candidate
        forward-simulated and its group advantage computed
        (:func:`~rift_agents.collection.collector.collect`). FPPO-RS and FREA fit their AV feasibility
        value on the first round's data. Returns the transitions and the collection's statistics."""
        cfg, method = self.cfg, self.method
        with tqdm(total=cfg.steps_per_round, desc=f"{self._tag(round_index)} collect", disable=not cfg.progress) as bar:
            data, stats = collect(self.policy, cfg.steps_per_round, training_seeds(cfg.seed, round_index),
                                  self.collect_cfg, progress=bar, workers=cfg.workers,
                                  store_observations=method.train_generator, pool=self.pool)
        if method.uses_feasibility and self.feasibility is None:  # the first round: the pre-trained planner's data
            self.feasibility, fit_stats = _fit_feasibility(self.policy, data, method, self.collect_cfg, cfg, self.pool)
            save_feasibility(self.out / FEASIBILITY_FILE, self.feasibility, fit_stats)
            stats = {**stats, **{f"fit_{k}": v for k, v in fit_stats.items()}}
        return data, stats

    def update(self, round_index: int, data: Transitions) -> dict[str, float]:
        """Algorithm 1, lines 9 to 12: the method's targets from the round's transitions, then
        ``train.epochs`` passes of its objective over shuffled minibatches
        (:func:`~rift_agents.update.update`). Returns the round's losses and statistics."""
        cfg = self.cfg
        steps_per_epoch = math.ceil(cfg.steps_per_round / cfg.train.batch_size)
        with tqdm(total=cfg.train.epochs * steps_per_epoch, desc=f"{self._tag(round_index)} update",
                  disable=not cfg.progress) as bar:
            return update(self.policy, data, self.optimizer, cfg.train, self.method, round_index, self.generator,
                          self.value_head, self.reference, progress=bar, feasibility=self.feasibility)

    def end_round(self, round_index: int, data: Transitions, stats: dict[str, Any], log: dict[str, float]) -> dict:
        """Record a finished round: its line of the history (also to TensorBoard and the console), the
        planner's ``round_N.pt`` and the run state to resume from. Returns the history line."""
        valid = data.candidate_mask
        record = {"round": round_index + 1, **stats, **log,
                  "mean_return": float(data.returns[valid].mean()),
                  "mean_advantage_abs": float(data.advantages[valid].abs().mean()),
                  "collision_rate": float(data.collision.float().mean()),
                  "offroad_rate": float(data.offroad.float().mean())}
        self.history.append(record)
        _log_round(self._writer, record, round_index + 1)
        print(f"round {round_index + 1}: " + ", ".join(f"{k} {v:.4g}" for k, v in record.items() if isinstance(v, float)))
        self.policy.save(self.out / f"round_{round_index + 1}.pt", extra={"round": round_index + 1,
                                                                          "method": self.cfg.method})
        state = RunState(policy=self.policy.state_dict(),
                         value_head=None if self.value_head is None else self.value_head.state_dict(),
                         optimizer=self.optimizer.state_dict(), generator=self.generator.get_state(),
                         torch_rng=torch.get_rng_state(), history=self.history, config=self.config,
                         elapsed_s=self.elapsed_s())
        _write_state(self.out, state, self._rotate)
        self._rotate = True
        return record

    def finish(self) -> dict:
        """The evaluation after, the paired return and comparison, the final checkpoint
        ``<method>.pt`` and ``results.json``; returns the results."""
        cfg, method, evaluations = self.cfg, self.method, self.evaluations
        if self._writer is not None:
            self._writer.close()
        if cfg.eval_episodes > 0:
            evaluations["after"] = self._evaluate()
            save_evaluation(self.out / AFTER_FILE, evaluations["after"], with_data=False, meta=self._meta)
        paired = None
        if "before" in evaluations and evaluations["before"].data is not None and not method.train_generator:
            paired = paired_return(self.policy, evaluations["before"].data)
        self.policy.save(self.out / f"{cfg.method}.pt", extra={"config": self.config})
        results: dict[str, Any] = {"config": self.config, "method_config": method.to_dict(), "rounds": self.history,
                                   **{k: v.to_dict() for k, v in evaluations.items()}, "minutes": self.elapsed_s() / 60}
        if paired is not None and "after" in results:
            results["after"]["paired_return"] = paired
        if _comparable(evaluations):  # after - before on the same held-out scenarios ("a": after, "b": before)
            results["comparison"] = paired_comparison(evaluations["after"].report, evaluations["before"].report)
        atomic_write_json(self.out / "results.json", results, indent=2, default=float)
        return results


def _comparable(evaluations: dict[str, Evaluation]) -> bool:
    """Whether the evaluations before and after ran the same episodes under the same metric options,
    with their records (a paired comparison needs all three)."""
    if "before" not in evaluations or "after" not in evaluations:
        return False
    a, b = evaluations["after"].report, evaluations["before"].report
    return bool(a.records and b.records) and set(a.episodes) == set(b.episodes) and a.options == b.options


def _config_dict(cfg: FinetuneConfig) -> dict:
    """The configuration as JSON values (``collect.env_overrides`` left out: it may hold objects)."""
    d = asdict(cfg)
    d["collect"].pop("env_overrides", None)
    return json.loads(canonical_json(d))


def _flatten(d: dict, prefix: str = "") -> dict[str, Any]:
    """Nested dicts as ``{"train.lr": ...}``."""
    flat: dict[str, Any] = {}
    for key, value in d.items():
        if isinstance(value, dict):
            flat.update(_flatten(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def config_differences(stored: dict, requested: dict) -> list[str]:
    """``"field: stored X, requested Y"`` for every field (dotted for nested ones) that differs between
    two configuration dicts, leaving out :data:`RESUMABLE_FIELDS`.

    A field that the stored configuration lacks (a run started before the field existed) counts as the
    behaviour of that time: its default, or its :data:`ABSENT_FIELDS` value where the default changed."""
    a, b = _flatten(stored), _flatten(requested)
    defaults = {**_flatten(_config_dict(FinetuneConfig())), **ABSENT_FIELDS}
    absent = "<absent>"
    ignored = set(RESUMABLE_FIELDS)
    if a.get("checkpoint") is not None and a.get("checkpoint") == b.get("checkpoint"):
        ignored.add("pretrained")  # both start from the same file
    return [f"{key}: stored {a.get(key, absent)!r}, requested {b.get(key, absent)!r}"
            for key in sorted(set(a) | set(b))
            if key.split(".")[0] not in ignored
            and a.get(key, defaults.get(key, absent)) != b.get(key, absent)]


def check_resumable(stored: Any, requested: dict, source: Path) -> None:
    """Raise a ``ValueError`` naming every field of ``requested`` that differs from the configuration
    stored in ``source`` (other than :data:`RESUMABLE_FIELDS`)."""
    if not isinstance(stored, dict):
        raise CorruptFileError(f"cannot resume from {source}: it holds no run configuration")
    differences = config_differences(stored, requested)
    if differences:
        raise ValueError(f"cannot resume from {source}: it belongs to a run with another configuration ("
                         + "; ".join(differences) + "). Resume with the stored values, or use another "
                         "output_dir (resume=False starts that folder afresh).")


def _resume_state(out: Path) -> tuple[RunState | None, bool]:
    """The run state to continue from (None: nothing to resume) and whether the next state written may
    first copy the current ``state.pt`` to ``state.prev.pt`` (False after a fallback: that file is damaged).

    A missing or damaged ``state.pt`` falls back to ``state.prev.pt`` with a warning.

    Raises:
        CorruptFileError: neither state file can be read (the message says how to restart).
    """
    current, previous = out / STATE_FILE, out / PREVIOUS_STATE_FILE
    problem = None
    if current.exists():
        try:
            return load_run_state(current), True
        except CorruptFileError as err:
            problem = str(err)
    if previous.exists():
        try:
            state = load_run_state(previous)
        except CorruptFileError as err:
            problem = f"{problem or f'{current} is missing'}; {err}"
        else:
            warnings.warn(f"{problem or f'{current} is missing'}; resuming from {previous} (after round "
                          f"{state.rounds}): round {state.rounds + 1} runs again", stacklevel=3)
            return state, False
    if problem is None:
        return None, True
    last = _last_intact_round(out)
    hint = "" if last is None else (f", or start a new run in another output_dir from the planner of the last "
                                    f"intact round (checkpoint='{last}'; the optimizer state is not kept)")
    damaged = " and ".join(p.name for p in (current, previous) if p.exists())
    raise CorruptFileError(f"cannot resume in {out}: {problem}. Delete {damaged} (or run without resume) to "
                           f"restart the run from its first round{hint}.")


def _last_intact_round(out: Path) -> Path | None:
    """The ``round_N.pt`` of the highest ``N`` that loads (checksum verified), or None."""
    rounds = sorted((p for p in out.glob("round_*.pt") if p.stem[len("round_"):].isdigit()),
                    key=lambda p: int(p.stem[len("round_"):]), reverse=True)
    for path in rounds:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                PlutoPolicy.load(path)
        except ValueError:
            continue
        return path
    return None


def _write_state(out: Path, state: RunState, rotate: bool) -> None:
    """Write ``state.pt`` atomically; with ``rotate``, the current one is first copied (atomically) to
    ``state.prev.pt``, so that at every moment both files are complete."""
    current = out / STATE_FILE
    if rotate and current.exists():
        with atomic_path(out / PREVIOUS_STATE_FILE) as temporary:
            shutil.copyfile(current, temporary)
    save_run_state(current, state)


def _fit_feasibility(policy: PlutoPolicy, data: Transitions, method: MethodConfig, collect_cfg: CollectConfig,
                     cfg: FinetuneConfig, pool: Pool | None) -> tuple[FeasibilityValue, dict[str, float]]:
    """The AV feasibility value fitted on the first round's buffer and ``FeasibilityConfig.steps`` more CBV
    steps the (still pre-trained) planner drives on :func:`feasibility_seeds`."""
    assert method.adversarial is not None  # a method with a feasibility value
    config = method.adversarial.feasibility
    parts = [data]
    if config.steps > 0:
        with tqdm(total=config.steps, desc=f"{cfg.method} feasibility data", disable=not cfg.progress) as bar:
            parts.append(collect(policy, config.steps, feasibility_seeds(cfg.seed), collect_cfg, progress=bar,
                                 workers=cfg.workers, pool=pool)[0])
    model, stats = fit_feasibility(*(torch.cat([getattr(p, name) for p in parts])  # type: ignore[call-arg, arg-type]
                                     for name in ("av_features", "av_next_features", "av_gap", "done")),
                                   config, torch.Generator().manual_seed(cfg.seed))
    return model, {**stats, "feasibility_rows": float(sum(len(p) for p in parts))}


def _stored_feasibility(out: Path, finished_rounds: int) -> FeasibilityValue | None:
    """The feasibility value of a run that has finished rounds (None before its first round fits it).

    Raises:
        CorruptFileError: it is missing or damaged (the message says how to restart).
    """
    if finished_rounds == 0:
        return None
    try:
        return load_feasibility(out / FEASIBILITY_FILE)[0]
    except (FileNotFoundError, CorruptFileError) as err:
        raise CorruptFileError(f"cannot resume in {out}: the AV feasibility value of its first round cannot be read "
                               f"({err}). Run without resume to restart the run from its first round.") from None


def _stored_before(out: Path, config: dict) -> Evaluation | None:
    """The evaluation before of an earlier part of this run, when it has its transitions.

    Raises:
        ValueError: the file belongs to a run with another configuration, or is damaged.
    """
    path = out / BEFORE_FILE
    if not path.exists():
        return None
    evaluation, meta = read_evaluation(path)
    check_resumable(meta.get("run_config"), config, path)
    return evaluation if evaluation.data is not None else None


def load_evaluations(output_dir: str | Path) -> dict[str, Evaluation]:
    """The ``before`` / ``after`` evaluations a run wrote (with their per-episode records, and the
    transitions of ``before`` where they were stored)."""
    out = Path(output_dir)
    return {key: load_evaluation(out / name) for key, name in (("before", BEFORE_FILE), ("after", AFTER_FILE))
            if (out / name).exists()}
