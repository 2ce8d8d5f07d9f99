"""The policies an environment runs: arguments of the environments, not config values.

Three callables shape a RIFT environment besides its :class:`~rift_env.config.EnvConfig`:

* ``candidate_generator``: from a vehicle's nested observation to ``(trajectories
  (max_reference_lines * n_lon, trajectory_length, 2 | 6), mask)`` in its frame, the candidates of the
  ``"candidates"`` action type; None: the built-in :class:`rift_env.candidates.LatticeGenerator`;
* ``av_policy``: from the AV's observation to an action in ``av_action_type``; None (or
  :class:`rift_env.avs.RuleBasedAV`): the world's rule-based AV planner;
* ``background_cbv_policy``: Gymnasium CBV view only, drives the CBVs other than the agent's; None:
  :class:`rift_env.policies.ReferenceLineFollower`.

Each is a keyword argument of ``rift_env.parallel_env``, ``gymnasium.make``, the environment classes
and :class:`rift_env.envs.core.RiftSimulation`, given as an object or as an import path
``"module:attr"`` (a class there is instantiated without arguments). A path is resolved once, when the
environment is built; it is what a Gymnasium ``env.spec`` stores, so that ``to_json()`` /
``from_json()`` rebuild the environment. :class:`Policies` holds the resolved callables.
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, cast

from rift_env.validation import store_field

POLICY_FIELDS = ("candidate_generator", "av_policy", "background_cbv_policy")
"""The policy arguments of the environments (see the module docstring)."""

PolicyArgument = Callable[..., Any] | str | None
"""A policy argument: a callable, an import path ``"module:attr"`` or None."""


def resolve_callable(name: str, path: str) -> Callable:
    """Import ``"module:attr"`` (``attr`` may be dotted) for the argument ``name``; a class is
    instantiated without arguments.

    Raises:
        ValueError: naming the argument and the path, for a malformed path, a module that cannot be
            imported, a missing attribute or an object that is not callable.
    """
    module_name, sep, attr = path.partition(":")
    if not sep or not module_name or not attr or ":" in attr:
        raise ValueError(f"{name} must be a callable, None or an import path 'module:attr', got {path!r}")
    try:
        obj: Any = importlib.import_module(module_name)
    except ImportError as exc:
        raise ValueError(f"{name}: cannot import module {module_name!r} of {path!r}: {exc}") from None
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ValueError(f"{name}: {path!r} names no attribute {part!r} of {obj!r}")
        obj = getattr(obj, part)
    if inspect.isclass(obj):
        try:
            obj = obj()
        except TypeError as exc:
            raise ValueError(f"{name}: the class {path!r} cannot be instantiated without arguments: {exc}") from None
    if not callable(obj):
        raise ValueError(f"{name}: {path!r} is not callable ({type(obj).__name__})")
    return obj


def resolve_policy(value: Any, name: str = "cbv_policy") -> Callable | None:
    """A policy given as an object, None or an import path ``"module:attr"`` (:func:`resolve_callable`),
    as a callable or None.

    Raises:
        ValueError: naming ``name``, for a malformed or unresolvable path, a dict (what
            ``EnvSpec.to_json()`` writes for a policy object, which cannot be rebuilt) or a value that is
            not callable.
    """
    if isinstance(value, str):
        return resolve_callable(name, value)
    if isinstance(value, dict):
        raise ValueError(f"{name} must be a callable, None or an import path 'module:attr', got a dict {value!r}: "
                         "Gymnasium's EnvSpec.to_json() writes a policy object as a dict of its attributes, which "
                         "cannot be rebuilt; give the policy as an import path for a spec that round-trips")
    if value is not None and not callable(value):
        raise ValueError(f"{name} must be callable (observation -> action), None or an import path "
                         f"'module:attr', got {value!r}")
    return value


@dataclass(frozen=True)
class Policies:
    """The policies of one environment, resolved (see the module docstring): callables or None.

    Built from arguments that may be import paths; an ``av_policy`` that marks the world's own planner
    (``world_planner = True``, :class:`rift_env.avs.RuleBasedAV`) becomes None.

    Raises:
        ValueError: for an argument that is not a callable, None or a resolvable import path (the
            message names the argument).
    """

    candidate_generator: Callable[[dict], Any] | None = None
    """See the module docstring; None: the built-in lattice."""
    av_policy: Callable[[dict], Any] | None = None
    """See the module docstring; None: the rule-based AV planner."""
    background_cbv_policy: Callable[[dict], Any] | None = None
    """See the module docstring; None: the Gymnasium view's default background policy."""

    def __post_init__(self) -> None:
        for name in POLICY_FIELDS:
            store_field(self, name, resolve_policy(getattr(self, name), name))
        if getattr(self.av_policy, "world_planner", False) is True:
            store_field(self, "av_policy", None)  # rift_env.avs.RuleBasedAV: the world's own (privileged) planner

    @classmethod
    def of(cls, **given: PolicyArgument) -> Policies:
        """The policies ``given`` (keywords of :data:`POLICY_FIELDS`; the others None).

        Raises:
            TypeError: for a keyword that names no policy.
        """
        unknown = sorted(set(given) - set(POLICY_FIELDS))
        if unknown:
            raise TypeError(f"unexpected policy argument(s) {unknown}; the policies are {list(POLICY_FIELDS)}")
        return cls(**cast(dict[str, Any], given))  # __post_init__ resolves import paths
