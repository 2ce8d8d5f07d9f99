"""Fine-tune the planner with every method and ablation on three training seeds; write docs/results.md.

Usage::

    python examples/compare_methods.py                 # everything (about 80 minutes on 2 cores)
    python examples/compare_methods.py --report-only   # rewrite docs/results.md from finished runs
    python examples/compare_methods.py --quick         # a tiny smoke run

Every run is :func:`rift_agents.finetune.finetune` with its own output folder
(``outputs/compare/<method>/seed<k>``); finished runs are skipped, so an interrupted comparison
continues where it stopped. All methods are evaluated on the same held-out seeds (1000000, ...):

* Table 1: the metrics suite of each CBV method (mean and std over the training seeds), next to the
  pre-trained planner and a pure-RL PPO policy trained with Stable-Baselines3 on continuous actions;
* the RIFT ablations;
* the adversarial CBV baselines (PPO on an adversarial reward, FPPO-RS, FREA; docs/adversarial.md);
* the CBV speed and acceleration distributions (training seed 0);
* Table 2: the AV under each CBV method: DS and BR of the rule-based AV, and DS and dDS of the
  pre-trained planner driving the AV (``av_policy``).
"""

from __future__ import annotations

import functools
import importlib.util
import json
import math
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

import numpy as np
import torch
import tyro

from rift_agents import PlutoPolicy
from rift_agents.agent import PlannerAgent
from rift_agents.evaluation import evaluate as evaluate_policy
from rift_agents.finetune import (
    Evaluation,
    FinetuneConfig,
    evaluate,
    evaluation_seeds,
    finetune,
    load_evaluation,
    load_evaluations,
    save_evaluation,
)
from rift_agents.methods import ABLATIONS, ADVERSARIAL, BASELINES, VARIANTS
from rift_agents.plots import distribution_figure
from rift_agents.rollout import CollectConfig
from rift_agents.scenarios import parse_scenarios
from rift_agents.trainer import TrainConfig
from rift_env.io import atomic_path, atomic_write_json, atomic_write_text

LABELS = {"pluto": "Pluto (pre-trained)", "ppo": "PPO-Pluto", "reinforce": "REINFORCE-Pluto", "grpo": "GRPO-Pluto",
          "sft": "SFT-Pluto", "rs": "RS-Pluto", "rtr": "RTR-Pluto", "rift": "RIFT-Pluto", "sb3-ppo": "PPO (SB3, pure RL)",
          "rift-old-weighting": "RIFT, old-policy weighting", "rift-all-heads": "RIFT, all heads trainable",
          "rift-kl": "RIFT, with KL (beta 0.2)", "rift-ppo-clip": "RIFT, PPO clip only (no dual clip)",
          "rift-aggressive": "RIFT, aggressive style", "ppo-adv": "PPO (adversarial reward)", "fppo-rs": "FPPO-RS",
          "frea": "FREA", "grpo-old-weighting": "GRPO, old-policy weighting (earlier results)"}
