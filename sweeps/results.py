"""A sweep's folder: ``results.jsonl`` (one :class:`~.runner.Row` per line, appended as each
run finishes), and the tables made from it at the end: ``results.csv``, ``summary.json``,
``summary.md`` and ``moves.png``.

A row is one ``write`` of one line, flushed as it is written: a sweep killed at any point
leaves whole rows and at most one partial last line, which :func:`read_rows` drops (and
:meth:`Results.open` cuts off before appending), so ``--resume`` finds every finished run
exactly once.
"""

from __future__ import annotations

import csv
import fcntl
import io
import json
import math
import os
import statistics
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import IO, Any

import msgspec

from mazebot.common.atomic import write_whole
from mazebot.common.errors import ConfigError
from mazebot.common.figfile import save_figure

from .runner import Row

RESULTS = "results.jsonl"
#: The largest results.jsonl line read back (a row is about 1 KB).
MAX_LINE = 1 << 20
_decoder = msgspec.json.Decoder(Row)


def read_rows(path: Path) -> tuple[list[Row], int]:
    """The whole rows of a results file and the byte length they take (a last line without
    its newline, from a killed sweep, is not counted). Raises ConfigError naming the file
    and line for a whole line that is not a row."""
    try:
        f = path.open("rb")
    except FileNotFoundError:
        return [], 0
    except OSError as e:
        raise ConfigError(f"{path}: cannot read: {e.strerror}") from e
    with f:
        return _read_rows(f, path)


def _read_rows(f: IO[bytes], path: Path) -> tuple[list[Row], int]:
    rows: list[Row] = []
    good = 0
    for n, line in enumerate(iter(lambda: f.readline(MAX_LINE + 1), b""), start=1):
        if not line.endswith(b"\n"):
            if len(line) > MAX_LINE:
                raise ConfigError(f"{path}:{n}: a line longer than {MAX_LINE} bytes: "
                                  "not a sweep row")
            break  # the last line, cut short
        try:
            rows.append(_decoder.decode(line))
        except (msgspec.DecodeError, msgspec.ValidationError) as e:
            # A whole line (it ends with its newline) was written whole: not the cut a
            # killed sweep leaves, so not for --resume to drop.
            raise ConfigError(f"{path}:{n}: not a sweep row: {e}") from e
        good += len(line)
    return rows, good


