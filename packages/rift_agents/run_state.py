"""Checksummed tensor files (nothing is unpickled) and the run state of fine-tuning.

A *tensor file* is ``torch.save`` of a plain dict, written atomically (:func:`rift_env.io.atomic_path`)
and read back with ``torch.load(weights_only=True)``::

    {"format": "rift-tensors/1", "kind": <str>, "meta": <JSON text>, "tensors": {name: Tensor},
     "sha256": <hex digest of kind, meta and every tensor>}

Everything that is not a tensor (history, configuration, optimizer hyper-parameters) is JSON text, so
reading a file can neither run code nor yield objects other than tensors and JSON values, and any
changed byte of the meta data or of a tensor fails the checksum. :func:`load_tensor_file` raises a
:class:`CorruptFileError` (a ``ValueError``) naming the file for every file it cannot trust.

:class:`RunState` is what ``state.pt`` of a fine-tuning run holds (see :mod:`rift_agents.finetune`):
planner and value-head weights, optimizer state, the minibatch generator's and torch's RNG states,
the per-round history, the run's configuration and its elapsed time.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from rift_env.errors import CorruptFileError
from rift_env.io import atomic_path

TENSOR_FILE_FORMAT = "rift-tensors/1"
RUN_STATE_KIND = "run-state"


def canonical_json(obj: Any) -> str:
    """Compact JSON with sorted keys (tuples become lists; NaN and infinities as ``NaN`` / ``Infinity``),
    the same text for equal values: what checksums are computed over."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=True)


def _feed(digest: hashlib._Hash, data: bytes) -> None:
    """Length-prefixed, so that no two different sequences of parts give the same byte stream."""
    digest.update(len(data).to_bytes(8, "little"))
    digest.update(data)


