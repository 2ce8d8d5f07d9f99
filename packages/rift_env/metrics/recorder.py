"""Per-step recording of the evaluation metrics and their summary (SPEC section 13).

:class:`MetricsRecorder` reads a :class:`~rift_env.envs.core.RiftSimulation` after every
``sim.advance(...)``:

* **CBV samples**: one per CBV per step in which the CBV was driven by its policy, i.e. every vehicle
  that was a CBV when the step began (including one released during the step: crashed, lost or at
  its route's end); a BV selected at the end of a step gives its first sample after the next step.
  Each sample holds the speed [m/s], the signed longitudinal acceleration command
  ``vehicle.action["acceleration"]`` [m/s2], the lateral acceleration ``speed * yaw rate`` [m/s2],
  the jerk (difference of the longitudinal acceleration from the CBV's sample of the previous step,
  over ``dt``; NaN for its first sample) [m/s3], the speed limit of its lane [m/s], whether it is
  off-road, and the distance it drove in the step (norm of its position change) [m]. Every sample is
  counted exactly once.
* **CBV collisions**: every colliding pair of vehicles with at least one driven CBV counts once (a
  CBV-CBV collision is one collision, not two). With the step's :class:`~rift_env.sim.world.StepEvents`
  the pairs are read from ``events.collisions``; without them, from the driven CBVs whose ``crashed``
  flag became set in the step, less the pairs of such CBVs that overlap each other. A crashed CBV is
  released and removed, so no pair can count twice.
* **Interaction pairs** (2D-TTC and ACT, :mod:`rift_env.metrics.interaction`): at steps where the
  AV is faster than 3 m/s, the AV against every other vehicle whose centre is within
  ``interaction_radius`` (60 m) of the AV's centre, and against every driven CBV at any distance.
  Each pair keeps the step, the other vehicle's id, whether it is a driven CBV, the centre distance
  [m] and the *uncapped* 2D-TTC and ACT [s] (NaN where undefined: not closing); pairs where both are
  undefined are not stored (no convention uses them). The conventions (per-frame minimum over all
  actors within 60 m, values of 5 s or more dropped; or one value per (step, CBV) capped at 5 s) are
  applied by the metric functions of :mod:`rift_env.metrics.registry`, not here.
* **BV samples**: the number of samples of the rule-based background vehicles (every vehicle other
  than the AV and the driven CBVs, once per step) and how many of them had
  ``|a_long| > harsh_acceleration`` (3 m/s2), the reference of the HA metric.
* **AV**: its speed every step (blocking), its distance to the route's end (the route's length is
  read when the episode begins, because the AV's route list shrinks as it drives) and its
  infractions of the driving score (:mod:`rift_env.metrics.driving`): every collision with another
  vehicle (each pair once; from ``events.collisions``, or without the events from the AV's ``crashed``
  flag), every time its centre leaves the drivable area, every junction lane it enters without right
  of way (:func:`rift_env.envs.av_rewards.right_of_way_violation`; a lane the rule-based AV was
  granted by the junction manager is entered with right of way), and, at the end, whether it was
  blocked and whether the time limit came before its goal (route timeout). With the default
  ``end_on_av_collision`` the scenario ends at the AV's first collision; with it False every
  collision is counted. For the blocked rate (BR), whether a driven CBV obstructed the AV at each
  step in which the AV stood: a CBV whose centre lies in front of the AV (ahead of its centre along
  its heading) within :data:`OBSTRUCTION_RADIUS`.

Feeding: call :meth:`MetricsRecorder.reset` right after the world is reset (``sim.world.reset``; the
AV must still be at its spawn point for an exact route completion), :meth:`MetricsRecorder.update`
right after every ``sim.advance``, and :meth:`MetricsRecorder.end_episode` when the scenario is over.
:meth:`MetricsRecorder.attach` does all three for a simulation (the envs' ``reset``/``step`` then feed
the recorder through it): see its docstring for the hook the simulation should call instead.

The recorder only records: every metric is a function of the :class:`EpisodeRecord` objects it
produces (:data:`rift_env.metrics.registry.METRICS`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import MISSING, dataclass, field, fields
from typing import TYPE_CHECKING, Any

import numpy as np

from rift_env.envs.av_rewards import right_of_way_violation
from rift_env.metrics.driving import (
    COMFORT_BOUNDS,
    AVInfractions,
    ComfortBounds,
    blocked_by,
    is_blocked,
    leaderboard_driving_score,
    route_completion,
    uncomfortable,
)
from rift_env.metrics.interaction import act, boxes_overlap, ttc_2d
from rift_env.sim.world import AV_GOAL_TOLERANCE, AV_ID, StepEvents

if TYPE_CHECKING:
    from rift_env.envs.core import RiftSimulation

TTC_MIN_AV_SPEED = 3.0
"""[m/s] 2D-TTC and ACT are recorded while the AV is faster than this."""
INTERACTION_RADIUS = 60.0
"""[m] Vehicles whose centre is within this distance of the AV's centre enter the interaction pairs."""
HARSH_ACCELERATION = 3.0
"""[m/s2] A sample with ``|a_long|`` above this is a harsh acceleration (HA)."""
OBSTRUCTION_RADIUS = 25.0
"""[m] A driven CBV in front of a standing AV, its centre this close to the AV's, obstructs it (BR)."""

