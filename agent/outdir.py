"""A directory a command writes into (``--out``, ``--output-dir``, a run directory): refused in
one line, before anything is written, when it cannot be one, or when a link in it would carry a
write somewhere else."""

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
    if path.is_dir():
        refuse_links(path, source=source)
    return path


def refuse_links(run_dir: Path, *, source: str) -> None:
    """``ConfigError`` when anything in ``run_dir`` is a symbolic link: the agent appends to and
    replaces the files of its run directory, and a link would carry that write to its target,
    anywhere the user may write."""
    try:
        links = sorted(e.name for e in run_dir.iterdir() if e.is_symlink())
    except OSError as exc:
        raise ConfigError([f"{run_dir}: cannot be read ({exc.strerror or exc})"], source=source) from None
    if links:
        shown = ", ".join(links[:5]) + (f" and {len(links) - 5} more" if len(links) > 5 else "")
        raise ConfigError(
            [f"{run_dir} holds symbolic links ({shown}): the agent writes only its own files there; remove them"],
            source=source,
        )