def tensors_sha256(header: str, tensors: Mapping[str, torch.Tensor]) -> str:
    """SHA-256 (hex) over ``header`` and every tensor: name, dtype, shape and raw bytes, in name order."""
    digest = hashlib.sha256()
    _feed(digest, header.encode("utf-8"))
    for name in sorted(tensors):
        tensor = tensors[name].detach().cpu().contiguous()
        _feed(digest, canonical_json([name, str(tensor.dtype), list(tensor.shape)]).encode("utf-8"))
        _feed(digest, tensor.reshape(-1).view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()


def read_torch_file(path: str | Path, what: str, map_location: str | torch.device = "cpu") -> Any:
    """``torch.load(path, weights_only=True)``; anything but a readable file of plain tensors and
    containers raises a :class:`CorruptFileError` naming the file and ``what`` was expected.

    Raises:
        FileNotFoundError, PermissionError: the file cannot be opened (passed through).
        CorruptFileError: empty, truncated, not a torch file, or holding objects other than tensors.
    """
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except OSError:
        raise
    except Exception as err:  # torch.load raises many types for bad content (EOF, zip, unpickling errors)
        # torch's own message may advise loading without the weights-only restriction (running the
        # file's code): it is not shown
        raise CorruptFileError(f"{path} is not a readable {what}: it is empty, truncated, damaged or of "
                               f"another kind (torch.load raised {type(err).__name__}); files are never "
                               "loaded as arbitrary pickled objects") from None


def save_tensor_file(path: str | Path, kind: str, meta: Mapping[str, Any], tensors: Mapping[str, torch.Tensor]) -> None:
    """Write a tensor file atomically (tensors are copied to the CPU, compact, so views do not save
    their whole storage)."""
    meta_text = canonical_json(dict(meta))
    tensors = {name: t.detach().to("cpu", copy=True).contiguous() for name, t in tensors.items()}
    data = {"format": TENSOR_FILE_FORMAT, "kind": kind, "meta": meta_text, "tensors": tensors,
            "sha256": tensors_sha256(canonical_json([kind, meta_text]), tensors)}
    with atomic_path(path) as temporary:
        torch.save(data, temporary)


def load_tensor_file(path: str | Path, kind: str) -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
    """The meta data and tensors of a tensor file of ``kind``, after checking its checksum.

    Raises:
        FileNotFoundError: no such file.
        CorruptFileError: the file is unreadable, of another kind or format, or fails its checksum.
    """
    data = read_torch_file(path, f"{kind} file")
    expected = {"format": str, "kind": str, "meta": str, "tensors": dict, "sha256": str}
    if not isinstance(data, dict) or any(not isinstance(data.get(k), t) for k, t in expected.items()):
        raise CorruptFileError(f"{path} is not a {kind} file of this version (it lacks the keys "
                               f"{sorted(expected)} of format {TENSOR_FILE_FORMAT!r})")
    if data["format"] != TENSOR_FILE_FORMAT or data["kind"] != kind:
        raise CorruptFileError(f"{path} is a {data['kind']!r} file of format {data['format']!r}, "
                               f"expected a {kind!r} file of format {TENSOR_FILE_FORMAT!r}")
    tensors = data["tensors"]
    if any(not isinstance(k, str) or not isinstance(v, torch.Tensor) for k, v in tensors.items()):
        raise CorruptFileError(f"{path}: its tensors are not a mapping of names to tensors")
    if tensors_sha256(canonical_json([kind, data["meta"]]), tensors) != data["sha256"]:
        raise CorruptFileError(f"{path} fails its SHA-256 checksum: the file is corrupted or was modified")
    return json.loads(data["meta"]), tensors


# --- the run state of fine-tuning ----------------------------------------------------------------
@dataclass(frozen=True)
class RunState:
    """Everything a fine-tuning run needs to continue after its last finished round.

    Attributes:
        policy: the planner's state dict.
        value_head: the value head's state dict (None: the method has none).
        optimizer: the optimizer's state dict (``torch.optim.Optimizer.state_dict()``).
        generator: the minibatch generator's state (``torch.Generator.get_state()``, uint8).
        torch_rng: torch's global CPU RNG state (``torch.get_rng_state()``, uint8).
        history: one record per finished round (JSON values).
        config: the run's configuration as a JSON dict.
        elapsed_s: wall time of the run up to this state, summed over all its parts [s].
    """

    policy: dict[str, torch.Tensor]
    value_head: dict[str, torch.Tensor] | None
    optimizer: dict[str, Any]
    generator: torch.Tensor
    torch_rng: torch.Tensor
    history: list[dict[str, Any]]
    config: dict[str, Any]
    elapsed_s: float

    @property
    def rounds(self) -> int:
        """Finished rounds."""
        return len(self.history)


def _split_optimizer(state_dict: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
    """An optimizer state dict as JSON (parameter groups and non-tensor state) and named tensors."""
    values: dict[str, dict[str, Any]]
    tensors, values = {}, {}
    for index, param_state in state_dict["state"].items():
        for key, value in param_state.items():
            if isinstance(value, torch.Tensor):
                tensors[f"optimizer/{index}/{key}"] = value
            else:
                values.setdefault(str(index), {})[key] = value
    return {"param_groups": state_dict["param_groups"], "values": values}, tensors


def _join_optimizer(meta: Mapping[str, Any], tensors: Mapping[str, torch.Tensor]) -> dict[str, Any]:
    """Inverse of :func:`_split_optimizer` (list-valued hyper-parameters such as ``betas`` become tuples
    again; ``params`` stays a list)."""
    state: dict[int, dict[str, Any]] = {}
    for name, tensor in tensors.items():
        _, index, key = name.split("/", 2)
        state.setdefault(int(index), {})[key] = tensor
    for index, values in meta["values"].items():
        state.setdefault(int(index), {}).update(values)
    groups = [{k: tuple(v) if isinstance(v, list) and k != "params" else v for k, v in group.items()}
              for group in meta["param_groups"]]
    return {"state": dict(sorted(state.items())), "param_groups": groups}


def save_run_state(path: str | Path, state: RunState) -> None:
    """Write ``state`` as a checksummed tensor file (atomically)."""
    optimizer_meta, tensors = _split_optimizer(state.optimizer)
    tensors.update({f"policy/{k}": v for k, v in state.policy.items()})
    if state.value_head is not None:
        tensors.update({f"value_head/{k}": v for k, v in state.value_head.items()})
    tensors["rng/generator"] = state.generator
    tensors["rng/torch"] = state.torch_rng
    if not math.isfinite(state.elapsed_s):
        raise ValueError(f"elapsed_s must be finite, got {state.elapsed_s}")
    meta = {"history": state.history, "config": state.config, "elapsed_s": state.elapsed_s,
            "has_value_head": state.value_head is not None, "optimizer": optimizer_meta}
    save_tensor_file(path, RUN_STATE_KIND, meta, tensors)


def load_run_state(path: str | Path) -> RunState:
    """Read a run state written by :func:`save_run_state`.

    Raises:
        FileNotFoundError: no such file.
        CorruptFileError: the file is damaged, modified, or not a run state of this version.
    """
    meta, tensors = load_tensor_file(path, RUN_STATE_KIND)

    def part(prefix: str) -> dict[str, torch.Tensor]:
        return {k[len(prefix):]: v for k, v in tensors.items() if k.startswith(prefix)}

    try:
        return RunState(policy=part("policy/"), value_head=part("value_head/") if meta["has_value_head"] else None,
                        optimizer=_join_optimizer(meta["optimizer"], {k: v for k, v in tensors.items()
                                                                      if k.startswith("optimizer/")}),
                        generator=tensors["rng/generator"], torch_rng=tensors["rng/torch"],
                        history=list(meta["history"]), config=dict(meta["config"]),
                        elapsed_s=float(meta["elapsed_s"]))
    except (KeyError, TypeError, ValueError, AttributeError) as err:
        raise CorruptFileError(f"{path} is not a complete run state ({type(err).__name__}: {err})") from None