TABLE_KEYS = ("S-SW", "S-WD", "A-SW", "CPK", "RP", "2D-TTC", "ACT", "ORR", "UCR", "HA")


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
    av_episodes: int = 4
    """held-out scenarios with the pre-trained planner driving the AV (Table 2)"""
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
    report without rerunning"""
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


def _planner_av_overrides(args: Args) -> dict:
    return {"av_policy": PlannerAgent(PlutoPolicy.from_pretrained(args.pretrained))}


def _save_eval(path: Path, ev: Evaluation, with_data: bool = False) -> None:
    """Write an evaluation as JSON; ``with_data`` also keeps its transitions (``<name>.data.pt``, for the
    paired return)."""
    save_evaluation(path, ev, with_data=with_data)


def _load_eval(path: Path) -> Evaluation | None:
    """The evaluation at ``path`` (with its transitions where they were kept); None while missing."""
    return load_evaluation(path) if path.exists() else None


def evaluate_callable(act, episodes: int, env_overrides: dict) -> Evaluation:
    """Metrics of a per-observation CBV policy on the held-out Intersection seeds (no forward-simulation
    returns), through :func:`rift_agents.evaluation.evaluate`."""
    overrides = dict(env_overrides)
    av_policy = overrides.pop("av_policy", None)
    report = evaluate_policy(act, "intersection", evaluation_seeds(episodes), av_policy=av_policy,
                             env_overrides=overrides, max_cbvs=2, name="sb3-ppo")
    return Evaluation(report=report)


def run_sb3(args: Args, seed: int, out: Path) -> None:
    """Stable-Baselines3 PPO on the Gymnasium view (continuous actions), then both evaluations."""
    from stable_baselines3 import PPO

    spec = importlib.util.spec_from_file_location("rift_example_sb3_ppo", Path(__file__).with_name("sb3_ppo.py"))
    sb3 = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = sb3  # dataclasses resolve the module of Args through sys.modules
    spec.loader.exec_module(sb3)
    sb3.main(sb3.Args(total_timesteps=args.sb3_timesteps, seed=seed + 1, eval_episodes=0, output_dir=str(out),
                      verbose=0))
    model = PPO.load(out / "ppo_rift_intersection.zip", device="cpu")
    flat = {"action_type": "continuous", "observation_layout": "flat"}

    def act(o):
        return model.predict(o, deterministic=True)[0]

    _save_eval(out / "eval.json", evaluate_callable(act, args.eval_episodes, flat))
    _save_eval(out / "eval_planner_av.json", evaluate_callable(act, args.av_episodes, {**flat, **_planner_av_overrides(args)}))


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


def _record(args: Args, source: Path, name: str) -> None:
    """Copy a finished run's results file into ``args.record_dir`` (atomically) with the code version
    that ran it (``recorded_with``), to be committed; the report and episode totals of the evaluation
    before are left out (they are the pre-trained planner's, recorded once in ``pluto/``)."""
    if args.record_dir is not None:
        target = Path(args.record_dir) / name
        target.parent.mkdir(parents=True, exist_ok=True)
        results = json.loads(source.read_text())
        for bulky in ("report", "episode_totals"):  # the pre-trained planner's: in pluto/eval_<style>.json
            results.get("before", {}).pop(bulky, None)
        results["recorded_with"] = code_version()
        atomic_write_json(target, results, indent=2)


def run_all(args: Args) -> None:
    root = Path(args.output_dir)
    styles = {"normal", "aggressive"} if any("aggressive" in m for m in methods_of(args)) else {"normal"}
    pluto = PlutoPolicy.from_pretrained(args.pretrained)
    protocol = _protocol(args)
    before: dict[str, Evaluation] = {}
    for style in sorted(styles):
        path = root / "pluto" / f"eval_{style}.json"
        ev = _load_eval(path)
        if ev is None:
            ev = evaluate(pluto, args.eval_episodes, style, args.workers, **protocol)
            _save_eval(path, ev, with_data=True)
        recorded = None if args.record_dir is None else Path(args.record_dir) / "pluto" / f"eval_{style}.json"
        if recorded is not None and not recorded.exists():
            recorded.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_json(recorded, {**ev.to_dict(), "recorded_with": code_version()}, indent=2,
                              default=float)  # as in a run's results.json
        before[style] = ev
    if args.av_episodes > 0 and not (root / "pluto" / "eval_planner_av.json").exists():
        _save_eval(root / "pluto" / "eval_planner_av.json",
                   evaluate(pluto, args.av_episodes, horizon=0, env_overrides=_planner_av_overrides(args)))
    for seed in args.seeds:
        for method in methods_of(args):
            out = root / method / f"seed{seed}"
            if not (out / "results.json").exists():
                start = time.time()
                cfg = FinetuneConfig(method=method, rounds=args.rounds, steps_per_round=args.steps_per_round,
                                     eval_episodes=args.eval_episodes, seed=seed, workers=args.workers,
                                     train=TrainConfig(epochs=args.epochs, warmup_epochs=min(3, args.epochs - 1)),
                                     collect=CollectConfig(scenarios=protocol["scenarios"],
                                                           concurrent_scenarios=args.concurrent_scenarios),
                                     traffic_backend=args.traffic_backend,
                                     output_dir=str(out), logdir=str(out / "tensorboard"), pretrained=args.pretrained,
                                     resume=True, progress=False)
                style = cfg.method_config().reward_style
                results = finetune(cfg, before=before[style])
                print(f"{method} seed {seed}: executed return {results['before']['mean_executed_return']:.3f} -> "
                      f"{results['after']['mean_executed_return']:.3f}, paired "
                      f"{results['after'].get('paired_return', {}).get('after', float('nan')):.3f} "
                      f"({(time.time() - start) / 60:.1f} min)", flush=True)
            if (out / "results.json").exists():
                _record(args, out / "results.json", f"{method}/seed{seed}.json")
            if args.av_episodes > 0 and method in BASELINES + ADVERSARIAL and not (out / "eval_planner_av.json").exists():
                policy = PlutoPolicy.load(out / f"{method}.pt")
                _save_eval(out / "eval_planner_av.json",
                           evaluate(policy, args.av_episodes, horizon=0, env_overrides=_planner_av_overrides(args)))
        if args.sb3_timesteps > 0 and not (root / "sb3-ppo" / f"seed{seed}" / "eval_planner_av.json").exists():
            run_sb3(args, seed, root / "sb3-ppo" / f"seed{seed}")
            print(f"sb3-ppo seed {seed} done", flush=True)


# --- the report ---------------------------------------------------------------------------------------
def _run(root: Path, method: str, folder: Path) -> dict | None:
    """One finished run: executed and paired returns, metrics, per-episode records of the evaluation,
    the planner-AV evaluation, and (fine-tuned methods) its rounds; None while unfinished."""
    if method in ("pluto", "sb3-ppo"):
        ev = _load_eval(folder / ("eval_normal.json" if method == "pluto" else "eval.json"))
        if ev is None:
            return None
        ret = ev.mean_executed_return
        run = {"return": ret, "paired": ret, "metrics": ev.metrics, "records": ev.records}
    else:
        if not (folder / "results.json").exists():
            return None
        res = json.loads((folder / "results.json").read_text())
        run = {"return": res["after"]["mean_executed_return"],
               "paired": res["after"].get("paired_return", {}).get("after", float("nan")),
               "metrics": res["after"]["metrics"], "records": load_evaluations(folder)["after"].records,
               "minutes": res["minutes"], "rounds": res["rounds"]}
    av = _load_eval(folder / "eval_planner_av.json")
    run["av"] = None if av is None else {**av.metrics, "episodes": len(av.records)}
    return run


@functools.cache
def _runs(root: Path, method: str) -> list[dict]:
    """The finished runs of a method, one per training seed (the pre-trained planner has one)."""
    folders = [root / "pluto"] if method == "pluto" else sorted((root / method).glob("seed*"))
    return [r for r in (_run(root, method, f) for f in folders) if r is not None]


def _cell(values: list[float], digits: int = 2) -> str:
    v = np.array([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if len(v) == 0:
        return "–"
    if len(v) == 1:
        return f"{v[0]:.{digits}f}"
    return f"{v.mean():.{digits}f} ± {v.std(ddof=1):.{digits}f}"


def _digits(key: str) -> int:
    return {"RP": 0, "S-SW": 3, "A-SW": 3}.get(key, 2)


def _metric_table(root: Path, methods: list[str]) -> list[str]:
    head = "| CBV method | seeds | executed return | paired return | " + " | ".join(TABLE_KEYS) + " |"
    lines = [head, "|" + "---|" * (4 + len(TABLE_KEYS))]
    for method in methods:
        runs = _runs(root, method)
        if not runs:
            continue
        cells = [_cell([r["return"] for r in runs]), _cell([r["paired"] for r in runs])]
        cells += [_cell([r["metrics"][k] for r in runs], _digits(k)) for k in TABLE_KEYS]
        lines.append(f"| {LABELS[method]} | {len(runs)} | " + " | ".join(cells) + " |")
    return lines


def _av_table(root: Path, methods: list[str]) -> list[str]:
    lines = ["| CBV method | rule-based AV: DS | rule-based AV: BR | planner AV: DS | planner AV: dDS |",
             "|---|---|---|---|---|"]
    for method in methods:
        runs = [r for r in _runs(root, method) if r["av"] is not None]
        if not runs:
            continue
        ds_rule = [r["metrics"]["DS"] for r in runs]
        ds_planner = [r["av"]["DS"] for r in runs]
        # dDS on the same scenarios: the rule-based AV's DS over the first episodes that the planner AV drove
        matched = [float(np.mean([e.driving_score for e in r["records"][:r["av"]["episodes"]]])) for r in runs]
        lines.append(f"| {LABELS[method]} | {_cell(ds_rule)} | {_cell([r['metrics']['BR'] for r in runs])} | "
                     f"{_cell(ds_planner)} | {_cell([p - q for p, q in zip(ds_planner, matched, strict=True)])} |")
    return lines


def _figure_records(root: Path, method: str) -> list:
    run = _run(root, method, root / "pluto" if method == "pluto" else root / method / "seed0")
    return [] if run is None else run["records"]


@torch.no_grad()
def _paired_speed(root: Path, method: str) -> list[float]:
    """Mean speed [m/s] of the candidate each seed's fine-tuned scoring head picks on the pre-trained
    planner's evaluation states (the same states for every method)."""
    data = _load_eval(root / "pluto" / "eval_normal.json")
    data = None if data is None else data.data
    speeds = []
    for folder in sorted((root / method).glob("seed*")):
        if data is None or not (folder / f"{method}.pt").exists():
            continue
        choice = PlutoPolicy.load(folder / f"{method}.pt").score(data.hidden, data.candidate_mask).argmax(dim=1)
        speeds.append(float(data.candidate_speed.gather(1, choice[:, None]).mean()))
    return speeds


def _findings(root: Path) -> list[str]:
    lines = []
    rift = _runs(root, "rift")
    pluto = _runs(root, "pluto")
    if rift and pluto:
        base = pluto[0]["return"]
        paired = [r["paired"] for r in rift]
        closed = [r["return"] for r in rift]
        lines.append(f"- **RIFT vs the pre-trained planner, executed forward-simulation return** (normal style, "
                     f"{len(rift)} seeds): pre-trained {base:.3f}; RIFT on the pre-trained planner's evaluation "
                     f"states (paired) {_cell(paired, 3)}, raised on {sum(p > base for p in paired)} of {len(paired)} "
                     f"seeds; in its own closed loop {_cell(closed, 3)}, raised on "
                     f"{sum(c > base for c in closed)} of {len(closed)} seeds.")
    paired = {m: np.mean([r["paired"] for r in _runs(root, m)]) for m in BASELINES if _runs(root, m)}
    if len(paired) > 1:
        order = sorted(paired, key=lambda m: -paired[m])
        lines.append("- **Paired return by method** (mean over seeds, best first): "
                     + ", ".join(f"{LABELS[m]} {paired[m]:.3f}" for m in order)
                     + (f"; the pre-trained planner has {pluto[0]['return']:.3f}." if pluto else "."))
    aggressive, normal = _runs(root, "rift-aggressive"), rift
    if aggressive and normal:
        rp_a = [r["metrics"]["RP"] for r in aggressive]
        rp_n = [r["metrics"]["RP"] for r in normal]
        verdict = "higher" if np.mean(rp_a) > np.mean(rp_n) else "not higher"
        lines.append(f"- **Aggressive vs normal style, RP**: aggressive {_cell(rp_a, 0)} m, normal {_cell(rp_n, 0)} m: "
                     f"{verdict}.")
        sp_a, sp_n = _paired_speed(root, "rift-aggressive"), _paired_speed(root, "rift")
        ev = _load_eval(root / "pluto" / "eval_normal.json")
        if sp_a and sp_n and ev is not None and ev.data is not None:
            base = float(ev.data.candidate_speed.gather(1, ev.data.executed[:, None]).mean())
            lines.append(f"- **Aggressive vs normal style, speed of the chosen candidate on the pre-trained planner's "
                         f"evaluation states** (mean over the 4 s horizon): aggressive {_cell(sp_a, 3)} m/s, normal "
                         f"{_cell(sp_n, 3)} m/s, pre-trained {base:.3f} m/s.")
    bad = []
    for method in list(LABELS):
        for r in _runs(root, method):
            values = {k: r["metrics"][k] for k in TABLE_KEYS + ("DS", "BR")}
            values.update({f"planner-AV {k}": r["av"][k] for k in ("DS",)} if r["av"] else {})
            if method != "sb3-ppo":
                values["executed return"] = r["return"]
            if method not in ("sb3-ppo", "rift-all-heads"):
                values["paired return"] = r["paired"]
            values.update({f"round {i + 1} {k}": v for i, rec in enumerate(r.get("rounds", []))
                           for k, v in rec.items() if isinstance(v, float)})
            bad += [f"{method} {k}" for k, v in values.items() if not math.isfinite(v)]
    lines.append("- **NaN**: none in the tabulated numbers nor in any round's losses and statistics (cells marked – "
                 "are undefined by construction: no forward-simulation return for the SB3 policy, which has no "
                 "candidates, and no paired return for the all-heads ablation)." if not bad else
                 f"- **NaN or inf** in: {', '.join(bad)}.")
    return lines


def write_report(args: Args) -> None:
    root = Path(args.output_dir)
    _runs.cache_clear()  # read the runs as they are now
    table1 = ["pluto", "ppo", "reinforce", "grpo", "sft", "rs", "rtr", "rift", "sb3-ppo"]
    ablations = list(ABLATIONS) + list(VARIANTS)
    shown = ["pluto", "ppo", "grpo", "sft", "rift", "rift-aggressive", "sb3-ppo"]
    figure = Path(args.results).parent / "images" / "compare_distributions.png"
    figure.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(figure) as temporary:
        distribution_figure({LABELS[m]: _figure_records(root, m) for m in shown}, temporary)
    minutes = [r.get("minutes", 0.0) for m in methods_of(args) for r in _runs(root, m)]
    text = [
        "# Results: fine-tuning methods on RIFT-Intersection",
        "",
        "Written by `python examples/compare_methods.py` (this file is generated; rerun it with "
        "`--report-only` after more runs finish). Every method fine-tunes the bundled planner "
        f"(`pluto_{args.pretrained}.pt`) for {args.rounds} rounds of {args.steps_per_round} CBV steps and {args.epochs} epochs on "
        f"training seeds `seed * 100000 + round * 1000 + i`, with the SPEC section 12 constants, and is evaluated "
        f"greedily on the same {args.eval_episodes} held-out scenarios (seeds 1000000-{1000000 + args.eval_episodes - 1}, "
        "2 CBVs at a time, rule-based AV). Mean ± sample std over the training seeds; a single number where one "
        f"run exists. Runs took {np.mean(minutes) if minutes else float('nan'):.1f} min on average "
        "(2 env worker processes, 2 cores).",
        "",
        "*Executed return*: the mean 4 s forward-simulation return (normal-style reward; aggressive for the "
        "aggressive ablation) of the candidates the planner executed in its own closed loop. *Paired return*: the "
        "same return of the candidate the fine-tuned scoring head picks on the pre-trained planner's evaluation "
        "states, a comparison free of closed-loop divergence (not defined for the all-heads ablation, whose "
        "candidates change). Metric definitions: `docs/metrics.md`.",
        "",
        "## Findings",
        "",
        *_findings(root),
        "",
        "## Reading these numbers",
        "",
        "- The budget is small (a few rounds of about a thousand CBV steps per run, against hours per run in "
        "the paper), and the clip (0.2) bounds how far one round moves the candidate probabilities, so the greedy "
        "choice changes on a few percent of the states. The closed-loop columns then move by amounts of the order "
        "of the spread between training seeds: once one CBV chooses differently the scenario diverges (other CBVs "
        "are selected, the AV reacts), and a single collision is worth tens of return points. The paired return "
        "measures the change of the policy itself on fixed states.",
        "- Where the aggressive style does not give a higher RP here, the paper's finding is not reproduced at this "
        "budget: the aggressive scoring head does pick faster candidates on the same states (the speed finding "
        "above), but by a fraction of a metre per second, well inside the closed-loop spread of RP.",
        "- RIFT and its PPO-clip-only ablation give identical numbers when the dual clip never binds: it acts "
        "only where a ratio exceeds c = 3 on a negative advantage, and one round's ratios stay below about 2 "
        "(`ratio_max` in each run's `results.json`).",
        "- Table 2 rests on few scenarios per run; read its differences as indicative only.",
        "- Every planner is evaluated by `rift_agents.evaluation.evaluate` under `torch.inference_mode()` in eval "
        "mode with `requires_grad` off, so the pre-trained and the fine-tuned rows are computed the same way "
        "whatever parameters a method trains.",
        "",
        "## Table 1: CBV methods",
        "",
        *_metric_table(root, table1),
        "",
        "## RIFT ablations (and GRPO with the old-policy weighting of earlier results)",
        "",
        *_metric_table(root, ablations),
        "",
        "## Adversarial CBV baselines",
        "",
        "PPO on an adversarial reward, FPPO-RS and FREA, fine-tuned like the methods above (definitions and "
        "what is simplified relative to FREA's paper: [adversarial.md](adversarial.md)).",
        "",
        *_metric_table(root, list(ADVERSARIAL)),
        "",
        "## CBV speed and acceleration distributions (training seed 0)",
        "",
        "![distributions](images/compare_distributions.png)",
        "",
        "## Table 2: the AV under each CBV method",
        "",
        f"DS and BR of the rule-based AV come from the evaluation above; the planner AV is the pre-trained planner "
        f"driving the AV (`av_policy=PlannerAgent()`) on the first {args.av_episodes} evaluation scenarios, and dDS "
        "is its DS minus the rule-based AV's DS on the same scenarios under the same CBV method.",
        "",
        *_av_table(root, table1 + list(ADVERSARIAL)),
        "",
    ]
    Path(args.results).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.results, "\n".join(text))
    print(f"wrote {args.results}")


def main(args: Args) -> None:
    torch.set_num_threads(args.threads)
    if args.quick:
        args = replace(args, seeds=(0,), rounds=1, steps_per_round=64, epochs=1, eval_episodes=1, av_episodes=1,
                       sb3_timesteps=256)
    if not args.report_only:
        run_all(args)
    write_report(args)


if __name__ == "__main__":
    main(tyro.cli(Args))