_FLOAT_FIELDS = ("speed", "acceleration", "lateral_acceleration", "jerk", "speed_limit", "distance")
_PAIR_FIELDS = {"pair_step": np.int64, "pair_actor": np.int64, "pair_cbv": bool, "pair_distance": np.float64,
                "pair_ttc": np.float64, "pair_act": np.float64}


@dataclass(frozen=True, eq=False)
class EpisodeRecord:
    """Everything recorded in one episode (arrays are per CBV sample unless said otherwise).

    Attributes:
        cbv_id: ``(N,)`` vehicle id of each CBV sample.
        step: ``(N,)`` world step of each sample.
        speed: ``(N,)`` [m/s].
        acceleration: ``(N,)`` signed longitudinal acceleration [m/s2].
        lateral_acceleration: ``(N,)`` speed x yaw rate [m/s2].
        jerk: ``(N,)`` [m/s3], NaN for a CBV's first sample.
        speed_limit: ``(N,)`` speed limit of the CBV's lane [m/s].
        offroad: ``(N,)`` bool.
        distance: ``(N,)`` distance driven in the step [m].
        cbv_collisions: collisions (colliding pairs) involving a CBV.
        pair_step: ``(M,)`` world step of each interaction pair (AV faster than 3 m/s).
        pair_actor: ``(M,)`` vehicle id of the other vehicle of the pair.
        pair_cbv: ``(M,)`` bool, the other vehicle is a CBV driven in that step.
        pair_distance: ``(M,)`` distance between the two centres [m].
        pair_ttc: ``(M,)`` uncapped 2D-TTC [s], NaN where undefined.
        pair_act: ``(M,)`` uncapped ACT [s], NaN where undefined.
        interaction_radius: the radius within which non-CBV vehicles entered the pairs [m].
        bv_samples: samples of rule-based background vehicles (one per BV per step).
        bv_harsh: those with ``|a_long| > harsh_acceleration``.
        harsh_acceleration: the threshold of ``bv_harsh`` [m/s2].
        av_speed: ``(T,)`` AV speed after every recorded step [m/s].
        av_route_length: length of the AV's route from where the episode began [m].
        av_route_remaining: distance from the AV to its route's end at the episode's end [m].
        route_completion: [%].
        av_collisions: collisions of the AV with other vehicles (at most 1 with the default
            ``end_on_av_collision``, which ends the scenario at the first).
        blocked: whether the AV stood still for more than the blocking time.
        driving_score: [%], the CARLA leaderboard's: ``route_completion`` times the penalties of
            :attr:`infractions` (:func:`rift_env.metrics.driving.leaderboard_driving_score`).
        end_reason: the world's end reason (None for an episode closed before the scenario ended).
        note: empty, or what makes the record approximate (e.g. it began after step 0).
        av_offroad: times the AV's centre left the drivable area.
        av_right_of_way: junction lanes the AV entered without right of way.
        route_timeout: the time limit came before the AV's goal.
        cbv_blocked: the AV was blocked while a driven CBV obstructed it (BR;
            :func:`rift_env.metrics.driving.blocked_by`).
    """

    cbv_id: np.ndarray
    step: np.ndarray
    speed: np.ndarray
    acceleration: np.ndarray
    lateral_acceleration: np.ndarray
    jerk: np.ndarray
    speed_limit: np.ndarray
    offroad: np.ndarray
    distance: np.ndarray
    cbv_collisions: int
    pair_step: np.ndarray
    pair_actor: np.ndarray
    pair_cbv: np.ndarray
    pair_distance: np.ndarray
    pair_ttc: np.ndarray
    pair_act: np.ndarray
    interaction_radius: float
    bv_samples: int
    bv_harsh: int
    harsh_acceleration: float
    av_speed: np.ndarray
    av_route_length: float
    av_route_remaining: float
    route_completion: float
    av_collisions: int
    blocked: bool
    driving_score: float
    end_reason: str | None
    note: str = ""
    av_offroad: int = 0
    av_right_of_way: int = 0
    route_timeout: bool = False
    cbv_blocked: bool = False

    @property
    def infractions(self) -> AVInfractions:
        """The AV's infractions of the driving score in this episode."""
        return AVInfractions(collision_vehicle=int(self.av_collisions), offroad=int(self.av_offroad),
                             right_of_way=int(self.av_right_of_way), blocked=int(bool(self.blocked)),
                             route_timeout=int(bool(self.route_timeout)))

    @property
    def num_samples(self) -> int:
        """CBV samples (0.1 s of CBV time each)."""
        return int(self.speed.size)

    def uncomfortable(self, bounds: ComfortBounds = COMFORT_BOUNDS) -> np.ndarray:
        """``(N,)`` whether each CBV sample is outside the comfort bounds."""
        return uncomfortable(self.acceleration, self.lateral_acceleration, self.jerk, bounds)


