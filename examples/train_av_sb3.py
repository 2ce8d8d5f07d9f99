"""Train an AV with Stable-Baselines3 PPO against RIFT traffic (the AV-training view).

The learner drives the AV of ``RIFT-<Scenario>-AV-v0`` along its route; the CBVs are driven by the
default CBV policy (rule-based, :class:`rift_env.ReferenceLineFollower`) or by ``--cbv-policy
module:attr``. The default action type is ``candidates``: a discrete meta action that picks one of the
lattice trajectories (reference line x target speed) for the tracking controller. ``--compact`` shrinks
the observation (fewer neighbours, history frames, map segments and a shorter candidate horizon) so
that a few minutes on a laptop CPU are enough to learn something. Observations and rewards are
normalised by running statistics with ``--normalize`` (Stable-Baselines3's ``VecNormalize``); the
statistics are then saved next to the model and applied, frozen, in the evaluation.

The learning curve is read from the training episodes (the stochastic policy, as PPO collects them):
at the end of every rollout, the share of the rollout's finished episodes that reached the goal, their
mean route completion and return. After training, the deterministic and the stochastic policy, a uniform
random policy (``action_space.sample()``) and, with ``--target-speed-actions``, the hand-written
gap-acceptance AV (:class:`rift_env.avs.GapAcceptanceAV`, a reference of what the observation allows)
drive the same evaluation seeds. ``--curve`` writes all of it as one small
JSON file, ``--plot`` as a PNG.

Usage::

    python examples/train_av_sb3.py --curve docs/data/av_training_curve.json \\
        --plot docs/images/av_training_curve.png                     # about 10 minutes on 1 core
    python examples/train_av_sb3.py --scenario roundabout --action-type continuous
    python examples/train_av_sb3.py --pool run_a.json run_b.json     # runs' --curve files, pooled

``--vec-env subproc`` steps the training envs in worker processes (the same episodes). The recipe that
beats the random policy on the Intersection in under seven minutes on 2 cores, and its measured
results, are in docs/av_training.md.

Needs the ``agents`` extra (torch, stable-baselines3, matplotlib for ``--plot``).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
import tyro
from gymnasium.wrappers import FilterObservation
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize

import rift_env  # noqa: F401  (registers the RIFT-<Scenario>-AV-v0 ids)
from rift_env.envs.registration import av_env_ids
from rift_env.io import atomic_path, atomic_write_json
from rift_env.wrappers import ActionRepeat, TargetSpeedActions

EXPORTED_FIELDS = ("scenario", "dt", "max_agents", "history_frames", "neighbour_radius", "max_polylines",
                   "polyline_points", "polyline_length", "map_radius", "max_reference_lines", "reference_line_points",
                   "reference_line_spacing", "trajectory_length", "n_lon")
"""EnvConfig fields an exported PPO AV records: those that shape its observation and its candidates."""
COMPACT = {"max_agents": 8, "history_frames": 5, "max_polylines": 12, "polyline_points": 5,
           "reference_line_points": 60, "trajectory_length": 30, "n_lon": 8}
"""Observation and candidate sizes of ``--compact`` (see :class:`rift_env.EnvConfig`)."""
SMOOTHING = 8
"""Rollouts averaged by the plot's line."""


