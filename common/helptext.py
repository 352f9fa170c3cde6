"""Command help as plain text: the module docstrings the parsers print are written for Sphinx
(``code``, :mod:`name`, :class:`~pkg.Name`); a terminal shows them without the markup, and
without the package's internal dotted names, which a user cannot type anywhere."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

_ROLE = re.compile(r":(mod|class|func|meth|data|attr|exc|obj|ref|doc):`(~?)([^`]+)`")
_LITERAL = re.compile(r"``([^`]+)``")
#: The folder holding ``common/``, ``services/``, ... (the repository, or the installed
#: package): where a module's file is looked up.
_ROOT = Path(__file__).resolve().parent.parent


def module_file(name: str) -> str:
    """A module named in a docstring as the file a reader can open: ``mazebot.common.security``
    -> ``common/security.py``, a package -> its folder (``services/launch/``); a relative
    name (``.replay_planner``), whose package the help text does not know, -> its file name
    (``replay_planner.py``)."""
    relative = name.startswith(".")
    parts = name.lstrip(".").split(".")
    if not relative and parts[0] == "mazebot":
        parts = parts[1:]
    if not parts or not parts[0]:
        return "mazebot"
    path = "/".join(parts)
    return f"{path}/" if not relative and (_ROOT / path).is_dir() else f"{path}.py"


def _object_name(target: str, *, short: bool) -> str:
    """``mazebot.common.recording.Bag.read`` -> ``Bag.read`` (from the first capitalised
    part: a class and what follows), ``...security.roles`` -> ``roles``; ``short`` (Sphinx's
    ``~``): the last part alone. ``mazebot.run`` stays: the public API is what a user types."""
    parts = target.lstrip(".").split(".")
    if short:
        return parts[-1]
    if len(parts) == 2 and parts[0] == "mazebot" and not target.startswith("."):
        return target
    first_class = next((i for i, p in enumerate(parts) if p[:1].isupper()), len(parts) - 1)
    return ".".join(parts[first_class:])


def plain(text: str) -> str:
    """``x`` -> x; :mod:`a.b` -> a/b.py (:func:`module_file`); :role:`~a.b.C` -> C,
    :role:`a.b.C.m` -> C.m (:func:`_object_name`)."""

    def role(m: re.Match[str]) -> str:
        kind, tilde, target = m.groups()
        if kind == "mod":
            return module_file(target)
        return _object_name(target, short=bool(tilde))

    return _LITERAL.sub(r"\1", _ROLE.sub(role, text))


def install() -> None:
    """Every ArgumentParser of this process prints its help through :func:`plain`."""
    if getattr(argparse.ArgumentParser.format_help, "_plain", False):
        return
    original = argparse.ArgumentParser.format_help

    def format_help(self: argparse.ArgumentParser) -> str:
        return plain(original(self))

    format_help._plain = True  # type: ignore[attr-defined]
    argparse.ArgumentParser.format_help = format_help  # type: ignore[method-assign]
