"""``mazebot plot pid RUN.mcap -o FILE.png``: the controller's errors and commands over time.

Reads a recording written by the recorder: channel ``<ns>/cmd_vel`` (message encoding
``json``, payload a :class:`VelocityCommand`) and, when present, ``<ns>/odom`` and
``<ns>/planner`` for the cross-track panel. Time is the messages' ``stamp_ns`` (simulation
time). An unfinished recording (recorder killed) is read up to its last complete chunk.
Samples a plot should not draw are skipped and counted on the output line: a number not
finite or past ±1e9, or a stamp far outside the run's time span (``Screen`` in
:mod:`mazebot.common.screen`).
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path
from typing import Any

import msgspec

from mazebot.common import topics as T
from mazebot.common.errors import BagError
from mazebot.common.messages import Odometry, Plan, VelocityCommand
from mazebot.common.recording import (
    DEFAULT_MAX_CHUNK_BYTES,
    BagMessage,
    add_max_chunk_arg,
    chunk_cap,
    iter_decoded,
    open_bag,
)
from mazebot.common.service import run_cli

from .core import NS_PER_S
from .metrics import cross_track

log = logging.getLogger("mazebot.plot")

_WANTED = (T.CMD_VEL, T.ODOM, T.PLANNER)


class PidRun(msgspec.Struct, kw_only=True):
    """The series a PID plot shows, in stamp order."""

    namespace: str
    commands: list[VelocityCommand]
    odoms: list[Odometry]
    plans: list[Plan]
    rejected: int = 0
    #: Samples left out as untrustworthy (not finite or huge, or stamped outside the run),
    #: and why, on one line.
    screened: int = 0
    screen_note: str = ""


def read_run(path: Path, *, namespace: str | None = None,
             max_chunk_bytes: int = DEFAULT_MAX_CHUNK_BYTES) -> PidRun:
    """The controller's messages in a recording; raises :class:`BagError` if ``path`` is not
    a readable MCAP file or holds no ``cmd_vel`` channel."""
    # open_bag raises BagError naming the file when it is not MCAP
    bag = open_bag(path, max_chunk_bytes=max_chunk_bytes)
    recording = iter_decoded(bag, namespace=namespace, topics=_WANTED)
    by_key: dict[str, list[tuple[BagMessage, Any]]] = {}
    for _, m, msg in recording:
        by_key.setdefault(m.topic, []).append((m, msg))
    wanted_suffixes = tuple("/" + t.suffix for t in _WANTED)
    recorded = [key for key in recording.counts if key.endswith(wanted_suffixes)]
    if not bag.complete:
        if not recorded:
            raise BagError(f"{path}: not a readable MCAP recording: {bag.error}")
        log.warning("%s: recording ends early (%s); using what was complete", path, bag.error)
    namespaces = sorted({key[: -len(T.CMD_VEL.suffix) - 1] for key in recorded
                         if key.endswith("/" + T.CMD_VEL.suffix)})
    if namespace is None:
        if len(namespaces) != 1:
            found = ", ".join(namespaces) or "none"
            raise BagError(f"{path}: need exactly one <ns>/{T.CMD_VEL.suffix} channel "
                           f"(found: {found}); pick one with --namespace")
        namespace = namespaces[0]
    elif T.CMD_VEL.key(namespace) not in recording.counts:
        raise BagError(f"{path}: no channel {T.CMD_VEL.key(namespace)} (found namespaces: "
                       f"{', '.join(namespaces) or 'none'})")
    screen = recording.screen()
    series = {t.name: sorted((msg for m, msg in by_key.get(t.key(namespace), [])
                              if screen.keep(m, msg)), key=lambda msg: msg.stamp_ns)
              for t in _WANTED}
    return PidRun(namespace=namespace, commands=series["cmd_vel"], odoms=series["odom"],
                  plans=series["planner"],
                  rejected=sum(recording.skipped[t.key(namespace)] for t in _WANTED),
                  screened=screen.total, screen_note=screen.summary())


def plot_pid(run: PidRun, out: Path, *, title: str = "") -> None:
    """Write the PNG: distance error, heading error, commands, and cross-track if known."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = [c.stamp_ns / NS_PER_S for c in run.commands]
    xt = cross_track(run.odoms, run.plans)
    rows = 4 if xt.errors_m else 3
    fig, axes = plt.subplots(rows, 1, sharex=True, figsize=(10, 2.3 * rows + 0.6))
    ax = axes[0]
    ax.plot(t, [c.distance_error_m for c in run.commands], color="tab:blue", lw=1)
    ax.set_ylabel("distance\nerror (m)")
    ax = axes[1]
    ax.plot(t, [c.heading_error_rad * 57.29577951308232 for c in run.commands],
            color="tab:orange", lw=1)
    for level in (30.0, -30.0):
        ax.axhline(level, color="grey", lw=0.6, ls="--")
    ax.set_ylabel("heading\nerror (deg)")
    ax = axes[2]
    ax.plot(t, [c.linear_mps for c in run.commands], color="tab:green", lw=1,
            label="linear (m/s)")
    ax.set_ylabel("linear (m/s)")
    ax2 = ax.twinx()
    ax2.plot(t, [c.angular_radps for c in run.commands], color="tab:red", lw=1,
             label="angular (rad/s)")
    ax2.set_ylabel("angular (rad/s)")
    ax.legend(loc="upper left", fontsize=8)
    ax2.legend(loc="upper right", fontsize=8)
    if xt.errors_m:
        ax = axes[3]
        ax.plot([s / NS_PER_S for s in xt.stamps_ns], xt.errors_m, color="tab:purple", lw=1)
        ax.set_ylabel("cross-track\n(m)")
        ax.set_title(f"cross-track mean {xt.mean_m:.3f} m, max {xt.max_m:.3f} m", fontsize=9)
    axes[-1].set_xlabel("simulation time (s)")
    fig.suptitle(title or f"controller: {run.namespace}/cmd_vel ({len(run.commands)} commands)")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    from mazebot.common.figfile import save_figure

    save_figure(fig, out, dpi=100)  # FigureError (a MazebotError) when out cannot be written


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mazebot plot", description="plots from a recorded run")
    sub = p.add_subparsers(dest="plot", required=True)
    pid = sub.add_parser("pid", help="distance/heading errors and commands over time")
    pid.add_argument("mcap", type=Path, help="recording (MCAP) of a run")
    pid.add_argument("-o", "--output", type=Path, required=True, help="PNG to write")
    pid.add_argument("--namespace", "--ns", default=None,
                     help="robot namespace (default: the only one recorded)")
    pid.add_argument("--title", default="")
    add_max_chunk_arg(pid)
    p.add_argument("--log-level", default="INFO")
    return p


def _main(args: argparse.Namespace) -> int:
    run = read_run(args.mcap, namespace=args.namespace,
                   max_chunk_bytes=chunk_cap(args))
    if not run.commands:
        raise BagError(f"{args.mcap}: channel {T.CMD_VEL.key(run.namespace)} has no messages"
                       + (f" to plot (skipped {run.screen_note})" if run.screened else ""))
    plot_pid(run, args.output, title=args.title)
    print(f"wrote {args.output} ({len(run.commands)} commands"
          f"{f', {run.rejected} malformed skipped' if run.rejected else ''}"
          f"{f'; skipped {run.screened}: {run.screen_note}' if run.screened else ''})")
    return 0


def cli(argv: list[str] | None = None) -> int:
    """``mazebot plot pid RUN.mcap -o FILE.png [--namespace NS]``."""
    return run_cli("mazebot plot", _main, parser(), argv)