@dataclass(frozen=True)
class Args:
    scenario: str = "intersection"
    """scenario name (a key of rift_env.SCENARIOS with a Gymnasium id)"""
    action_type: str = "candidates"
    """the AV's action type: candidates (discrete meta action), continuous or trajectory"""
    cbv_policy: str | None = None
    """import path 'module:attr' of the CBV policy (default: the rule-based ReferenceLineFollower)"""
    compact: bool = True
    """small observation and candidate sizes (COMPACT), for fast training on a CPU"""
    sizes: dict[str, int] | None = None
    """overrides of the observation and candidate sizes over COMPACT (or the defaults without
    --compact), e.g. --sizes history_frames 2 max_agents 6 (rift_env.EnvConfig fields)"""
    normalize: bool = False
    """running normalisation of observations and rewards (Stable-Baselines3's VecNormalize)"""
    max_episode_steps: int | None = None
    """cut every episode after this many steps (the env's max_cycles; None: the scenario's own end)"""
    action_repeat: int = 1
    """simulation steps each action is held for (rift_env.wrappers.ActionRepeat; 5: a decision every 0.5 s)"""
    target_speed_actions: bool = False
    """only the target speed of the candidates, on the route's own lane (rift_env.wrappers.TargetSpeedActions)"""
    observation_keys: tuple[str, ...] | None = None
    """keep only these observation entries (gymnasium.wrappers.FilterObservation; None: all of them)"""
    total_timesteps: int = 50_000
    """total environment steps of training"""
    seed: int = 1
    """seed of PPO (torch, numpy) and of the training env's first reset"""
    n_steps: int = 1024
    """steps collected per rollout before each PPO update (one point of the curve)"""
    batch_size: int = 128
    """minibatch size of the PPO updates"""
    n_epochs: int = 5
    """PPO epochs per rollout"""
    learning_rate: float = 3e-4
    """Adam learning rate"""
    gamma: float = 0.99
    """discount factor"""
    ent_coef: float = 0.01
    """entropy bonus coefficient"""
    net_arch: tuple[int, ...] = (64, 64)
    """hidden sizes of the policy and of the value MLP (Stable-Baselines3's net_arch)"""
    encoder: str = "mlp"
    """features of the observation: mlp (Stable-Baselines3's flattening of every entry) or agent_set
    (rift_agents.av_encoders.AgentSetEncoder: one MLP shared by the neighbours, max-pooled)"""
    traffic_backend: str = "python"
    """the env's traffic backend: python or compiled (the numba core, the same traffic)"""
    n_envs: int = 1
    """training envs stepped together; a rollout is n_envs * n_steps steps"""
    vec_env: str = "dummy"
    """how the training envs are stepped: dummy (one process, Stable-Baselines3's DummyVecEnv) or subproc
    (one worker process per env, SubprocVecEnv: the same episodes, spread over the CPU's cores)"""
    reward_weights: dict[str, float] | None = None
    """overrides of rift_env.AVRewardWeights fields, e.g. --reward-weights collision 30"""
    eval_episodes: int = 20
    """episodes of the final evaluation of the trained and of a random policy"""
    eval_seed: int = 10_000
    """seed of the first evaluation episode (training resets are drawn from --seed)"""
    threads: int = 1
    """torch CPU threads"""
    output_dir: str = "runs/train_av_sb3"
    """folder of the saved model"""
    pool: tuple[str, ...] | None = None
    """no training: the result files (--curve) of runs that differ only in their --seed, evaluated on the
    same seeds; prints each policy's difference to the random policy pooled over the runs (pool_runs)"""
    evaluate_bundle: str | None = None
    """no training: evaluate this PPO AV bundle (an earlier --export, deterministic and stochastic, through
    the same wrappers) and a uniform random policy on the evaluation seeds, paired; --curve writes the result"""
    init_bundle: str | None = None
    """start from a PPO AV bundle's policy and observation statistics (an earlier --export; weights only)"""
    export: str | None = None
    """also write the policy as a PPO AV bundle for av_policy= (rift_agents.avs.PPOAV; weights only, no
    pickle) at this path; needs --target-speed-actions"""
    curve: str | None = None
    """write the learning curve and the evaluation as JSON to this path"""
    plot: str | None = None
    """draw the learning curve as a PNG at this path (needs matplotlib)"""
    verbose: int = 0
    """Stable-Baselines3 verbosity (0: silent, 1: training statistics)"""


def parse_args(argv: list[str] | None = None) -> Args:
    """Command-line arguments from the fields of :class:`Args` (their docstrings are the help)."""
    return tyro.cli(Args, args=argv)


