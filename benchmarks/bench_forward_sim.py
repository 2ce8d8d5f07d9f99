"""Speed of the forward simulation (SPEC section 7) against a plain Python loop computing the same thing.

The scene, built from ``rift_env.parallel_env(num_vehicles=40)`` reset with ``--seed`` and then stepped
``WARM_STEPS`` times with :class:`rift_env.ReferenceLineFollower` actions (so that the CBV has PID memory,
a yaw rate and a speed), is the first CBV's :meth:`RiftSimulation.snapshot` reduced or completed to
exactly ``NEIGHBOURS`` = 30 neighbours within the 60 m neighbour radius:

* more real vehicles within 60 m: the 30 nearest are kept (a new :class:`SceneSnapshot`);
* fewer (the usual case: the intersection holds about 10 within 60 m of a CBV): all real ones are
  kept, and synthetic rows are added on lanes near the CBV (:func:`complete_neighbours`). First one
  slow "obstacle" vehicle (``OBSTACLE_SPEED``) on each of the CBV's reference lines, ``OBSTACLE_AHEAD`` m
  ahead, so that the faster candidates run into it; then vehicles on a grid of lane positions
  ``SLOT_SPACING`` m apart, drawn at random (``--seed``) among those within ``SYNTHETIC_RADIUS`` m of the
  CBV, at least ``MIN_GAP_CBV`` m from it and whose box, grown by ``GAP``, overlaps no grown box of a
  vehicle already kept, with the lane's heading, a random speed (0 to 8 m/s) and acceleration (-1 to
  1 m/s2), and the steering angle that follows the lane's curvature. A drawn vehicle whose forecast
  (constant controls) would run into the CBV if the CBV stood still is skipped, so that collisions come
  from what the candidates do.
Candidates: ``G = 48`` = 12 target speeds (``SPEEDS``) x 4 paths, each an 80-point trajectory of
``ReferenceLineFollower(target_speed=..., line=...)(obs)`` converted to the world frame by
``rift_env.envs.actions.trajectory_to_world``. The paths are the CBV's reference lines (at most two)
and, for the remaining slots, line 0 with a lateral swerve (``SWERVES``) that leaves the road, so that
candidates collide, go off-road, or do neither. Horizon ``H = 40`` steps of 0.1 s.

Measured, on one core (``NUMBA_NUM_THREADS=1``, ``OMP_NUM_THREADS=1``, process pinned to CPU 0):

* the first call of :func:`rift_env.sim.forward.forward_simulate` (numba compilation: by default into a
  fresh temporary cache directory, so the kernels really compile; ``--numba-cache`` uses numba's normal
  on-disk cache instead, and the first call then loads it when it is there);
* the median and 90th percentile of ``--calls`` further calls (after ``WARMUP_CALLS`` untimed ones);
* ``reference_rollout``, a straightforward per-candidate, per-step Python loop (``math`` only, no
  compiled kernel, no vectorisation) that recomputes the same result, checked against
  ``forward_simulate`` first by ``compare`` (states, returns and the other float fields to 1e-9, the
  yaw acceleration to 1e-6; collision and off-road masks, first collisions and reference lines equal).
  Both live in ``tests/forward_sim_oracle.py``, the tests' oracle of the forward simulation (also
  used by ``tests/rift_env/test_forward_sim_oracle.py``); the synthetic neighbours are forecast with
  its ``py_bicycle`` and placed with its ``py_boxes_overlap``.

The project requires at most ``MAX_MS`` ms per call (median) and at least ``MIN_SPEEDUP`` times the
loop; the script prints a markdown table and exits with status 1 if either fails (or if the check fails).

Usage::

    python benchmarks/bench_forward_sim.py            # 200 timed calls, loop timed 3 times
    python benchmarks/bench_forward_sim.py --quick    # 30 timed calls, loop timed once
"""

from __future__ import annotations

import os

# One core: these must be set before numpy and numba are imported.
os.environ["NUMBA_NUM_THREADS"] = "1"
os.environ["OMP_NUM_THREADS"] = "1"
os.environ["OPENBLAS_NUM_THREADS"] = "1"
os.environ["MKL_NUM_THREADS"] = "1"

import dataclasses
import math
import platform
import shutil
import statistics
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tyro

# The Python loop is the tests' oracle of the forward simulation: it lives in tests/forward_sim_oracle.py
# (tests/ is not a package; pytest puts the folder on sys.path through tests/conftest.py), so that the
# benchmark and the tests check forward_simulate against one and the same loop. The module imports
# neither rift_env nor numba.
_TESTS = str(Path(__file__).resolve().parents[1] / "tests")
if _TESTS not in sys.path:
    sys.path.insert(0, _TESTS)

