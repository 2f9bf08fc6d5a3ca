"""The missions shipped with the package (missions/ in the source tree, `executive.missions` in the wheel), by name.

`executive run emav_window` flies the shipped missions/emav_window.yaml wherever the package was installed;
an existing file always wins over a shipped name.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

SUFFIX = ".yaml"


def shipped_dir() -> Path:
    """The folder of the shipped missions: the installed package data (a namespace package: no __init__.py),
    else the source tree's missions/ beside the packages."""
    spec = importlib.util.find_spec("executive.missions")
    if spec is not None and spec.submodule_search_locations:
        return Path(next(iter(spec.submodule_search_locations)))
    return Path(__file__).resolve().parents[2] / "missions"


def shipped_names() -> list[str]:
    """The names of the shipped missions (campaign files are not missions)."""
    return sorted(p.stem for p in shipped_dir().glob(f"*{SUFFIX}"))


def mission_file(name_or_path: str) -> Path:
    """An existing mission file as given, a path with a folder as given (the loader reports it), or the shipped
    mission of that name (`emav_window` or `emav_window.yaml`); ValueError naming the shipped ones otherwise."""
    given = Path(name_or_path)
    if given.is_file():
        return given
    if given.parent != Path("."):
        return given  # a path: the loader says what is wrong with it (file not found, ...)
    stem = given.name[: -len(SUFFIX)] if given.name.endswith(SUFFIX) else given.name
    shipped = shipped_dir() / f"{stem}{SUFFIX}"
    if shipped.is_file():
        return shipped
    raise ValueError(f"{name_or_path}: no such mission file, and no shipped mission of that name "
                     f"(shipped: {', '.join(shipped_names())})")