def env_sizes(args: Args) -> dict[str, int]:
    """The observation and candidate sizes of the env: COMPACT (with --compact) under --sizes."""
    return {**(COMPACT if args.compact else {}), **(args.sizes or {})}


def make_env(args: Args) -> gym.Env:
    ids = av_env_ids()
    if args.scenario not in ids:
        raise ValueError(f"--scenario must be one of {sorted(ids)}, got {args.scenario!r}")
    overrides = env_sizes(args)
    # "flat": every observation entry is a 1-D box, as Stable-Baselines3's MultiInputPolicy expects.
    env = gym.make(ids[args.scenario], action_type=args.action_type, observation_layout="flat",
                   cbv_policy=args.cbv_policy, max_cycles=args.max_episode_steps,
                   reward_weights=args.reward_weights, traffic_backend=args.traffic_backend, **overrides)
    if args.observation_keys is not None:
        unknown = sorted(set(args.observation_keys) - set(env.observation_space.spaces))
        if unknown:
            raise ValueError(f"--observation-keys: unknown entries {unknown}; the observation has "
                             f"{sorted(env.observation_space.spaces)}")
        env = FilterObservation(env, list(args.observation_keys))
    if args.target_speed_actions:
        env = TargetSpeedActions(env)
    return ActionRepeat(env, args.action_repeat) if args.action_repeat > 1 else env


VEC_ENVS = {"dummy": DummyVecEnv, "subproc": SubprocVecEnv}
"""The --vec-env choices."""


def make_vec_env(args: Args) -> DummyVecEnv | SubprocVecEnv:
    """``args.n_envs`` training envs (:func:`make_env`) in the vector env ``args.vec_env`` names."""
    if args.vec_env not in VEC_ENVS:
        raise ValueError(f"--vec-env must be one of {sorted(VEC_ENVS)}, got {args.vec_env!r}")
    if args.n_envs < 1:
        raise ValueError(f"--n-envs must be at least 1, got {args.n_envs}")
    return VEC_ENVS[args.vec_env]([lambda: make_env(args)] * args.n_envs)


class EpisodeLog(BaseCallback):
    """Every finished training episode (timestep, return, success, route completion, driving score, end),
    and one curve point per rollout."""

    def __init__(self) -> None:
        super().__init__()
        self.episodes: list[dict] = []
        self.points: list[dict] = []
        self._returns: np.ndarray | None = None
        self._start = time.time()

    def _on_step(self) -> bool:
        infos, dones = self.locals["infos"], self.locals["dones"]
        if self._returns is None:
            self._returns = np.zeros(len(infos))
        for i, (info, done) in enumerate(zip(infos, dones, strict=True)):
            self._returns[i] += sum(info["reward_terms"].values())  # the env's reward, also under VecNormalize
            if done:
                self.episodes.append({"timesteps": self.num_timesteps, "return": float(self._returns[i]),
                                      "success": bool(info.get("is_success", False)),
                                      "route_completion": float(info["route_completion"]),
                                      "driving_score": float(info["driving_score"]), "end": info.get("end_reason")})
                self._returns[i] = 0.0
        return True

    def _on_rollout_end(self) -> None:
        done = [e for e in self.episodes if e["timesteps"] > (self.points[-1]["timesteps"] if self.points else 0)]
        if done:
            self.points.append({"timesteps": self.num_timesteps, "episodes": len(done),
                                "success_rate": float(np.mean([e["success"] for e in done])),
                                "route_completion": float(np.mean([e["route_completion"] for e in done])),
                                "return": float(np.mean([e["return"] for e in done])),
                                "wall_s": time.time() - self._start})


