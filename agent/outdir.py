"""A directory a command writes into (``--out``, ``--output-dir``): refused in one line, before
anything is written, when it cannot be one."""

from __future__ import annotations

from pathlib import Path

from agent.config import ConfigError


def output_directory(text: str, option: str, *, source: str = "command line") -> Path:
    """``text`` as the directory ``option`` names: ``ConfigError`` when something other than a
    directory (a file, a link to one) is there, or when a file stands where one of its parents
    would be."""
    path = Path(text)
    problem = None
    if path.exists() and not path.is_dir():
        problem = f"{option} {text}: exists and is not a directory (give a folder to write into)"
    else:
        parent = next((p for p in path.parents if p.exists()), None)
        if parent is not None and not parent.is_dir():
            problem = f"{option} {text}: {parent} is a file, so no folder can be made under it"
    if problem is not None:
        raise ConfigError([problem], source=source)
    return path
