"""Versioned AV route sets: :class:`BenchmarkRoute`, :class:`RouteSet` and their JSON files.

A route is one scenario instance of the benchmark: the scenario, the seed of its reset, the AV's route
that this seed gives (its lanes as ``(from node, to node, lane)`` ids and its start on the first lane),
the traffic density (``num_vehicles``) and the time limit (``episode_duration_s``). The route is not
imposed on the simulator: the seed reproduces it, because ``World.reset(seed)`` draws the AV's route
first (``Scenario.av_route(numpy.random.default_rng(seed))``) and the set only holds seeds whose reset
selects the first CBV at the first attempt (so ``RiftSimulation.reset`` never rebuilds the scenario
from a derived seed). :meth:`BenchmarkRoute.check` verifies it against a built scenario.

A :class:`RouteSet` is a tuple of routes with a name; :meth:`RouteSet.digest` is the SHA-256 of its
canonical JSON (keys sorted, no whitespace), which tests pin so that a set can never change silently.

This module does not import torch.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

ROUTE_SET_FORMAT = "rift-route-set/1"


@dataclass(frozen=True)
class BenchmarkRoute:
    """One AV route of a benchmark (see the module docstring).

    Attributes:
        route_id: unique name in its set, e.g. ``"intersection-07"``.
        scenario: a registered scenario name.
        seed: the reset seed that gives this route.
        lanes: the AV's lane route, ``(from node, to node, lane index)`` each; the last is its goal lane.
        start_s: the AV's start on ``lanes[0]`` [m].
        num_vehicles: background vehicles on the road (traffic density).
        time_limit_s: the episode's time limit (``episode_duration_s``) [s].
    """

    route_id: str
    scenario: str
    seed: int
    lanes: tuple[tuple[str, str, int], ...]
    start_s: float
    num_vehicles: int
    time_limit_s: float

    def __post_init__(self) -> None:
        if not isinstance(self.route_id, str) or not self.route_id:
            raise ValueError(f"route_id must be a non-empty string, got {self.route_id!r}")
        if not isinstance(self.scenario, str) or not self.scenario:
            raise ValueError(f"scenario must be a scenario name, got {self.scenario!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or not 0 <= self.seed < 2**63:
            raise ValueError(f"seed must be an int in [0, 2**63), got {self.seed!r}")
        lanes = tuple((str(a), str(b), int(k)) for a, b, k in self.lanes)
        if not lanes:
            raise ValueError("a route needs at least one lane")
        object.__setattr__(self, "lanes", lanes)
        object.__setattr__(self, "seed", int(self.seed))
        if not (math.isfinite(self.start_s) and self.start_s >= 0.0):
            raise ValueError(f"start_s must be a finite number >= 0, got {self.start_s!r}")
        if isinstance(self.num_vehicles, bool) or not isinstance(self.num_vehicles, (int, np.integer)) or \
                self.num_vehicles < 1:
            raise ValueError(f"num_vehicles must be an int >= 1, got {self.num_vehicles!r}")
        object.__setattr__(self, "num_vehicles", int(self.num_vehicles))
        if not (math.isfinite(self.time_limit_s) and self.time_limit_s > 0.0):
            raise ValueError(f"time_limit_s must be a finite number > 0, got {self.time_limit_s!r}")
        object.__setattr__(self, "start_s", float(self.start_s))
        object.__setattr__(self, "time_limit_s", float(self.time_limit_s))

    def env_overrides(self) -> dict[str, Any]:
        """The env settings of this route (``rift_env.parallel_env(scenario=..., **overrides)``)."""
        return {"num_vehicles": self.num_vehicles, "episode_duration_s": self.time_limit_s}

    def length(self, graph) -> float:
        """The route's length from the AV's start [m] (what ``MetricsRecorder`` records as
        ``av_route_length``), on the scenario's lane graph ``graph``."""
        return float(sum(graph.lengths[lane] for lane in self.lanes) - self.start_s)

    def check(self, scenario) -> None:
        """Raise :class:`ValueError` unless the built ``scenario`` (a :class:`rift_env.scenario.Scenario`)
        draws this route from this seed, as ``World.reset`` does."""
        drawn = scenario.av_route(np.random.default_rng(self.seed))
        if tuple(drawn.lanes) != self.lanes or abs(drawn.s - self.start_s) > 1e-9:
            raise ValueError(f"route {self.route_id}: seed {self.seed} of scenario {self.scenario!r} gives the AV route "
                             f"{list(drawn.lanes)} from s = {drawn.s}, not {list(self.lanes)} from s = {self.start_s}")

    def to_dict(self) -> dict[str, Any]:
        """The route as a JSON-ready dict (what :meth:`from_dict` reads)."""
        return {"route_id": self.route_id, "scenario": self.scenario, "seed": self.seed,
                "lanes": [list(lane) for lane in self.lanes], "start_s": self.start_s,
                "num_vehicles": self.num_vehicles, "time_limit_s": self.time_limit_s}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> BenchmarkRoute:
        """The route that :meth:`to_dict` wrote.

        Raises:
            ValueError: missing or unknown fields, or invalid values.
        """
        names = ("route_id", "scenario", "seed", "lanes", "start_s", "num_vehicles", "time_limit_s")
        missing, unknown = [n for n in names if n not in data], sorted(set(data) - set(names))
        if missing or unknown:
            raise ValueError(f"not a benchmark route: missing fields {missing}, unknown fields {unknown}")
        return cls(route_id=data["route_id"], scenario=data["scenario"], seed=data["seed"],
                   lanes=tuple(tuple(lane) for lane in data["lanes"]), start_s=data["start_s"],
                   num_vehicles=data["num_vehicles"], time_limit_s=data["time_limit_s"])


