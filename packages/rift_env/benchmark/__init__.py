"""The AV benchmark: frozen, versioned sets of AV routes over the registered scenarios.

:data:`ROUTES_V1` (loaded on first use from ``routes_v1.json`` beside this module, which
``benchmarks/make_routes.py`` wrote) holds 100 routes, 20 on each of the five built-in scenarios
(intersection, highway, merge, roundabout, town), each a :class:`BenchmarkRoute`: scenario, seed,
the AV's route as lane ids, traffic density and time limit. Its :meth:`RouteSet.digest` must equal
:data:`ROUTES_V1_SHA256` (checked on loading, and pinned in the tests), so results on ``ROUTES_V1``
stay comparable across releases; a changed set is a new version (``ROUTES_V2``).

Run an AV over it with ``examples/evaluate_av.py`` or
``rift_agents.evaluation.evaluator.evaluate_routes(cbv_policy, ROUTES_V1, av_policy=...)`` (docs/av_testing.md).

This package does not import torch.
"""

from __future__ import annotations

from pathlib import Path

from rift_env.benchmark.cbv_methods import RuleBasedCBVs
from rift_env.benchmark.routes import ROUTE_SET_FORMAT, BenchmarkRoute, RouteSet

ROUTES_V1_PATH = Path(__file__).with_name("routes_v1.json")
ROUTES_V1_SHA256 = "adbacc263937266b25d0ae320868fe6485487c08e0d39fb985b6b3d8e7cb380e"
"""The digest of :data:`ROUTES_V1` (SHA-256 of its canonical JSON)."""

_LOADED: dict[str, RouteSet] = {}


def __getattr__(name: str) -> RouteSet:
    if name == "ROUTES_V1":
        if name not in _LOADED:
            _LOADED[name] = RouteSet.load(ROUTES_V1_PATH, sha256=ROUTES_V1_SHA256)
        return _LOADED[name]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["ROUTES_V1", "ROUTES_V1_PATH", "ROUTES_V1_SHA256", "ROUTE_SET_FORMAT", "BenchmarkRoute", "RouteSet",
           "RuleBasedCBVs"]
