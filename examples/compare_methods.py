"""Fine-tune the planner with every method and ablation on three training seeds; write docs/results.md.

Usage::

    python examples/compare_methods.py                 # every method x 3 seeds (hours on 2 cores)
    python examples/compare_methods.py --report-only   # rewrite the report from the recorded runs
    python examples/compare_methods.py --quick         # a tiny smoke run

Every run is :func:`rift_agents.finetune.finetune` with its own output folder
(``outputs/compare/<method>/seed<k>``); finished runs are skipped, so an interrupted comparison
continues where it stopped. All methods are evaluated on the same held-out seeds (1000000, ...). Each
finished run's small result file is recorded in ``--record-dir`` (to commit), and the report
(:mod:`rift_agents.evaluation.comparison_report`: the tables with 95 % intervals, the differences to the
pre-trained planner, a verdict per claim of the paper) is written from that folder alone, as
``python examples/write_results.py`` does. The AV-testing table (Table 2) comes from
``examples/evaluate_av.py`` over the route benchmark (docs/av_testing.md).
"""

from __future__ import annotations

import importlib.util
import json
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

import torch
import tyro

from rift_agents import PlutoPolicy
from rift_agents.collection import CollectConfig
from rift_agents.evaluation import EpisodeTotals
from rift_agents.evaluation import evaluate as evaluate_policy
from rift_agents.evaluation.comparison_report import write_results
from rift_agents.finetune import (
    Evaluation,
    FinetuneConfig,
    evaluate,
    evaluation_seeds,
    finetune,
    load_evaluation,
    save_evaluation,
)
from rift_agents.methods import ABLATIONS, ADVERSARIAL, BASELINES, VARIANTS
from rift_agents.scenarios import parse_scenarios
from rift_agents.update import TrainConfig
from rift_env.config import EVALUATION_MAX_CBVS
from rift_env.io import atomic_write_json


@dataclass(frozen=True)
class Args:
    pretrained: str = "intersection"
    """the bundled planner that every method fine-tunes and the planner AV of Table 2 (this protocol
    evaluates on the Intersection; its recorded runs started from the Intersection planner)"""
    seeds: tuple[int, ...] = (0, 1, 2)
    """training seeds of every method"""
    rounds: int = 3
    """fine-tuning rounds per run"""
    steps_per_round: int = 1024
    """CBV steps per round"""
    epochs: int = 16
    """update epochs per round"""
    eval_episodes: int = 10
    """held-out evaluation scenarios (rule-based AV)"""
    sb3_timesteps: int = 20_000
    """Stable-Baselines3 PPO training steps per seed (0: no SB3 row)"""
    scenarios: str = "intersection"
    """scenarios of training and evaluation: a name, a comma-separated list, or "mixed" (all five); the
    evaluation seeds cycle through them"""
    traffic_backend: Literal["python", "compiled"] = "python"
    """how the envs step the rule-based traffic (compiled: the same episodes to rounding, faster)"""
    concurrent_scenarios: int | None = None
    """scenarios run at once in collection and evaluation (None: one per worker, as the recorded runs)"""
    record_dir: str | None = None
    """where each finished run's results.json (with its episode totals) is copied, as
    ``<record_dir>/<method>/seed<k>.json`` (and the pre-trained planner's evaluation as
    ``<record_dir>/pluto/eval_<style>.json``): small files to commit, so that a later session rebuilds the
    report without rerunning; the report is written from this folder (None: ``<output_dir>/record``)"""
    workers: int = 2
    """env worker processes"""
    threads: int = 2
    """torch CPU threads"""
    output_dir: str = "outputs/compare"
    """one folder per run"""
    results: str = "docs/results.md"
    """the report"""
    methods: tuple[str, ...] | None = None
    """the methods to run, in this order (None: every method and ablation); the report takes whatever
    runs have finished"""
    report_only: bool = False
    """only rewrite the report from finished runs"""
    quick: bool = False
    """a tiny run of two methods (smoke test)"""


def methods_of(args: Args) -> list[str]:
    if args.quick:
        return ["rift", "ppo"]
    every = list(dict.fromkeys(BASELINES + ABLATIONS + VARIANTS + ADVERSARIAL))
    if args.methods is None:
        return every
    unknown = [m for m in args.methods if m not in every]
    if unknown:
        raise ValueError(f"unknown method(s) {unknown}; known: {every}")
    return list(dict.fromkeys(args.methods))