class Results:
    """The rows of one sweep folder, appended one line at a time."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.path = folder / RESULTS
        self._file: IO[bytes] | None = None

    def open(self, *, resume: bool) -> list[Row]:
        """Start writing; with ``resume`` the rows already there (a partial last line is
        cut off), else an existing results file is an error (the caller asks for --resume
        or a new folder)."""
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            self._file = self.path.open("r+b" if self.path.exists() else "w+b")
        except OSError as e:
            raise ConfigError(f"--out {self.folder}: {e.strerror or e}") from e
        try:
            # One sweep per folder: a second one (a --resume started beside a live sweep)
            # would cut the other's last line. A POSIX record lock, which belongs to this
            # process alone (workers forked from it do not hold it) and ends with it; it
            # also ends when this process closes any file of this path, so the rows are
            # read through this same file.
            fcntl.lockf(self._file.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self._file.close()
            self._file = None
            raise ConfigError(f"--out {self.folder}: another sweep is writing there") from None
        self._file.seek(0)
        try:
            rows, good = _read_rows(self._file, self.path) if resume else ([], 0)
        except ConfigError:
            self.close()
            raise
        if not resume and self.path.stat().st_size:
            self.close()
            raise ConfigError(f"{self.path} holds a sweep's results already: --resume to "
                              "finish it, or another --out")
        self._file.truncate(good)
        self._file.seek(good)
        return rows

    def append(self, row: Row) -> None:
        assert self._file is not None, "open() first"
        self._file.write(msgspec.json.encode(row) + b"\n")
        self._file.flush()

    def close(self) -> None:
        if self._file is not None:
            os.fsync(self._file.fileno())
            self._file.close()
            self._file = None


# ----- tables ------------------------------------------------------------------------------
#: A summary group: the rows of one planner, sensing, task (and proof strategy), diagonal
#: setting and level.
GROUP_FIELDS = ("planner", "robots", "sensing", "task", "strategy", "objective", "diagonal",
                "level")
#: The figures summarised per group (median, mean, p90 over the rows that have them).
FIGURES = ("moves_ratio", "explore_ratio", "moves", "search_moves", "prove_moves",
           "return_moves", "speed_moves", "sim_time_s", "collisions", "rounds",
           "speed_run_model_s", "search_model_s")


def _p90(values: Sequence[float]) -> float:
    """The 90th percentile, linear between order statistics (numpy's default)."""
    s = sorted(values)
    k = (len(s) - 1) * 0.9
    lo = math.floor(k)
    hi = min(lo + 1, len(s) - 1)
    return s[lo] + (s[hi] - s[lo]) * (k - lo)


def _stats(values: list[float]) -> dict[str, float] | None:
    if not values:
        return None
    return {"median": round(statistics.median(values), 4),
            "mean": round(statistics.fmean(values), 4), "p90": round(_p90(values), 4)}


def groups(rows: Iterable[Row]) -> list[dict[str, Any]]:
    """Per group (:data:`GROUP_FIELDS`): runs, failures, reached and proven percentages, and
    median / mean / p90 of each of :data:`FIGURES`."""
    by: dict[tuple[Any, ...], list[Row]] = {}
    for r in rows:
        by.setdefault(tuple(getattr(r, f) for f in GROUP_FIELDS), []).append(r)
    out = []
    for key, rs in by.items():
        ok = [r for r in rs if r.status == "ok"]
        competition = [r for r in ok if r.proven is not None]
        g: dict[str, Any] = dict(zip(GROUP_FIELDS, key, strict=True))
        g.update(runs=len(rs), failures=len(rs) - len(ok),
                 reached_pct=round(100 * sum(r.reached for r in rs) / len(rs), 2),
                 proven_pct=(round(100 * sum(bool(r.proven) for r in competition)
                                   / len(competition), 2) if competition else None))
        for f in FIGURES:
            g[f] = _stats([float(v) for r in ok if (v := getattr(r, f)) is not None])
        out.append(g)
    return out


def write_csv(rows: Sequence[Row], path: Path) -> None:
    """``results.csv``: one line per row, the row's fields as columns (null: empty)."""
    fields = list(Row.__struct_fields__)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    w.writeheader()
    for r in rows:
        d = msgspec.to_builtins(r)
        w.writerow({k: ("" if d[k] is None else d[k]) for k in fields})
    _write_text(path, buf.getvalue())


def _fmt(s: dict[str, float] | None, key: str = "median") -> str:
    return "" if s is None else f"{s[key]:.3g}"


def markdown(summary: dict[str, Any]) -> str:
    """``summary.md``: the sweep's provenance and a table per group."""
    p = summary["provenance"]
    lines = [f"# Sweep: {summary['runs']} runs, {summary['failures']} failed", "",
             f"- mazes: {summary['mazes']}; executor {p['executor']}; wall time "
             f"{p['wall_s']:.1f} s; **{p['runs_per_s']:.1f} runs/s** "
             f"({p['runs_timed']} runs timed, start-up included)",
             f"- mazebot {p['mazebot_version']}"
             + (f", commit {p['git_commit']}" if p["git_commit"] else ""),
             "- planners: " + ", ".join(f"{n} ({d or '?'} {v})".rstrip()
                                        for n, (d, v) in p["planners"].items()),
             "", "moves ÷ optimal: moves driven over the shortest path with the whole maze "
             "known; explore ÷ optimal (competition): search + prove + return moves over it.",
             "Each figure is median / mean / p90 over the group's runs that did not fail.", "",
             "| planner | sensing | task | diagonal | level | runs | failed | reached % | "
             "proven % | moves ÷ optimal | explore ÷ optimal | speed-run moves | "
             "sim time s | collisions | rounds |",
             "|---|---|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]

    def three(s: dict[str, float] | None) -> str:
        return "" if s is None else f"{s['median']:.3g} / {s['mean']:.3g} / {s['p90']:.3g}"

    for g in summary["groups"]:
        who = g["planner"] if g["robots"] == 1 else f"{g['planner']} ×{g['robots']}"
        proven = "" if g["proven_pct"] is None else f"{g['proven_pct']:.0f}"
        task = g["task"] + "".join(f" ({g[k]})" for k, plain in (("strategy", "home"),
                                                                 ("objective", "cells"))
                                   if g[k] not in ("", None, plain))
        lines.append(
            f"| {who} | {g['sensing']} | {task} | "
            f"{'yes' if g['diagonal'] else 'no'} | {g['level']} | {g['runs']} | "
            f"{g['failures']} | {g['reached_pct']:.0f} | {proven} | "
            f"{three(g['moves_ratio'])} | {three(g['explore_ratio'])} | "
            f"{three(g['speed_moves'])} | {three(g['sim_time_s'])} | "
            f"{three(g['collisions'])} | {three(g['rounds'])} |")
    failed = summary.get("failed_runs", [])
    if failed:
        lines += ["", "## Failed runs", ""]
        lines += [f"- `{f['key']}`: {f['error']}" for f in failed[:50]]
        if len(failed) > 50:
            lines.append(f"- … and {len(failed) - 50} more (results.jsonl)")
    return "\n".join(lines) + "\n"


def moves_figure(rows: Sequence[Row], path: Path) -> None:
    """``moves.png``: a box plot of moves ÷ optimal per planner, one panel per sensing."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = [r for r in rows if r.status == "ok" and r.moves_ratio is not None]
    sensings = list(dict.fromkeys(r.sensing for r in ok)) or ["(none)"]
    fig, axes = plt.subplots(1, len(sensings), figsize=(4 + 3 * len(sensings), 4),
                             squeeze=False, sharey=True)
    for ax, sensing in zip(axes[0], sensings, strict=True):
        mine = [r for r in ok if r.sensing == sensing]
        names = list(dict.fromkeys(r.planner for r in mine))
        if names:
            ax.boxplot([[r.moves_ratio for r in mine if r.planner == n] for n in names],
                       tick_labels=names)
        ax.set_title(f"sensing {sensing}")
        ax.set_xlabel("planner")
        ax.grid(axis="y", alpha=0.3)
    axes[0][0].set_ylabel("moves ÷ optimal")
    fig.tight_layout()
    save_figure(fig, path, dpi=100)


def _write_text(path: Path, text: str) -> None:
    write_whole(path, text.encode())


def write_tables(folder: Path, rows: Sequence[Row], summary: dict[str, Any], *,
                 figure: bool = True) -> None:
    """results.csv, summary.json, summary.md and (``figure``) moves.png."""
    write_csv(rows, folder / "results.csv")
    _write_text(folder / "summary.json", json.dumps(summary, indent=2) + "\n")
    _write_text(folder / "summary.md", markdown(summary))
    if figure:
        moves_figure(rows, folder / "moves.png")