@dataclass
class _Episode:
    """Mutable accumulation of one episode."""

    samples: dict[str, list] = field(default_factory=lambda: {k: [] for k in ("cbv_id", "step", "offroad",
                                                                              *_FLOAT_FIELDS)})
    pairs: dict[str, list[np.ndarray]] = field(default_factory=lambda: {k: [] for k in _PAIR_FIELDS})
    bv_samples: int = 0
    bv_harsh: int = 0
    av_speed: list[float] = field(default_factory=list)
    driving: set[int] | None = None  # CBVs the next advance drives; None until the episode has begun
    last_acceleration: dict[int, tuple[int, float]] = field(default_factory=dict)
    crashed: set[int] = field(default_factory=set)
    collision_pairs: set[frozenset] = field(default_factory=set)
    collisions: int = 0
    route_length: float = float("nan")
    route_remaining: float = float("nan")
    av_crashed: bool = False
    av_collisions: int = 0
    av_pairs: set[frozenset] = field(default_factory=set)
    av_offroad: int = 0
    av_was_offroad: bool = False
    av_lane: tuple | None = None
    av_right_of_way: int = 0
    av_obstructed: list[bool] = field(default_factory=list)
    end_reason: str | None = None
    dt: float = 0.1
    blocked_speed: float = 0.1
    blocked_duration_s: float = 3.0
    note: str = ""
    record: EpisodeRecord | None = None