def evaluate(env: gym.Env, policy, episodes: int, first_seed: int) -> dict:
    """Success rate, mean route completion, driving score and return of ``policy(obs) -> action`` over
    ``episodes`` episodes seeded ``first_seed, first_seed + 1, ...``; the count of each end reason, and
    each episode's row (``per_episode``: success, route completion, driving score, return, end)."""
    rows = []
    for i in range(episodes):
        obs, _ = env.reset(seed=first_seed + i)
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, info = env.step(policy(obs))
            total += float(reward)
            done = terminated or truncated
        rows.append({"success": info["end_reason"] == "goal", "route_completion": float(info["route_completion"]),
                     "driving_score": float(info["driving_score"]), "return": total, "end": info["end_reason"]})
    ends = {}
    for row in rows:
        ends[row["end"]] = ends.get(row["end"], 0) + 1
    return {"episodes": episodes, "first_seed": first_seed,
            **{key: float(np.mean([r[key] for r in rows])) for key in ("route_completion", "driving_score", "return")},
            "success_rate": float(np.mean([r["success"] for r in rows])),
            "end_reasons": dict(sorted(ends.items())), "per_episode": rows}


def paired_difference(a: dict, b: dict, key: str, resamples: int = 10_000, seed: int = 0) -> dict:
    """Mean of ``a - b`` over the episodes both evaluations ran on the same seeds, with a 95 % paired
    percentile-bootstrap interval (episodes resampled with replacement)."""
    if (a["first_seed"], a["episodes"]) != (b["first_seed"], b["episodes"]):
        raise ValueError("a paired difference needs the same evaluation seeds")
    diff = episode_differences(a, b, key)
    return {"mean": float(diff.mean()), "ci95": seed_bootstrap_ci(diff[None], resamples, seed), "episodes": len(diff)}


def episode_differences(a: dict, b: dict, key: str) -> np.ndarray:
    """``key`` of each episode of evaluation ``a`` minus that of ``b`` (the same seeds, in order)."""
    return np.array([float(x[key]) - float(y[key]) for x, y in zip(a["per_episode"], b["per_episode"], strict=True)])


def seed_bootstrap_ci(diff: np.ndarray, resamples: int, seed: int) -> list[float]:
    """95 % percentile-bootstrap interval of the mean of ``diff (runs, episodes)``: the episodes (evaluation
    seeds) resampled with replacement, the same draw for every run."""
    draws = np.random.default_rng(seed).integers(0, diff.shape[1], size=(resamples, diff.shape[1]))
    low, high = np.percentile(diff[:, draws].mean(axis=(0, 2)), [2.5, 97.5])
    return [float(low), float(high)]


def gap_acceptance_policy(env: gym.Env):
    """The hand-written reference of a target-speed AV, ``obs -> action``: :class:`rift_env.avs.GapAcceptanceAV`
    on the env's own lattice (its speed limit, target speeds and horizon), reading the AV's nested
    observation; its indices are those of :class:`rift_env.wrappers.TargetSpeedActions`."""
    from rift_env.avs import GapAcceptanceAV
    from rift_env.sim.world import AV_ID

    sim, cfg = env.unwrapped.sim, env.unwrapped.config
    av = GapAcceptanceAV(n_lon=cfg.action.n_lon, speed_limit=sim.scenario.speed_limit,
                         horizon=cfg.action.trajectory_length, dt=cfg.episode.dt)
    return lambda obs: av.target_speed_index(sim.observe(AV_ID))


def compare_to_references(env: gym.Env, args: Args, evaluations: dict[str, dict]) -> dict:
    """``evaluations`` (result key -> :func:`evaluate`'s result, e.g. ``"trained"``) beside the references on
    the same seeds: the uniform random policy (seeded with ``--seed``) and, with ``--target-speed-actions``,
    the gap-acceptance AV. Printed, and returned with each one's paired difference to the random policy
    as ``<key>_minus_random``."""
    env.action_space.seed(args.seed)
    random = evaluate(env, lambda obs: env.action_space.sample(), args.eval_episodes, args.eval_seed)
    rows = dict(evaluations)
    if args.target_speed_actions:
        rows["gap_acceptance"] = evaluate(env, gap_acceptance_policy(env), args.eval_episodes, args.eval_seed)
    differences = report_against_random(rows, random)
    return {**rows, "random": random, **{f"{key}_minus_random": diff for key, diff in differences.items()}}


