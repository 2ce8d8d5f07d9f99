"""The fine-tuning loop (paper Algorithm 1, SPEC section 12) for every method, with resume.

:func:`finetune` loads a pre-trained planner, evaluates it on held-out seeds, then runs ``rounds`` of
collection (:func:`~rift_agents.rollout.collect`) and updates (:func:`~rift_agents.trainer.update`),
and evaluates the result. After every round it writes ``round_N.pt`` (the planner) and ``state.pt``
(everything needed to continue: planner, value head, optimizer, minibatch RNG, history), so a run
started again with ``resume=True`` continues after the last finished round and ends exactly where the
uninterrupted run would. Round ``r`` of training seed ``s`` runs the scenarios of
:func:`training_seeds`; evaluation runs seeds ``1_000_000 + i`` (disjoint).
"""

from __future__ import annotations

import json
import math
import pickle
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from rift_agents.methods import MethodConfig, get_method
from rift_agents.planner.model import PlutoPolicy
from rift_agents.rollout import CollectConfig, Transitions, collect
from rift_agents.trainer import TrainConfig, ValueHead, trainable_parameters, update
from rift_agents.workers import RunnerPool
from rift_env.metrics import EpisodeRecord, describe

EVAL_SEED_OFFSET = 1_000_000
SEEDS_PER_ROUND = 1000


def training_seeds(seed: int, round_index: int) -> list[int]:
    """Scenario seeds of one round: ``seed * 100000 + round * 1000 + i`` (below the eval seeds)."""
    if not 0 <= seed < 10 or not 0 <= round_index < 100:
        raise ValueError(f"training seeds need 0 <= seed < 10 and round < 100, got {seed}, {round_index}")
    start = seed * 100_000 + round_index * SEEDS_PER_ROUND
    return list(range(start, start + SEEDS_PER_ROUND))


def evaluation_seeds(episodes: int) -> list[int]:
    return [EVAL_SEED_OFFSET + i for i in range(episodes)]


@dataclass
class Evaluation:
    """A planner evaluated on held-out seeds: the mean forward-simulation return of the executed
    candidates, the metrics suite (mean and std) and the per-episode records."""

    mean_executed_return: float
    cbv_steps: int
    metrics: dict[str, float]
    metrics_std: dict[str, float]
    records: list[EpisodeRecord] = field(repr=False, default_factory=list)
    data: Transitions | None = field(repr=False, default=None)
    """The evaluation's transitions (kept in memory only, not pickled)."""

    def __getstate__(self) -> dict:
        return {**self.__dict__, "data": None}

    def to_dict(self) -> dict:
        return {"mean_executed_return": self.mean_executed_return, "cbv_steps": self.cbv_steps,
                "metrics": self.metrics, "metrics_std": self.metrics_std}


def evaluate(policy: PlutoPolicy, episodes: int, style: str = "normal", workers: int = 1, max_cbvs: int = 2,
             env_overrides: dict | None = None, horizon: int = 40, pool: RunnerPool | None = None) -> Evaluation:
    """The planner drives the CBVs of the evaluation seeds (greedy, whole scenarios).

    Args:
        style: driving style of the reward model behind the forward-simulation returns.
        env_overrides: further env settings (e.g. ``av_policy`` to evaluate another AV).
        horizon: forward-simulation steps (0: metrics only, no returns).
        pool: env workers to reuse (see :func:`~rift_agents.rollout.collect`).
    """
    config = CollectConfig(horizon=horizon, max_cbvs=max_cbvs, reward_style=style, env_overrides=env_overrides or {})
    data, stats = collect(policy, 0, evaluation_seeds(episodes), config, whole_episodes=True, workers=workers,
                          record_metrics=True, pool=pool)
    summary = describe(stats["episode_records"], np.random.default_rng(0))
    ret = stats["mean_executed_return"] if horizon > 0 else float("nan")
    return Evaluation(mean_executed_return=ret, cbv_steps=len(data), metrics=summary.mean, metrics_std=summary.std,
                      records=stats["episode_records"], data=data)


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
    """env worker processes of the collection (1: in this process)"""
    train: TrainConfig = TrainConfig()
    collect: CollectConfig = CollectConfig()
    checkpoint: str | None = None
    """planner to start from (None: the bundled one)"""
    output_dir: str = "outputs/finetune_rift"
    logdir: str | None = "runs/finetune_rift"
    """TensorBoard folder (None: no logs)"""
    resume: bool = False
    """continue after the last finished round in ``output_dir``"""
    progress: bool = True
    """tqdm progress bars"""

    def method_config(self) -> MethodConfig:
        method = get_method(self.method)
        return method if self.style is None else replace(method, reward_style=self.style)


def _load_planner(checkpoint: str | None) -> PlutoPolicy:
    return PlutoPolicy.from_pretrained() if checkpoint is None else PlutoPolicy.load(checkpoint)


def _log_round(writer, record: dict, round_number: int) -> None:
    if writer is None:
        return
    for key, value in record.items():
        if isinstance(value, float) and math.isfinite(value):
            group = "losses" if key in ("loss", "value_loss") else "charts"
            writer.add_scalar(f"{group}/{key}", value, round_number)


