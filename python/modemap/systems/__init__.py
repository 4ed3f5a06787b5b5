"""Built-in systems and loading of user system files.

A system file is a Python file that defines ``problem()`` returning a ``modemap.MpcProblem``
(see docs/systems.md).
"""
from __future__ import annotations

import importlib
import importlib.util
from pathlib import Path

BUILTIN = ("pendulum", "humanoid")


def load_problem(name_or_path: str):
    """The MpcProblem of a built-in system name or of a Python file defining ``problem()``."""
    if name_or_path in BUILTIN:
        mod = importlib.import_module(f"modemap.systems.{name_or_path}")
        return mod.problem()
    path = Path(name_or_path)
    if not path.is_file():
        raise ValueError(f"unknown system {name_or_path!r}: not one of {', '.join(BUILTIN)} "
                         f"and not a Python file")
    spec = importlib.util.spec_from_file_location(f"modemap_user_system_{path.stem}", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    if not hasattr(mod, "problem"):
        raise ValueError(f"system file {path} does not define problem() returning an MpcProblem")
    from ..problem import MpcProblem

    prob = mod.problem()
    if not isinstance(prob, MpcProblem):
        raise ValueError(f"problem() in {path} returned {type(prob).__name__}, not an MpcProblem")
    return prob
