"""The scripts of ``benchmarks/`` as modules for the tests, loaded as they run (their folder on ``sys.path`` while they
import, for their sibling imports such as ``_report``)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def load_benchmark(name: str, register: bool = False) -> ModuleType:
    """
    ``benchmarks/<name>.py`` as a module.

    :param name: The script's name without ``.py``.
    :param register: Put the module in ``sys.modules`` under ``name`` (for what looks its module up there, such as
        pickling or dataclasses).
    """
    spec = importlib.util.spec_from_file_location(name, BENCHMARKS / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    if register:
        sys.modules[name] = module
    sys.path.insert(0, str(BENCHMARKS))
    try:
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(str(BENCHMARKS))
    return module