from forward_sim_oracle import compare, py_bicycle, py_boxes_overlap, reference_rollout  # noqa: E402

# rift_env (and numba) are imported inside the functions, so that ``--numba-cache`` / the temporary
# cache directory can be chosen before numba reads its configuration.

NUM_VEHICLES = 40
NEIGHBOURS = 30
N_CANDIDATES = 48
HORIZON = 40
TRAJECTORY_POINTS = 80
SPEEDS = tuple(float(s) for s in np.linspace(0.0, 22.0, 12))  # [m/s] target speeds of the candidates
SWERVES = (-10.0, 16.0, -6.0)  # [m] lateral offsets (vehicle frame, left > 0) of the swerve paths ...
SWERVE_POINTS = 30  # ... reached smoothly over this many trajectory points (3 s), then held
WARM_STEPS = 5  # closed-loop steps before the snapshot
OBSTACLE_AHEAD = 22.0  # [m] along each reference line
OBSTACLE_SPEED = 1.0  # [m/s]
SLOT_SPACING = 4.0  # [m] spacing of candidate positions along every lane
SYNTHETIC_RADIUS = 55.0  # [m] synthetic neighbours lie this close to the CBV (inside the 60 m radius)
GAP = (1.5, 0.6)  # [m] a synthetic neighbour's box, grown by this (length, width), overlaps no grown box
MIN_GAP_CBV = 10.0  # [m] ... and to the CBV
WARMUP_CALLS = 5
MAX_MS = 5.0  # the project's requirement: median ms per call on one core ...
MIN_SPEEDUP = 20.0  # ... and speed-up over the Python loop


# ---------------------------------------------------------------------------------------------------
# The scene
# ---------------------------------------------------------------------------------------------------
@dataclass
class Scene:
    """Everything ``forward_simulate`` takes, plus a description of how it was built."""

    snapshot: object  # SceneSnapshot
    trajectories: np.ndarray  # (G, T, 2) world frame
    lines: np.ndarray
    line_valid: np.ndarray
    line_mask: np.ndarray
    drivable: object  # DrivableArea
    reward_model: object  # RewardModel
    config: object  # ForwardConfig
    gains: object  # TrackingGains
    seed: int
    vehicle_id: int
    real_neighbours: int
    """Real vehicles of the snapshot kept (within the radius, at most ``NEIGHBOURS``)."""
    real_in_range: int
    """Real vehicles within the radius before reduction."""
    obstacles: int
    synthetic: int
    """Synthetic rows added, the obstacles included."""
    paths: tuple[str, ...]


def _lane_steering(lane, s: float, length: float) -> float:
    """Steering angle whose bicycle-model path curvature equals the lane's at ``s``."""
    ds = 0.5
    lo, hi = max(s - ds, 0.0), min(s + ds, lane.length)
    if hi <= lo:
        return 0.0
    turn = (lane.heading_at(hi) - lane.heading_at(lo) + math.pi) % (2 * math.pi) - math.pi
    sin_beta = max(-1.0, min(1.0, turn / (hi - lo) * length / 2.0))
    return math.atan(2.0 * math.tan(math.asin(sin_beta)))


