"""Where the package's own data lives, and where it writes.

- ``data_path(*parts)``: a file or directory the package ships (``lcm_types/``, ``maps/``): the
  package data under ``modemap/`` of an installed wheel, found through importlib.resources; from
  a source checkout (editable install) the repository's directory of that name. None if absent.
- ``cmake_dir()``: the CMake package of the C++ library the wheel ships (``modemapConfig.cmake``
  in ``modemap/lib/cmake/modemap``, with ``modemap/include`` and ``modemap/lib``): what
  ``modemap --cmake-dir`` prints, for ``-Dmodemap_DIR=...``. None if this install has none.
- ``cache_dir(*parts)``: a per-user cache for generated files ($MODEMAP_CACHE_DIR, else
  $XDG_CACHE_HOME/modemap, else ~/.cache/modemap), created on demand. Nothing is ever written
  into the installed package.
"""
from __future__ import annotations

import os
from importlib import resources
from pathlib import Path


def _checkout() -> Path | None:
    """The repository when modemap is imported from a source checkout (python/modemap/ of it,
    as the editable install does), else None."""
    src = Path(__file__).resolve().parent
    repo = src.parent.parent
    if src.parent.name == "python" and (repo / "pyproject.toml").is_file() and (repo / "lcm_types").is_dir():
        return repo
    return None


def data_path(*parts: str) -> Path | None:
    """The shipped data ``parts`` (e.g. ``data_path("maps", "pendulum.modemap")``), or None.

    From a source checkout the repository's own files win (they are what the developer edits);
    otherwise the package data of the installed wheel, through importlib.resources."""
    repo = _checkout()
    if repo is not None and repo.joinpath(*parts).exists():
        return repo.joinpath(*parts)
    t = resources.files("modemap").joinpath(*parts)
    if t.is_file() or t.is_dir():
        return Path(str(t))
    return None


def cmake_dir() -> Path | None:
    """The directory of the installed ``modemapConfig.cmake`` (``find_package(modemap)`` with
    ``-Dmodemap_DIR=`` it), or None. Looked up in every directory of the package: an editable
    install has the built files in site-packages and the Python sources in the checkout."""
    import modemap

    for base in getattr(modemap, "__path__", []):
        d = Path(base) / "lib" / "cmake" / "modemap"
        if (d / "modemapConfig.cmake").is_file():
            return d.resolve()
    return None


def cache_dir(*parts: str) -> Path:
    """A per-user cache directory for generated files, created if missing."""
    base = os.environ.get("MODEMAP_CACHE_DIR")
    if not base:
        xdg = os.environ.get("XDG_CACHE_HOME")
        base = str(Path(xdg) / "modemap") if xdg else str(Path.home() / ".cache" / "modemap")
    d = Path(base).joinpath(*parts)
    d.mkdir(parents=True, exist_ok=True)
    return d
