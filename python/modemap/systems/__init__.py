"""Built-in systems and loading of user system files.

A system file is a Python file that defines ``problem()`` returning a ``modemap.MpcProblem``
(see docs/systems.md).
"""
from __future__ import annotations

import importlib
import importlib.machinery
import importlib.util
import traceback
from pathlib import Path

BUILTIN = ("pendulum", "humanoid", "pendulum_wall", "humanoid_env")


class SystemFileError(ValueError):
    """A system file that cannot be loaded: the message names the file and the cause (for an
    exception raised by the file, its last frame in that file)."""


def _where(path: Path, exc: BaseException) -> str:
    """'line N' of the last traceback frame inside the system file, or ''."""
    if isinstance(exc, SyntaxError) and exc.lineno:
        return f"line {exc.lineno}"
    target = str(path.resolve())
    frames = [f for f in traceback.extract_tb(exc.__traceback__)
              if f.filename and Path(f.filename).resolve().as_posix() == target]
    return f"line {frames[-1].lineno}" if frames else ""


def _run_user_code(path: Path, stage: str, fn):
    try:
        return fn()
    except KeyboardInterrupt:
        raise
    except SystemExit as e:
        raise SystemFileError(f"system file {path}: {stage} called sys.exit({e.code!r})") from None
    except BaseException as e:  # noqa: BLE001 -- any error of user code becomes one message
        where = _where(path, e)
        detail = f"{type(e).__name__}: {e}" if str(e) else type(e).__name__
        raise SystemFileError(f"system file {path}{' ' + where if where else ''}: {stage} failed: "
                              f"{detail}") from None


def load_problem(name_or_path: str):
    """The MpcProblem of a built-in system name or of a Python file defining ``problem()``.

    @raises SystemFileError (a ValueError) naming the file and the cause for any failure of the
    file: syntax error, failing import, an exception or sys.exit() in the file or in problem()."""
    return load_system(name_or_path)[0]


def load_system(name_or_path: str):
    """(MpcProblem, drawing function or None) of a built-in system name or a system file: the
    drawing function is the module's ``draw(ax, x, u)`` if it defines one (the built-in pendulum
    and humanoid do). The plots take a drawing function from here only, from a system the user
    names (``--system``), never from a map file. Errors as load_problem."""
    if name_or_path in BUILTIN:
        mod = importlib.import_module(f"modemap.systems.{name_or_path}")
        return mod.problem(), _drawing(mod, name_or_path)
    path = Path(name_or_path)
    if not path.is_file():
        raise ValueError(f"unknown system {name_or_path!r}: not one of {', '.join(BUILTIN)} "
                         f"and not a Python file")
    if path.suffix != ".py":
        raise SystemFileError(f"system file {path} is not a Python file (*.py)")
    loader = importlib.machinery.SourceFileLoader(f"modemap_user_system_{path.stem}", str(path))
    spec = importlib.util.spec_from_loader(loader.name, loader)
    mod = importlib.util.module_from_spec(spec)
    _run_user_code(path, "loading it", lambda: loader.exec_module(mod))
    problem = getattr(mod, "problem", None)
    if problem is None:
        raise SystemFileError(f"system file {path} does not define problem() returning an MpcProblem")
    if not callable(problem):
        raise SystemFileError(f"system file {path}: problem is a {type(problem).__name__}, not a "
                              f"function returning an MpcProblem")
    from ..problem import MpcProblem

    prob = _run_user_code(path, "problem()", problem)
    if not isinstance(prob, MpcProblem):
        raise SystemFileError(f"problem() in {path} returned {type(prob).__name__}, not an MpcProblem")
    return prob, _drawing(mod, path)


def _drawing(mod, where):
    draw = getattr(mod, "draw", None)
    if draw is not None and not callable(draw):
        raise SystemFileError(f"system file {where}: draw is a {type(draw).__name__}, not a "
                              f"function draw(ax, x, u)")
    return draw