def complete_neighbours(sim, ego: np.ndarray, ego_size: np.ndarray, rows: list, sizes: list, lines,
                        rng: np.random.Generator, target: int, horizon: int, dt: float,
                        inflation: float) -> tuple[int, int]:
    """Append synthetic neighbour rows (x, y, heading, speed, acceleration, steering) to ``rows`` and
    ``sizes`` until there are ``target`` (rules in the module docstring).

    Returns:
        ``(obstacles, synthetic)``: the obstacles placed on the reference lines, and all rows added.
    """
    from rift_env.sim.kinematics import VEHICLE_LENGTH, VEHICLE_WIDTH

    def free(x: float, y: float, h: float) -> bool:
        """Whether a vehicle at (x, y, h), its box grown by ``GAP``, overlaps no grown box of the rows."""
        if math.hypot(x - ego[0], y - ego[1]) < MIN_GAP_CBV:
            return False
        box = (x, y, h, VEHICLE_LENGTH + GAP[0], VEHICLE_WIDTH + GAP[1])
        return not any(py_boxes_overlap(box, (r[0], r[1], r[2], size[0] + GAP[0], size[1] + GAP[1]))
                       for r, size in zip(rows, sizes, strict=True))

    still = (float(ego[0]), float(ego[1]), float(ego[2]), ego_size[0] * inflation, ego_size[1] * inflation)

    def misses_still_cbv(row: list) -> bool:
        """Whether the row's constant-control forecast keeps off the CBV's box if the CBV stood still."""
        x, y, h, v, acc, steer = row
        for _ in range(horizon):
            x, y, h, v = py_bicycle(x, y, h, v, acc, steer, dt, VEHICLE_LENGTH)
            v = max(v, 0.0)
            if py_boxes_overlap(still, (x, y, h, VEHICLE_LENGTH * inflation, VEHICLE_WIDTH * inflation)):
                return False
        return True

    obstacles = synthetic = 0
    ahead = int(round(OBSTACLE_AHEAD))  # reference-line points are 1 m apart
    for r in np.flatnonzero(lines.mask):
        if len(rows) >= target or not lines.point_mask[r, ahead]:
            continue
        x, y, c, s = lines.points[r, ahead]
        if free(x, y, math.atan2(s, c)):
            rows.append([x, y, math.atan2(s, c), OBSTACLE_SPEED, 0.0, 0.0])
            sizes.append([VEHICLE_LENGTH, VEHICLE_WIDTH])
            obstacles += 1
            synthetic += 1
    slots = []
    for index in sim.graph.lane_indices:
        lane = sim.graph.lanes[index]
        for s in np.arange(SLOT_SPACING / 2, lane.length - 1.0, SLOT_SPACING):
            x, y = lane.position(float(s), 0.0)
            if math.hypot(x - ego[0], y - ego[1]) <= SYNTHETIC_RADIUS:
                slots.append((lane, float(s), float(x), float(y)))
    for k in rng.permutation(len(slots)):
        if len(rows) >= target:
            break
        lane, s, x, y = slots[k]
        if not free(x, y, float(lane.heading_at(s))):
            continue
        row = [x, y, float(lane.heading_at(s)), float(rng.uniform(0.0, 8.0)), float(rng.uniform(-1.0, 1.0)),
               _lane_steering(lane, s, VEHICLE_LENGTH)]
        if not misses_still_cbv(row):
            continue
        rows.append(row)
        sizes.append([VEHICLE_LENGTH, VEHICLE_WIDTH])
        synthetic += 1
    if len(rows) < target:
        raise RuntimeError(f"could place only {len(rows)} neighbours within {SYNTHETIC_RADIUS} m")
    return obstacles, synthetic


def build_scene(seed: int) -> Scene:
    """The benchmark's scene (see the module docstring)."""
    import rift_env
    from rift_env.envs.actions import trajectory_to_world
    from rift_env.sim.forward import ForwardConfig, SceneSnapshot

    env = rift_env.parallel_env(num_vehicles=NUM_VEHICLES)
    for attempt in range(20):
        obs, _ = env.reset(seed=seed + attempt)
        for _ in range(WARM_STEPS):
            if not env.agents:
                break
            obs, *_ = env.step({a: rift_env.ReferenceLineFollower()(obs[a]) for a in env.agents})
        if env.agents:
            break
    else:
        raise RuntimeError("no CBV survived the warm-up steps")
    sim = env.sim
    vid = int(sorted(env.agents)[0][len("cbv_"):])
    config = ForwardConfig(horizon=HORIZON, neighbour_radius=sim.config.observation.neighbour_radius)

    full = sim.snapshot(vid)
    dist = np.linalg.norm(full.neighbours[:, :2] - full.ego[:2], axis=1)
    in_range = np.flatnonzero(dist <= config.neighbour_radius)
    keep = in_range[np.argsort(dist[in_range], kind="stable")][:NEIGHBOURS]
    rows = full.neighbours[keep].tolist()
    sizes = full.neighbour_size[keep].tolist()
    lines = sim.reference_lines(vid)
    obstacles, synthetic = complete_neighbours(sim, full.ego, full.ego_size, rows, sizes, lines,
                                               np.random.default_rng(seed), NEIGHBOURS, config.horizon, full.dt,
                                               config.inflation)
    snapshot = SceneSnapshot(ego=full.ego.copy(), ego_size=full.ego_size.copy(), ego_yaw_rate=full.ego_yaw_rate,
                             tracking=full.tracking.copy(), neighbours=np.array(rows, dtype=np.float64),
                             neighbour_size=np.array(sizes, dtype=np.float64), dt=full.dt)

    # Candidates: 12 target speeds x 4 paths (reference lines, then swerves off line 0).
    ego_vehicle = sim.world.vehicle(vid)
    observation = sim.observe(vid)
    real_lines = [int(r) for r in np.flatnonzero(lines.mask)][:2]
    paths: list[tuple[int, float]] = [(r, 0.0) for r in real_lines]
    paths += [(0, w) for w in SWERVES[: 4 - len(paths)]]
    ramp = np.minimum(np.arange(1, TRAJECTORY_POINTS + 1) / SWERVE_POINTS, 1.0)
    ramp = ramp * ramp * (3.0 - 2.0 * ramp)  # smoothstep
    trajectories = []
    for line, swerve in paths:
        for speed in SPEEDS:
            local = rift_env.ReferenceLineFollower(target_speed=speed, line=line)(observation).astype(np.float64)
            local[:, 1] += swerve * ramp
            trajectories.append(trajectory_to_world(local, ego_vehicle.position, ego_vehicle.heading))
    trajectories = np.stack(trajectories)
    assert trajectories.shape == (N_CANDIDATES, TRAJECTORY_POINTS, 2), trajectories.shape
    return Scene(snapshot=snapshot, trajectories=trajectories, lines=lines.points, line_valid=lines.point_mask,
                 line_mask=lines.mask, drivable=sim.drivable, reward_model=sim.reward_model, config=config,
                 gains=sim.gains, seed=seed, vehicle_id=vid, real_neighbours=len(keep), real_in_range=len(in_range),
                 obstacles=obstacles, synthetic=synthetic,
                 paths=tuple(f"line {r}" if w == 0.0 else f"line {r} swerving {w:+.0f} m" for r, w in paths))