def plot_curve(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    points = result["curve"]
    steps = [p["timesteps"] for p in points]
    weights = np.array([p["episodes"] for p in points], dtype=float)

    def smooth(values: list[float], window: int = SMOOTHING) -> np.ndarray:
        """Episode-weighted mean over the last ``window`` rollouts."""
        v = np.asarray(values, dtype=float)
        return np.array([np.average(v[max(0, i - window + 1):i + 1], weights=weights[max(0, i - window + 1):i + 1])
                         for i in range(len(v))])

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for ax, key, scale, label in ((axes[0], "success_rate", 100.0, "episodes reaching the goal [%]"),
                                  (axes[1], "route_completion", 1.0, "route completion [%]")):
        values = [scale * p[key] for p in points]
        ax.plot(steps, values, ".", color="tab:blue", alpha=0.4, label="PPO, training episodes of a rollout")
        ax.plot(steps, smooth(values), "-", color="tab:blue", label=f"PPO, mean over {SMOOTHING} rollouts")
        ax.axhline(scale * result["random"][key], color="grey", ls="--", label="random policy (evaluation)")
        if "gap_acceptance" in result:
            ax.axhline(scale * result["gap_acceptance"][key], color="tab:green", ls=":",
                       label="gap-acceptance AV (evaluation)")
        ax.plot([steps[-1]], [scale * result["trained"][key]], "r*", ms=12, label="PPO deterministic (evaluation)")
        if "trained_stochastic" in result:
            ax.plot([steps[-1]], [scale * result["trained_stochastic"][key]], "b^", ms=9,
                    label="PPO stochastic (evaluation)")
        repeat = result["args"].get("action_repeat", 1)
        xlabel = "environment steps" if repeat == 1 else f"decisions ({repeat} simulation steps each)"
        ax.set(xlabel=xlabel, ylabel=label, ylim=(-5, 105))
        ax.legend(loc="lower left", fontsize=7)
    fig.suptitle(f"PPO AV on RIFT-{result['args']['scenario'].capitalize()}-AV-v0 "
                 f"({result['args']['action_type']} actions)")
    fig.tight_layout()
    with atomic_path(path) as temporary:
        fig.savefig(temporary, dpi=90, format="png")
    plt.close(fig)


def export_bundle(args: Args, model: PPO, normalizer: VecNormalize | None, env: gym.Env, result: dict) -> None:
    """Write the trained policy as a :class:`rift_agents.avs.PPOAV` bundle at ``args.export``."""
    from rift_agents.avs import bundle_from_sb3, save_ppo_av

    cfg = env.unwrapped.config
    fields = {name: getattr(cfg, name) for name in EXPORTED_FIELDS}
    keys = tuple(env.observation_space.spaces)
    record = {k: v for k, v in result.items() if k not in ("curve",)}
    record = {**record, **{k: without_rows(result[k]) for k in ("trained", "trained_stochastic", "random", "gap_acceptance")
                           if k in result}}
    bundle = bundle_from_sb3(model, normalizer, keys, fields, env.unwrapped.sim.scenario.speed_limit, record)
    save_ppo_av(args.export, bundle)
    print(f"wrote {args.export}")


def start_from(model: PPO, normalizer: VecNormalize | None, path: str) -> None:
    """Load a PPO AV bundle's policy parameters into ``model`` and its observation statistics into
    ``normalizer`` (their counts restart small, so that the statistics keep adapting)."""
    from rift_agents.avs import load_ppo_av

    bundle = load_ppo_av(path)
    model.policy.load_state_dict(bundle.state_dict)
    if normalizer is not None and bundle.obs_mean is not None:
        for key in bundle.observation_keys:
            normalizer.obs_rms[key].mean = np.asarray(bundle.obs_mean[key], np.float64).copy()
            normalizer.obs_rms[key].var = np.asarray(bundle.obs_var[key], np.float64).copy()
            normalizer.obs_rms[key].count = 1e3


def without_rows(evaluation: dict) -> dict:
    return {k: v for k, v in evaluation.items() if k != "per_episode"}


DIFFERENCE_KEYS = ("success", "route_completion", "driving_score")
"""The per-episode quantities whose paired difference to the random policy is reported."""


def report_against_random(rows: dict[str, dict], random: dict) -> dict[str, dict]:
    """Print each evaluation of ``rows`` (name -> :func:`evaluate`'s result) and the random one, and the
    goal-rate difference of each to the random one; the paired differences (:data:`DIFFERENCE_KEYS`) by name."""
    for name, row in (*rows.items(), ("random", random)):
        print(f"{name:>24}: goal {100 * row['success_rate']:.1f}%, route completion {row['route_completion']:.1f}%, "
              f"driving score {row['driving_score']:.1f}%, return {row['return']:.2f}, ends {row['end_reasons']}")
    differences = {name: {key: paired_difference(row, random, key) for key in DIFFERENCE_KEYS}
                   for name, row in rows.items()}
    for name, diff in differences.items():
        d = diff["success"]
        print(f"{name} - random, reaching the goal: {100 * d['mean']:+.1f} points, 95 % CI "
              f"[{100 * d['ci95'][0]:+.1f}, {100 * d['ci95'][1]:+.1f}] over {d['episodes']} paired seeds")
    return differences


def pool_runs(results: list[dict], key: str = "success", resamples: int = 10_000, seed: int = 0) -> dict[str, dict]:
    """Each policy's paired difference to the random policy, pooled over training runs that differ only
    in their seed and were evaluated on the same seeds (``results``: :func:`main`'s results or their
    ``--curve`` files). The mean of ``key``'s difference over runs and evaluation seeds, each run's
    mean, and a 95 % percentile-bootstrap interval that resamples the evaluation seeds (the same draw
    for every run, so that a hard seed stays hard in all of them); the few training runs are not
    resampled, so the interval does not cover a new training seed's spread, which ``runs`` shows."""
    if not results:
        raise ValueError("pool_runs needs at least one result")
    seeds = {(r["random"]["first_seed"], r["random"]["episodes"]) for r in results}
    if len(seeds) != 1:
        raise ValueError(f"the runs were evaluated on different seeds: {sorted(seeds)}")
    policies = [k for k in ("trained", "trained_stochastic", "gap_acceptance") if all(k in r for r in results)]
    pooled = {}
    for name in policies:
        diff = np.array([episode_differences(r[name], r["random"], key) for r in results])
        pooled[name] = {"mean": float(diff.mean()), "ci95": seed_bootstrap_ci(diff, resamples, seed),
                        "runs": [float(d.mean()) for d in diff], "episodes": int(diff.shape[1])}
    return pooled


def print_pooled(paths: tuple[str, ...]) -> dict[str, dict]:
    """``--pool``: read the result files, print and return :func:`pool_runs` of the goal rate."""
    import json

    results = [json.loads(Path(p).read_text()) for p in paths]
    pooled = pool_runs(results)
    print(f"{len(results)} runs (seeds {[r['args']['seed'] for r in results]}), "
          f"{results[0]['random']['episodes']} evaluation seeds each")
    for name, d in pooled.items():
        runs = ", ".join(f"{100 * m:+.1f}" for m in d["runs"])
        print(f"{name} - random, reaching the goal: {100 * d['mean']:+.1f} points, 95 % CI "
              f"[{100 * d['ci95'][0]:+.1f}, {100 * d['ci95'][1]:+.1f}] (runs: {runs})")
    return pooled


def evaluate_bundle(args: Args) -> dict:
    """``--evaluate-bundle``: the bundle's deterministic and stochastic policies beside the references
    (:func:`compare_to_references`) on the same seeds; the stochastic one draws its actions from a
    generator seeded with ``--seed``."""
    from rift_agents.avs import PPOAV
    from rift_env.sim.world import AV_ID

    env = make_env(args)
    horizon = int(env.unwrapped.config.trajectory_length)
    rows = {}
    for key, av in (("trained", PPOAV(args.evaluate_bundle, horizon=horizon)),
                    ("trained_stochastic", PPOAV(args.evaluate_bundle, horizon=horizon, sample=True, seed=args.seed))):
        rows[key] = evaluate(env, lambda obs, av=av: av.target_speed_index(env.unwrapped.sim.observe(AV_ID)),
                              args.eval_episodes, args.eval_seed)
    result = {"args": asdict(args), **compare_to_references(env, args, rows)}
    if args.curve:
        atomic_write_json(args.curve, result, indent=1)
    env.close()
    return result


def main(args: Args) -> dict:
    if args.pool:
        return print_pooled(args.pool)
    if args.evaluate_bundle:
        return evaluate_bundle(args)
    if args.export and not (args.target_speed_actions and args.action_type == "candidates"):
        raise ValueError("--export needs --target-speed-actions (the PPO AV picks a target speed)")
    torch.set_num_threads(args.threads)
    output_dir = Path(args.output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)

    env = make_vec_env(args)
    if args.normalize:
        env = VecNormalize(env, norm_obs=True, norm_reward=True, gamma=args.gamma)
    from rift_agents.av_encoders import policy_kwargs

    kwargs = policy_kwargs(args.encoder, args.net_arch, {"max_agents": env.get_attr("config")[0].max_agents})
    model = PPO("MultiInputPolicy", env, n_steps=args.n_steps, batch_size=args.batch_size, n_epochs=args.n_epochs,
                learning_rate=args.learning_rate, gamma=args.gamma, ent_coef=args.ent_coef, seed=args.seed,
                policy_kwargs=kwargs, device="cpu", verbose=args.verbose)
    if args.init_bundle:
        start_from(model, env if args.normalize else None, args.init_bundle)
    log = EpisodeLog()
    start = time.time()
    model.learn(total_timesteps=args.total_timesteps, callback=log)
    train_s = time.time() - start
    model_path = output_dir / f"ppo_av_{args.scenario}.zip"
    with atomic_path(model_path) as temporary:
        model.save(temporary)
    if args.normalize:
        env.training = False  # frozen statistics from here on
        with atomic_path(output_dir / f"vecnormalize_av_{args.scenario}.pkl") as temporary:
            env.save(temporary)
    print(f"trained {model.num_timesteps} steps ({len(log.episodes)} episodes) in {train_s:.0f} s; saved {model_path}")

    def trained_policy(obs, deterministic: bool = True):
        if args.normalize:
            obs = env.normalize_obs(obs)
        return model.predict(obs, deterministic=deterministic)[0]

    eval_env = make_env(args)
    trained = evaluate(eval_env, trained_policy, args.eval_episodes, args.eval_seed)
    torch.manual_seed(args.seed)
    stochastic = evaluate(eval_env, lambda obs: trained_policy(obs, deterministic=False), args.eval_episodes,
                          args.eval_seed)
    result = {"args": asdict(args), "compact": COMPACT if args.compact else None,
              "sizes": env_sizes(args), "train_s": train_s, "torch_threads": args.threads, "curve": log.points,
              **compare_to_references(eval_env, args, {"trained": trained, "trained_stochastic": stochastic}),
              "model_path": str(model_path)}
    if args.export:
        export_bundle(args, model, env if args.normalize else None, eval_env, result)
    eval_env.close()
    env.close()
    if args.curve:
        atomic_write_json(args.curve, result, indent=1)
        print(f"wrote {args.curve}")
    if args.plot and log.points:
        plot_curve(result, Path(args.plot))
        print(f"wrote {args.plot}")
    return result


if __name__ == "__main__":
    main(parse_args())