def record_dir(args: Args) -> Path:
    """The folder of the recorded result files (and the report's source)."""
    return Path(args.output_dir) / "record" if args.record_dir is None else Path(args.record_dir)


def _save_eval(path: Path, ev: Evaluation, with_data: bool = False) -> None:
    """Write an evaluation as JSON; ``with_data`` also keeps its transitions (``<name>.data.pt``, for the
    paired return)."""
    save_evaluation(path, ev, with_data=with_data)


def _load_eval(path: Path) -> Evaluation | None:
    """The evaluation at ``path`` (with its transitions where they were kept); None while missing."""
    return load_evaluation(path) if path.exists() else None


def run_sb3(args: Args, seed: int, out: Path) -> Evaluation:
    """Stable-Baselines3 PPO on the Gymnasium view of the Intersection (continuous actions, pure RL),
    evaluated on the comparison's held-out scenarios like every method."""
    from stable_baselines3 import PPO

    spec = importlib.util.spec_from_file_location("rift_example_sb3_ppo", Path(__file__).with_name("sb3_ppo.py"))
    sb3 = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = sb3  # dataclasses resolve the module of Args through sys.modules
    spec.loader.exec_module(sb3)
    sb3.main(sb3.Args(total_timesteps=args.sb3_timesteps, seed=seed + 1, eval_episodes=0, output_dir=str(out),
                      verbose=0))
    model = PPO.load(out / "ppo_rift_intersection.zip", device="cpu")

    def act(o):
        return model.predict(o, deterministic=True)[0]

    protocol = _protocol(args)
    report = evaluate_policy(act, protocol["scenarios"], evaluation_seeds(args.eval_episodes), pairing="cycle",
                             max_cbvs=EVALUATION_MAX_CBVS, name="sb3-ppo",
                             env_overrides={**protocol["env_overrides"], "action_type": "continuous",
                                            "observation_layout": "flat"})
    evaluation = Evaluation(report=report)
    _save_eval(out / "eval.json", evaluation)
    return evaluation


def _protocol(args: Args) -> dict:
    """The evaluation settings every run of the comparison shares."""
    return {"scenarios": parse_scenarios(args.scenarios), "env_overrides": {"traffic_backend": args.traffic_backend},
            "concurrent_scenarios": args.concurrent_scenarios}


def code_version() -> dict:
    """The git commit of this checkout and whether its tracked files differ from it (None outside git):
    runs recorded in different sessions compare only when they ran the same code."""
    import subprocess

    root = Path(__file__).resolve().parent.parent
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True)
        status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                                capture_output=True, text=True, check=True)
    except (OSError, subprocess.CalledProcessError):
        return {"commit": None, "dirty": None}
    return {"commit": commit.stdout.strip(), "dirty": bool(status.stdout.strip())}


def _record(args: Args, source: Path, name: str, version: dict) -> None:
    """Copy a finished run's results file into the record folder (atomically) with the code version
    that ran it (``recorded_with``: ``version``, taken when the comparison started), to be committed; the report and episode totals of the evaluation
    before are left out (they are the pre-trained planner's, recorded once in ``pluto/``)."""
    target = record_dir(args) / name
    target.parent.mkdir(parents=True, exist_ok=True)
    results = json.loads(source.read_text())
    for bulky in ("report", "episode_totals"):  # the pre-trained planner's: in pluto/eval_<style>.json
        results.get("before", {}).pop(bulky, None)
    results["recorded_with"] = version
    atomic_write_json(target, results, indent=2)


PLANNER_SUFFIX = ".planner.pt"
"""A recorded run's fine-tuned planner: ``<record_dir>/<method>/seed<k>.planner.pt``."""


def record_planner(checkpoint: Path, target: Path, pretrained: str) -> None:
    """Record a run's fine-tuned planner as its changes to the bundled planner ``pretrained`` it started
    from (:meth:`rift_agents.PlutoPolicy.save` with ``base``: about 20 kB for a scoring head), so that a later
    session can drive CBVs with it (``examples/evaluate_av.py --cbv-checkpoint <target>``, Table 2)."""
    target.parent.mkdir(parents=True, exist_ok=True)
    policy = PlutoPolicy.load(checkpoint)
    policy.save(target, extra=policy.checkpoint_extra, base=pretrained)