# ---------------------------------------------------------------------------------------------------
# Measurement
# ---------------------------------------------------------------------------------------------------
def forward_args(scene: Scene) -> tuple:
    """The arguments of ``forward_simulate`` (and of the oracle's ``reference_rollout``), in order."""
    return (scene.snapshot, scene.trajectories, scene.lines, scene.line_valid, scene.line_mask, scene.drivable,
            scene.reward_model, scene.config, scene.gains)


def call_forward(scene: Scene):
    from rift_env.sim.forward import forward_simulate

    return forward_simulate(*forward_args(scene))


def percentile(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q))


@dataclass(frozen=True)
class Args:
    """Speed of the forward simulation (SPEC section 7) against a plain Python loop computing the same thing."""

    calls: int | None = None
    """timed forward_simulate calls (None: 200, 30 with --quick)"""
    loop_calls: int | None = None
    """timed loop calls (None: 3, 1 with --quick)"""
    seed: int = 0
    """scene seed (env reset and synthetic neighbours)"""
    quick: bool = False
    """30 timed calls and one loop call"""
    numba_cache: bool = False
    """use numba's on-disk cache (the first call may load it instead of compiling)"""
    cpu: int = 0
    """CPU to pin the process to"""


def parse_args(argv: list[str] | None = None) -> Args:
    """Command-line arguments from the fields of :class:`Args` (their docstrings are the help)."""
    return tyro.cli(Args, args=argv)


def resolved(args: Args) -> Args:
    """``args`` with the defaults of ``--calls`` and ``--loop-calls`` filled in (they depend on ``--quick``);
    a ValueError where either is below 1."""
    args = dataclasses.replace(
        args, calls=args.calls if args.calls is not None else (30 if args.quick else 200),
        loop_calls=args.loop_calls if args.loop_calls is not None else (1 if args.quick else 3))
    if args.calls < 1 or args.loop_calls < 1:
        raise ValueError("--calls and --loop-calls must be >= 1")
    return args


def main(args: Args) -> int:
    args = resolved(args)
    pinned = "not available"
    if hasattr(os, "sched_setaffinity"):
        try:
            os.sched_setaffinity(0, {args.cpu})
            pinned = f"CPU {args.cpu}"
        except OSError as exc:
            pinned = f"failed ({exc})"
    cache_dir = None
    if not args.numba_cache:
        if "numba" in sys.modules:
            print("warning: numba already imported; the first call may use the on-disk cache", file=sys.stderr)
        cache_dir = tempfile.mkdtemp(prefix="bench_forward_sim_numba_")
        os.environ["NUMBA_CACHE_DIR"] = cache_dir
    try:
        return run(args, pinned, cache_dir)
    finally:
        if cache_dir is not None:
            shutil.rmtree(cache_dir, ignore_errors=True)