@dataclass(frozen=True)
class RouteSet:
    """A named, ordered set of routes (see the module docstring).

    Attributes:
        name: e.g. ``"ROUTES_V1"``.
        routes: the routes; ids and (scenario, seed) pairs are unique.
        description: how the set was made.
    """

    name: str
    routes: tuple[BenchmarkRoute, ...]
    description: str = ""

    def __post_init__(self) -> None:
        routes = tuple(self.routes)
        object.__setattr__(self, "routes", routes)
        ids = [r.route_id for r in routes]
        if len(set(ids)) != len(ids):
            raise ValueError("route ids must be unique")
        pairs = [(r.scenario, r.seed) for r in routes]
        if len(set(pairs)) != len(pairs):
            raise ValueError("(scenario, seed) pairs must be unique: a seed is one scenario instance")

    def __len__(self) -> int:
        return len(self.routes)

    def __iter__(self) -> Iterator[BenchmarkRoute]:
        return iter(self.routes)

    def __getitem__(self, index: int) -> BenchmarkRoute:
        return self.routes[index]

    @property
    def scenarios(self) -> tuple[str, ...]:
        """The scenarios of the set, in order of first appearance."""
        return tuple(dict.fromkeys(r.scenario for r in self.routes))

    def of(self, scenario: str) -> tuple[BenchmarkRoute, ...]:
        """The routes of one scenario."""
        return tuple(r for r in self.routes if r.scenario == scenario)

    def subset(self, route_ids: Sequence[str]) -> RouteSet:
        """The routes with the given ids (in the set's order), as a set named ``<name>[subset]``."""
        wanted = set(route_ids)
        unknown = sorted(wanted - {r.route_id for r in self.routes})
        if unknown:
            raise ValueError(f"unknown route ids {unknown}")
        return RouteSet(f"{self.name}[subset]", tuple(r for r in self.routes if r.route_id in wanted),
                        self.description)

    def to_dict(self) -> dict[str, Any]:
        """The set as a JSON-ready dict with its format tag (what :meth:`from_dict` reads)."""
        return {"format": ROUTE_SET_FORMAT, "name": self.name, "description": self.description,
                "routes": [r.to_dict() for r in self.routes]}

    def canonical_json(self) -> str:
        """The routes as canonical JSON (keys sorted, no whitespace): what :meth:`digest` hashes."""
        return json.dumps([r.to_dict() for r in self.routes], sort_keys=True, separators=(",", ":"),
                          allow_nan=False)

    def digest(self) -> str:
        """SHA-256 (hex) of :meth:`canonical_json`: changes with any route field, order included."""
        return hashlib.sha256(self.canonical_json().encode("utf-8")).hexdigest()

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> RouteSet:
        """The set that :meth:`to_dict` (or :meth:`save`) wrote.

        Raises:
            ValueError: not a route set of :data:`ROUTE_SET_FORMAT`, or an invalid route.
        """
        if not isinstance(data, Mapping) or data.get("format") != ROUTE_SET_FORMAT:
            raise ValueError(f"not a route set of format {ROUTE_SET_FORMAT!r}")
        return cls(name=str(data["name"]), routes=tuple(BenchmarkRoute.from_dict(r) for r in data["routes"]),
                   description=str(data.get("description", "")))

    def save(self, path: str | Path) -> None:
        """Write the set as JSON (one route per line)."""
        body = ",\n".join("  " + json.dumps(r.to_dict(), sort_keys=True) for r in self.routes)
        head = json.dumps({"format": ROUTE_SET_FORMAT, "name": self.name, "description": self.description})
        Path(path).write_text(head[:-1] + ', "routes": [\n' + body + "\n]}\n", encoding="utf-8")

    @classmethod
    def load(cls, path: str | Path, sha256: str | None = None) -> RouteSet:
        """A set written by :meth:`save`; with ``sha256``, its :meth:`digest` must equal it.

        Raises:
            ValueError: not a route set, or another digest than ``sha256``.
        """
        route_set = cls.from_dict(json.loads(Path(path).read_text(encoding="utf-8")))
        if sha256 is not None and route_set.digest() != sha256:
            raise ValueError(f"{path}: the route set {route_set.name} has digest {route_set.digest()}, not the pinned "
                             f"{sha256}: a frozen route set must not change (make a new version instead)")
        return route_set
