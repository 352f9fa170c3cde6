"""Command help as plain text: the module docstrings the parsers print are written for Sphinx
(``code``, :mod:`name`, :class:`~pkg.Name`); a terminal shows them without the markup."""

from __future__ import annotations

import argparse
import re

_ROLE = re.compile(r":(?:mod|class|func|meth|data|attr|exc|obj|ref|doc):`~?([^`]+)`")
_LITERAL = re.compile(r"``([^`]+)``")


def plain(text: str) -> str:
    """``x`` -> x; :role:`~a.b.C` -> C (the last part when ``~``), :role:`a.b` -> a.b."""

    def role(m: re.Match[str]) -> str:
        target = m.group(1)
        return target.rsplit(".", 1)[-1] if m.group(0).count("~") else target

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
