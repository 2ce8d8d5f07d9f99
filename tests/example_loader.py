"""Import an example script by path (examples/ is not a package)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def load_example(name: str):
    """Import ``examples/<name>.py`` as module ``rift_example_<name>``."""
    spec = importlib.util.spec_from_file_location(f"rift_example_{name}", EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses resolve the module of Args through sys.modules
    spec.loader.exec_module(module)
    return module