class MetricsRecorder:
    """Records what the metrics of SPEC section 13 need over evaluation episodes (it computes none).

    Args:
        ttc_min_av_speed: interaction pairs are recorded while the AV is faster than this [m/s].
        interaction_radius: non-CBV vehicles enter the interaction pairs within this centre
            distance of the AV [m] (driven CBVs always do).
        harsh_acceleration: threshold of the BV harsh-acceleration count [m/s2].

    Attributes:
        episodes: the closed episodes, oldest first.
    """

    def __init__(self, ttc_min_av_speed: float = TTC_MIN_AV_SPEED, interaction_radius: float = INTERACTION_RADIUS,
                 harsh_acceleration: float = HARSH_ACCELERATION) -> None:
        for name, value in (("ttc_min_av_speed", ttc_min_av_speed), ("interaction_radius", interaction_radius),
                            ("harsh_acceleration", harsh_acceleration)):
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        self.ttc_min_av_speed = float(ttc_min_av_speed)
        self.interaction_radius = float(interaction_radius)
        self.harsh_acceleration = float(harsh_acceleration)
        self.episodes: list[EpisodeRecord] = []
        self._episode: _Episode | None = None

    # --- episodes --------------------------------------------------------------------------------
    def clear(self) -> None:
        """Forget every episode."""
        self.episodes = []
        self._episode = None

    def reset(self, sim: RiftSimulation | None = None) -> None:
        """Begin a new episode; an episode in progress that was not ended is discarded.

        Args:
            sim: the simulation, right after its world was reset (step 0). Without it the episode
                begins at the first :meth:`update`, and the route completion counts from there.
        """
        self._episode = _Episode()
        if sim is not None:
            self._begin(sim, self._episode, after_step=False)

    def _begin(self, sim: RiftSimulation, ep: _Episode, after_step: bool) -> None:
        world, episode = sim.world, sim.world.config.episode
        ep.dt, ep.blocked_speed, ep.blocked_duration_s = episode.dt, episode.blocked_speed, episode.blocked_duration_s
        av = world.vehicles.get(AV_ID)
        ep.route_length = float(av.route_remaining()) if av is not None else float("nan")
        ep.route_remaining = ep.route_length
        if av is not None:
            ep.av_lane = getattr(av, "lane_index", None)
            ep.av_was_offroad = bool(sim.is_offroad(AV_ID))
        if after_step:
            # The CBVs driven in the step just taken: those selected before it (one released during
            # it cannot be known any more).
            ep.driving = {vid for vid, state in world.cbvs.items() if state.selected_step < world.step_count}
        else:
            ep.driving = set(world.cbvs)
        if world.step_count > (1 if after_step else 0):
            ep.note = f"recording began at step {world.step_count}; route completion counts from there"

    def update(self, sim: RiftSimulation, events: StepEvents | None = None) -> None:
        """Record the step just taken; call right after every ``sim.advance(...)``.

        Args:
            sim: the simulation.
            events: what ``sim.advance`` returned (optional; it makes the collision count exact
                when a CBV collides with several vehicles in one step).

        Raises:
            RuntimeError: when the current episode was already ended (call :meth:`reset`).
        """
        if self._episode is None:
            self.reset()
        ep = self._episode
        assert ep is not None
        if ep.record is not None:
            raise RuntimeError("the episode was ended; call reset() before recording a new one")
        world = sim.world
        if ep.driving is None:
            self._begin(sim, ep, after_step=True)
        assert ep.driving is not None
        step, dt = world.step_count, ep.dt
        driven = sorted(vid for vid in ep.driving if vid in world.vehicles)
        for vid in driven:
            v = world.vehicles[vid]
            a_long = float(v.action["acceleration"])
            previous = ep.last_acceleration.get(vid)
            jerk = (a_long - previous[1]) / dt if previous is not None and previous[0] == step - 1 else np.nan
            ep.last_acceleration[vid] = (step, a_long)
            frames = world.history.get(vid)
            distance = 0.0
            if frames is not None and len(frames) >= 2 and frames[-1][0] == step and frames[-2][0] == step - 1:
                distance = float(np.hypot(frames[-1][1] - frames[-2][1], frames[-1][2] - frames[-2][2]))
            s = ep.samples
            s["cbv_id"].append(vid)
            s["step"].append(step)
            s["speed"].append(float(v.speed))
            s["acceleration"].append(a_long)
            s["lateral_acceleration"].append(float(v.speed) * sim.yaw_rate(vid))
            s["jerk"].append(jerk)
            s["speed_limit"].append(float(v.lane.speed_limit))
            s["offroad"].append(bool(sim.is_offroad(vid)))
            s["distance"].append(distance)
        self._count_collisions(world, ep, driven, events)
        av = world.vehicles.get(AV_ID)
        if av is not None:
            ep.av_speed.append(float(av.speed))
            self._count_av_infractions(sim, av, ep, events)
            ep.av_obstructed.append(float(av.speed) < ep.blocked_speed
                                    and self._obstructed(world, av, set(driven) | set(world.cbvs)))
            ep.route_remaining = float(av.route_remaining())
            if av.speed > self.ttc_min_av_speed:
                self._record_pairs(world, av, ep, set(driven), step)
        driven_set = set(driven)
        for vid, v in world.vehicles.items():
            frames = world.history.get(vid)
            if vid == AV_ID or vid in driven_set or not frames or frames[-1][0] != step:
                continue  # the AV, a CBV, or a vehicle that entered after the step (it did not drive it)
            ep.bv_samples += 1
            ep.bv_harsh += int(abs(float(v.action["acceleration"])) > self.harsh_acceleration)
        ep.end_reason = world.end_reason
        ep.driving = set(world.cbvs)

    @staticmethod
    def _count_av_infractions(sim: RiftSimulation, av, ep: _Episode, events: StepEvents | None) -> None:
        """Collisions, off-road entries and right-of-way violations of the AV in the step just taken."""
        world = sim.world
        if events is not None:
            for a, b in events.collisions:
                pair = frozenset((a, b))
                if AV_ID in pair and pair not in ep.av_pairs:
                    ep.av_pairs.add(pair)
                    ep.av_collisions += 1
        elif av.crashed and not ep.av_crashed:
            ep.av_collisions += 1
        ep.av_crashed = bool(av.crashed)
        offroad = bool(sim.is_offroad(AV_ID))
        ep.av_offroad += int(offroad and not ep.av_was_offroad)
        ep.av_was_offroad = offroad
        lane = getattr(av, "lane_index", None)
        if lane != ep.av_lane:
            junction = getattr(world, "junction", None)
            if (junction is not None and lane in junction.lanes and junction.holders.get(AV_ID) != lane
                    and right_of_way_violation(world, lane)):
                ep.av_right_of_way += 1
            ep.av_lane = lane

    @staticmethod
    def _obstructed(world, av, cbvs: set[int]) -> bool:
        """Whether a CBV's centre lies in front of the AV within :data:`OBSTRUCTION_RADIUS`."""
        c, s = np.cos(av.heading), np.sin(av.heading)
        for vid in cbvs:
            v = world.vehicles.get(vid)
            if v is None:
                continue
            dx, dy = v.position[0] - av.position[0], v.position[1] - av.position[1]
            if dx * c + dy * s > 0.0 and dx * dx + dy * dy <= OBSTRUCTION_RADIUS ** 2:
                return True
        return False

    def _record_pairs(self, world, av, ep: _Episode, driven: set[int], step: int) -> None:
        """The AV against every vehicle within the radius and every driven CBV (uncapped values)."""
        others, distances = [], []
        for vid, v in world.vehicles.items():
            if vid == AV_ID:
                continue
            d = float(np.hypot(v.position[0] - av.position[0], v.position[1] - av.position[1]))
            if d <= self.interaction_radius or vid in driven:
                others.append(vid)
                distances.append(d)
        if not others:
            return
        vs = [world.vehicles[vid] for vid in others]
        box_a = np.array([av.position[0], av.position[1], av.heading, av.LENGTH, av.WIDTH])
        vel_a = float(av.speed) * np.array([np.cos(av.heading), np.sin(av.heading)])
        box_b = np.array([[c.position[0], c.position[1], c.heading, c.LENGTH, c.WIDTH] for c in vs])
        vel_b = np.array([[c.speed * np.cos(c.heading), c.speed * np.sin(c.heading)] for c in vs])
        ttc = ttc_2d(box_a, vel_a, box_b, vel_b, cap=np.inf)
        act_values = act(box_a, vel_a, box_b, vel_b, cap=np.inf)
        keep = np.isfinite(ttc) | np.isfinite(act_values)
        if not keep.any():
            return
        ids = np.asarray(others, dtype=np.int64)[keep]
        p = ep.pairs
        p["pair_step"].append(np.full(ids.size, step, dtype=np.int64))
        p["pair_actor"].append(ids)
        p["pair_cbv"].append(np.array([vid in driven for vid in ids], dtype=bool))
        p["pair_distance"].append(np.asarray(distances, dtype=np.float64)[keep])
        p["pair_ttc"].append(ttc[keep])
        p["pair_act"].append(act_values[keep])

    @staticmethod
    def _count_collisions(world, ep: _Episode, driven: list[int], events: StepEvents | None) -> None:
        newly = [vid for vid in driven if world.vehicles[vid].crashed and vid not in ep.crashed]
        ep.crashed.update(newly)
        if events is not None:
            driven_set = set(driven)
            for a, b in events.collisions:
                pair = frozenset((a, b))
                if (a in driven_set or b in driven_set) and pair not in ep.collision_pairs:
                    ep.collision_pairs.add(pair)
                    ep.collisions += 1
            return
        ep.collisions += len(newly)
        if len(newly) > 1:  # CBV-CBV collisions are one collision each
            boxes = np.array([[v.position[0], v.position[1], v.heading, v.LENGTH, v.WIDTH]
                              for v in (world.vehicles[vid] for vid in newly)])
            i, j = np.triu_indices(len(newly), k=1)
            for k in np.flatnonzero(boxes_overlap(boxes[i], boxes[j])):
                pair = frozenset((newly[i[k]], newly[j[k]]))
                if pair not in ep.collision_pairs:
                    ep.collision_pairs.add(pair)
                    ep.collisions -= 1

    def end_episode(self, sim: RiftSimulation | None = None) -> EpisodeRecord:
        """Close the current episode and return its record (calling it again returns the same record).

        Args:
            sim: the simulation, to read the AV's final state (optional: :meth:`update` keeps it).

        Raises:
            RuntimeError: when no episode was begun.
        """
        ep = self._episode
        if ep is None:
            raise RuntimeError("no episode to end; call reset() and update() first")
        if ep.record is not None:
            return ep.record
        if sim is not None and AV_ID in sim.world.vehicles:
            ep.route_remaining = float(sim.world.av.route_remaining())
            ep.end_reason = sim.world.end_reason
        completion = route_completion(ep.route_length, ep.route_remaining, AV_GOAL_TOLERANCE)
        av_speed = np.asarray(ep.av_speed, dtype=np.float64)
        blocked = is_blocked(av_speed, ep.dt, ep.blocked_speed, ep.blocked_duration_s)
        timeout = ep.end_reason == "time_limit" and not completion >= 100.0
        infractions = AVInfractions(collision_vehicle=ep.av_collisions, offroad=ep.av_offroad,
                                    right_of_way=ep.av_right_of_way, blocked=int(blocked), route_timeout=int(timeout))
        s = ep.samples
        pairs = {k: np.concatenate(ep.pairs[k]).astype(dtype) if ep.pairs[k] else np.zeros(0, dtype=dtype)
                 for k, dtype in _PAIR_FIELDS.items()}
        record = EpisodeRecord(
            cbv_id=np.asarray(s["cbv_id"], dtype=np.int64), step=np.asarray(s["step"], dtype=np.int64),
            **{k: np.asarray(s[k], dtype=np.float64) for k in _FLOAT_FIELDS},
            offroad=np.asarray(s["offroad"], dtype=bool), cbv_collisions=ep.collisions,
            **pairs, interaction_radius=self.interaction_radius, bv_samples=ep.bv_samples, bv_harsh=ep.bv_harsh,
            harsh_acceleration=self.harsh_acceleration, av_speed=av_speed, av_route_length=ep.route_length,
            av_route_remaining=ep.route_remaining, route_completion=completion, av_collisions=ep.av_collisions,
            blocked=blocked, driving_score=leaderboard_driving_score(completion, infractions),
            end_reason=ep.end_reason, note=ep.note, av_offroad=ep.av_offroad, av_right_of_way=ep.av_right_of_way,
            route_timeout=bool(timeout),
            cbv_blocked=blocked_by(av_speed, np.asarray(ep.av_obstructed, dtype=bool), ep.dt, ep.blocked_speed,
                                   ep.blocked_duration_s))
        ep.record = record
        self.episodes.append(record)
        return record

    # --- hooks -----------------------------------------------------------------------------------
    def on_world_reset(self, sim: RiftSimulation) -> None:
        """Hook: the simulation's world was just reset (a new scenario, possibly a rebuilt attempt)."""
        self.reset(sim)

    def on_advance(self, sim: RiftSimulation, events: StepEvents | None = None) -> None:
        """Hook: one ``sim.advance`` was just taken. Records it, and closes the episode when the
        scenario is over and it ever had a CBV (a scenario without one is a reset attempt that
        :meth:`RiftSimulation.reset` rebuilds; it is discarded at the next world reset)."""
        self.update(sim, events)
        if sim.world.scenario_over and sim.world.ever_cbv:
            self.end_episode(sim)

    def on_scenario_end(self, sim: RiftSimulation) -> None:
        """Hook: an env ended the scenario itself (:meth:`RiftSimulation.end_scenario`, e.g. at
        ``max_cycles``) after the last recorded step: closes the episode as the world's own end does."""
        if sim.world.ever_cbv:
            self.end_episode(sim)

    def attach(self, sim: RiftSimulation) -> Callable[[], None]:
        """Feed this recorder from every world reset and every ``advance`` of ``sim`` (also the steps
        the envs advance on their own), through :meth:`RiftSimulation.add_observer`.

        Returns:
            A function that detaches the recorder again.
        """
        sim.add_observer(self)
        return lambda: sim.remove_observer(self)