def run(args: Args, pinned: str, cache_dir: str | None) -> int:
    import numba

    from rift_env.sim import kernels

    t0 = time.perf_counter()
    scene = build_scene(args.seed)
    build_s = time.perf_counter() - t0
    snap = scene.snapshot
    near = np.linalg.norm(snap.neighbours[:, :2] - snap.ego[:2], axis=1) <= scene.config.neighbour_radius

    compiled_before = {name: len(getattr(kernels, name).signatures)
                       for name in ("nearest_lines", "forecast", "rollout", "rollout_collisions", "line_errors")}
    t0 = time.perf_counter()
    fast = call_forward(scene)
    first_ms = (time.perf_counter() - t0) * 1e3
    hits = sum(sum(getattr(kernels, name).stats.cache_hits.values()) for name in compiled_before)
    misses = sum(sum(getattr(kernels, name).stats.cache_misses.values()) for name in compiled_before)
    for _ in range(WARMUP_CALLS):
        call_forward(scene)
    times = []
    for _ in range(args.calls):
        t0 = time.perf_counter()
        call_forward(scene)
        times.append((time.perf_counter() - t0) * 1e3)

    slow = reference_rollout(*forward_args(scene))
    agree, report = compare(fast, slow)
    loop_times = []
    for _ in range(args.loop_calls):
        t0 = time.perf_counter()
        reference_rollout(*forward_args(scene))
        loop_times.append((time.perf_counter() - t0) * 1e3)

    median, p90 = statistics.median(times), percentile(times, 90)
    loop_ms = statistics.median(loop_times)
    speedup = loop_ms / median
    g_count = len(scene.trajectories)
    collide = int(np.sum(fast.collision.any(axis=1)))
    offroad = int(np.sum(fast.offroad.any(axis=1)))

    print("# Forward simulation benchmark\n")
    print(f"Python {platform.python_version()}, numpy {np.__version__}, numba {numba.__version__}, "
          f"{platform.machine()}, {os.cpu_count()} CPUs; pinned: {pinned}; "
          f"NUMBA_NUM_THREADS={os.environ['NUMBA_NUM_THREADS']}, OMP_NUM_THREADS={os.environ['OMP_NUM_THREADS']}")
    print(f"Scene: seed {scene.seed}, CBV {scene.vehicle_id} (after {WARM_STEPS} closed-loop steps), speed "
          f"{snap.ego[3]:.2f} m/s; {int(near.sum())} neighbours simulated within {scene.config.neighbour_radius:g} m: "
          f"{scene.real_neighbours} real (of {scene.real_in_range} in range) + {scene.synthetic} synthetic "
          f"({scene.obstacles} obstacles on the reference lines); {int(scene.line_mask.sum())} reference lines; "
          f"built in {build_s:.1f} s")
    print(f"Candidates: G = {g_count} ({len(SPEEDS)} target speeds x paths: {', '.join(scene.paths)}), "
          f"T = {scene.trajectories.shape[1]}, horizon H = {scene.config.horizon}; "
          f"{collide} candidates collide, {offroad} go off-road, "
          f"{int(np.sum(~fast.collision.any(axis=1) & ~fast.offroad.any(axis=1)))} do neither")
    first_kind = ("compiled into a fresh cache" if cache_dir is not None else
                  f"numba on-disk cache: {hits} loaded, {misses} compiled")
    print(f"First call: {first_ms:.0f} ms ({first_kind}; kernels already compiled in this process before it: "
          f"{sum(1 for n in compiled_before.values() if n)})")
    print("\nCheck, forward_simulate against the Python loop:")
    print("\n".join(report))
    print(f"  => {'agree' if agree else 'DISAGREE'}")
    if collide == 0 or offroad == 0 or collide == g_count:
        print("  warning: the candidates do not exercise collisions and off-road steps as intended")

    print("\n| G x H, neighbours | forward_simulate ms/call (median) | p90 | first call | "
          "Python loop ms/call | speed-up |")
    print("|---|---:|---:|---:|---:|---:|")
    print(f"| {g_count} x {scene.config.horizon}, {int(near.sum())} | {median:.2f} | {p90:.2f} | {first_ms:.0f} | "
          f"{loop_ms:.0f} | {speedup:.0f}x |")
    print(f"\n{args.calls} timed calls after {WARMUP_CALLS + 1} untimed ones (min {min(times):.2f}, "
          f"max {max(times):.2f} ms); loop timed {args.loop_calls} time(s): "
          f"{', '.join(f'{t:.0f}' for t in loop_times)} ms.")

    failures = []
    if not agree:
        failures.append("forward_simulate disagrees with the Python loop")
    if median > MAX_MS:
        failures.append(f"median {median:.2f} ms per call > {MAX_MS} ms")
    if speedup < MIN_SPEEDUP:
        failures.append(f"speed-up {speedup:.1f}x < {MIN_SPEEDUP:.0f}x")
    print(f"\nRequirements (median <= {MAX_MS:g} ms, speed-up >= {MIN_SPEEDUP:g}x, agreement): "
          + ("met" if not failures else "FAILED: " + "; ".join(failures)))
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main(parse_args()))