def run_all(args: Args) -> None:
    root = Path(args.output_dir)
    version = code_version()  # of the code imported now, whatever the checkout holds when a run ends
    pluto = PlutoPolicy.from_pretrained(args.pretrained)
    protocol = _protocol(args)
    before: dict[str, Evaluation] = {}

    def evaluation_before(style: str) -> Evaluation:
        """The pre-trained planner's evaluation of ``style``, computed when a run first needs it (a run
        already recorded needs none) and kept in ``<output_dir>/pluto`` with its transitions."""
        if style not in before:
            path = root / "pluto" / f"eval_{style}.json"
            ev = _load_eval(path)
            if ev is None:
                ev = evaluate(pluto, args.eval_episodes, style, args.workers, **protocol)
                _save_eval(path, ev, with_data=True)
            recorded = record_dir(args) / "pluto" / f"eval_{style}.json"
            if not recorded.exists():
                recorded.parent.mkdir(parents=True, exist_ok=True)
                atomic_write_json(recorded, {**ev.to_dict(), "recorded_with": version}, indent=2,
                                  default=float)  # as in a run's results.json
            before[style] = ev
        return before[style]

    for seed in args.seeds:
        for method in methods_of(args):
            out = root / method / f"seed{seed}"
            recorded = record_dir(args) / method / f"seed{seed}.json"
            if recorded.exists() and not (out / "results.json").exists():
                print(f"{method} seed {seed}: recorded in {recorded}, not run again", flush=True)
                continue
            if not (out / "results.json").exists():
                start = time.time()
                cfg = FinetuneConfig(method=method, rounds=args.rounds, steps_per_round=args.steps_per_round,
                                     eval_episodes=args.eval_episodes, seed=seed, workers=args.workers,
                                     train=TrainConfig(epochs=args.epochs),
                                     collect=CollectConfig(scenarios=protocol["scenarios"],
                                                           concurrent_scenarios=args.concurrent_scenarios),
                                     traffic_backend=args.traffic_backend,
                                     output_dir=str(out), logdir=str(out / "tensorboard"), pretrained=args.pretrained,
                                     resume=True, progress=False)
                results = finetune(cfg, before=evaluation_before(cfg.method_config().reward_style))
                paired = results["after"].get("paired_return", {}).get("after")  # none where the generator trains
                print(f"{method} seed {seed}: executed return {results['before']['mean_executed_return']:.3f} -> "
                      f"{results['after']['mean_executed_return']:.3f}, paired "
                      f"{'n/a' if paired is None else f'{paired:.3f}'} ({(time.time() - start) / 60:.1f} min)", flush=True)
            if (out / "results.json").exists() and not recorded.exists():
                _record(args, out / "results.json", f"{method}/seed{seed}.json", version)
            planner = record_dir(args) / method / f"seed{seed}{PLANNER_SUFFIX}"
            if (out / f"{method}.pt").exists() and not planner.exists():
                record_planner(out / f"{method}.pt", planner, args.pretrained)
        if args.sb3_timesteps > 0 and not (record_dir(args) / "sb3-ppo" / f"seed{seed}.json").exists():
            out = root / "sb3-ppo" / f"seed{seed}"
            evaluation = _load_eval(out / "eval.json") or run_sb3(args, seed, out)
            target = record_dir(args) / "sb3-ppo" / f"seed{seed}.json"
            target.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_json(target, {"method": "sb3-ppo", "seed": seed, "after": {
                "report": evaluation.report.to_dict(records=False),
                "episode_totals": EpisodeTotals.of(evaluation.report).to_dict()},
                "recorded_with": version}, indent=2)
            print(f"sb3-ppo seed {seed} done", flush=True)


def main(args: Args) -> None:
    torch.set_num_threads(args.threads)
    if args.quick:
        args = replace(args, seeds=(0,), rounds=1, steps_per_round=64, epochs=1, eval_episodes=1, sb3_timesteps=256)
    if not args.report_only:
        run_all(args)
    write_results(record_dir(args), args.results)
    print(f"wrote {args.results}")


if __name__ == "__main__":
    main(tyro.cli(Args))