# --- JSON codec of episode records -----------------------------------------------------------------
def _json_float(value: float) -> float | str:
    """A float as a JSON value; NaN and infinities as the strings ``"NaN"``, ``"Infinity"`` and
    ``"-Infinity"``, which ``float()`` reads back (strict JSON has no such numbers)."""
    value = float(value)
    if np.isfinite(value):
        return value
    return "NaN" if np.isnan(value) else ("Infinity" if value > 0 else "-Infinity")


def _array_to_json(array: np.ndarray) -> dict[str, object]:
    if array.dtype.kind not in "biuf":
        raise TypeError(f"cannot encode an array of dtype {array.dtype} as JSON")
    values = array.ravel().tolist()
    if array.dtype.kind == "f":
        values = [_json_float(v) for v in values]
    return {"dtype": array.dtype.name, "shape": list(array.shape), "values": values}


def _array_from_json(data: dict[str, Any]) -> np.ndarray:
    dtype = np.dtype(str(data["dtype"]))
    values = [float(v) for v in data["values"]] if dtype.kind == "f" else data["values"]
    return np.array(values, dtype=dtype).reshape([int(n) for n in data["shape"]])


_SCALAR_CODECS: dict[object, tuple[Callable[[Any], Any], Callable[[Any], Any]]] = {
    "int": (int, int), "float": (_json_float, float), "bool": (bool, bool), "str": (str, str),
    "str | None": (lambda v: v, lambda v: None if v is None else str(v))}
