"""Import an example or benchmark script by path (examples/ and benchmarks/ are not packages)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


def load_example(name: str, folder: str = "examples"):
    """Import ``<folder>/<name>.py`` (an example, or with ``folder="benchmarks"`` a benchmark) as module
    ``rift_example_<name>``."""
    spec = importlib.util.spec_from_file_location(f"rift_example_{name}", ROOT / folder / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses resolve the module of Args through sys.modules
    spec.loader.exec_module(module)
    return module