def finetune(cfg: FinetuneConfig, before: Evaluation | None = None) -> dict:
    """Run (or continue) a fine-tuning run; returns the results (also written to ``results.json``).

    Args:
        before: a precomputed evaluation of the starting planner (same episodes and style), to skip it.

    Writes to ``cfg.output_dir``: ``round_N.pt``, ``state.pt``, ``<method>.pt`` (the fine-tuned planner),
    ``results.json`` and ``evaluation.pkl`` (the per-episode records before and after).
    """
    pool = None
    if cfg.workers > 1:  # the worker processes start once and serve every collection of the run
        pool = RunnerPool(cfg.collect.runner_config(False), [[] for _ in range(cfg.workers)], processes=True)
    try:
        return _finetune(cfg, before, pool)
    finally:
        if pool is not None:
            pool.close()


def _finetune(cfg: FinetuneConfig, before: Evaluation | None, pool: RunnerPool | None) -> dict:
    method = cfg.method_config()
    torch.manual_seed(cfg.seed)
    out = Path(cfg.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    start_time = time.time()
    policy = _load_planner(cfg.checkpoint)
    reference = _load_planner(cfg.checkpoint).scorer.eval().requires_grad_(False) if method.uses_reference else None
    value_head = ValueHead(policy.config.dim, method.value_hidden) if method.uses_value_head else None
    optimizer = torch.optim.AdamW(trainable_parameters(policy, method, value_head), lr=cfg.train.lr,
                                  weight_decay=cfg.train.weight_decay)
    generator = torch.Generator().manual_seed(cfg.seed)
    collect_cfg = replace(cfg.collect, reward_style=method.reward_style, teacher_speed=method.teacher_speed)
    history: list[dict] = []
    evaluations: dict[str, Evaluation] = {}
    state_path = out / "state.pt"
    if cfg.resume and state_path.exists():
        state = torch.load(state_path, weights_only=False)
        policy.load_state_dict(state["policy"])
        if value_head is not None:
            value_head.load_state_dict(state["value_head"])
        optimizer.load_state_dict(state["optimizer"])
        generator.set_state(state["generator"])
        history = state["history"]
        if (out / "evaluation.pkl").exists():
            evaluations = pickle.loads((out / "evaluation.pkl").read_bytes())
    if before is not None:  # given in memory, with its transitions (for the paired return)
        evaluations["before"] = before
    if "before" not in evaluations and cfg.eval_episodes > 0:
        evaluations["before"] = evaluate(policy, cfg.eval_episodes, method.reward_style, cfg.workers, pool=pool)
        print(f"pre-trained: mean executed forward-simulation return "
              f"{evaluations['before'].mean_executed_return:.3f}")
    (out / "evaluation.pkl").write_bytes(pickle.dumps(evaluations))

    writer = None
    if cfg.logdir is not None:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(cfg.logdir)
    steps_per_epoch = math.ceil(cfg.steps_per_round / cfg.train.batch_size)
    for round_index in range(len(history), cfg.rounds):
        tag = f"{cfg.method} round {round_index + 1}/{cfg.rounds}"
        with tqdm(total=cfg.steps_per_round, desc=f"{tag} collect", disable=not cfg.progress) as bar:
            data, stats = collect(policy, cfg.steps_per_round, training_seeds(cfg.seed, round_index), collect_cfg,
                                  progress=bar, workers=cfg.workers, store_observations=method.train_generator,
                                  pool=pool)
        with tqdm(total=cfg.train.epochs * steps_per_epoch, desc=f"{tag} update", disable=not cfg.progress) as bar:
            log = update(policy, data, optimizer, cfg.train, method, round_index, generator, value_head, reference,
                         progress=bar)
        valid = data.candidate_mask
        record = {"round": round_index + 1, **stats, **log,
                  "mean_return": float(data.returns[valid].mean()),
                  "mean_advantage_abs": float(data.advantages[valid].abs().mean()),
                  "collision_rate": float(data.collision.float().mean()),
                  "offroad_rate": float(data.offroad.float().mean())}
        history.append(record)
        _log_round(writer, record, round_index + 1)
        print(f"round {round_index + 1}: " + ", ".join(f"{k} {v:.4g}" for k, v in record.items() if isinstance(v, float)))
        policy.save(out / f"round_{round_index + 1}.pt", extra={"round": round_index + 1, "method": cfg.method})
        torch.save({"policy": policy.state_dict(), "value_head": None if value_head is None else value_head.state_dict(),
                    "optimizer": optimizer.state_dict(), "generator": generator.get_state(), "history": history,
                    "config": _config_dict(cfg)}, state_path)
    if writer is not None:
        writer.close()

    if cfg.eval_episodes > 0:
        evaluations["after"] = evaluate(policy, cfg.eval_episodes, method.reward_style, cfg.workers, pool=pool)
        (out / "evaluation.pkl").write_bytes(pickle.dumps(evaluations))
    paired = None
    if "before" in evaluations and evaluations["before"].data is not None and not method.train_generator:
        paired = paired_return(policy, evaluations["before"].data)
    policy.save(out / f"{cfg.method}.pt", extra={"config": _config_dict(cfg)})
    results = {"config": _config_dict(cfg), "method_config": method.to_dict(), "rounds": history,
               **{k: v.to_dict() for k, v in evaluations.items()}, "minutes": (time.time() - start_time) / 60}
    if paired is not None and "after" in results:
        results["after"]["paired_return"] = paired
    (out / "results.json").write_text(json.dumps(results, indent=2, default=float))
    return results


def _config_dict(cfg: FinetuneConfig) -> dict:
    d = asdict(cfg)
    d["collect"].pop("env_overrides", None)
    return d


def load_evaluations(output_dir: str | Path) -> dict[str, Evaluation]:
    """The ``before`` / ``after`` evaluations a run wrote (with their per-episode records)."""
    return pickle.loads((Path(output_dir) / "evaluation.pkl").read_bytes())