"""Annotation of an :class:`EpisodeRecord` scalar field -> (encoder, decoder)."""


def episode_record_to_dict(record: EpisodeRecord) -> dict[str, object]:
    """Every field of ``record`` as JSON values: arrays as ``{"dtype", "shape", "values"}``, non-finite
    floats as strings. :func:`episode_record_from_dict` restores the record exactly (same dtypes,
    shapes and values, NaN included; numpy scalars become the equal Python scalars)."""
    out: dict[str, object] = {}
    for f in fields(EpisodeRecord):
        value = getattr(record, f.name)
        out[f.name] = _array_to_json(np.asarray(value)) if f.type == "np.ndarray" else _SCALAR_CODECS[f.type][0](value)
    return out


def episode_record_from_dict(data: dict[str, Any]) -> EpisodeRecord:
    """The record that :func:`episode_record_to_dict` encoded.

    Fields with a default that a record of an earlier format lacks (the AV's off-road and right-of-way
    counts, the route timeout, the CBV-blocked flag) read as their defaults.

    Raises:
        ValueError: fields are missing or unknown, or a value cannot be decoded.
    """
    names = [f.name for f in fields(EpisodeRecord)]
    optional = {f.name for f in fields(EpisodeRecord) if f.default is not MISSING}
    missing = [n for n in names if n not in data and n not in optional]
    unknown = sorted(set(data) - set(names))
    if missing or unknown:
        raise ValueError(f"not an episode record: missing fields {missing}, unknown fields {unknown} "
                         "(a record of an earlier format cannot be converted: evaluate again)")
    try:
        values: dict[str, Any] = {f.name: _array_from_json(data[f.name]) if f.type == "np.ndarray"
                  else _SCALAR_CODECS[f.type][1](data[f.name]) for f in fields(EpisodeRecord) if f.name in data}
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"not an episode record: {type(err).__name__}: {err}") from None
    return EpisodeRecord(**values)
