"""The processes of a stack whose supervisord is gone (killed with SIGKILL, say): found by
session, stopped by process group.

A daemonised supervisord is a session leader, and every program it starts stays in its
session (supervisord gives each its own process group, not its own session): the session id
is supervisord's pid, kept in ``<run dir>/supervisord.pid``, and it outlives supervisord for
as long as one of its processes lives (Linux does not hand out a pid still used as a session
id). Only processes that supervisord started for this run folder are taken: supervisord
puts its socket's URL in each program's environment (``SUPERVISOR_SERVER_URL``), so another
stack's processes, or an unrelated session that got the number later, are never touched.
Linux only (``/proc``); elsewhere nothing is found.
"""

from __future__ import annotations

import os
import select
import signal
import time
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Orphan:
    pid: int
    pgid: int
    name: str

    def __str__(self) -> str:
        return f"{self.name} (pid {self.pid})"


def _stat(pid: int) -> tuple[int, int] | None:
    """(process group, session) of ``pid``, None if it is gone (or a zombie: it has exited,
    only its parent has not collected it)."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text.rsplit(")", 1)[1].split()  # after "pid (comm)": state ppid pgrp session
    if fields[0] in ("Z", "X"):
        return None
    return int(fields[2]), int(fields[3])


def program_name(argv: list[str]) -> str:
    """The mazebot program an argv runs ("" if none): ``... -m mazebot.common.cli NAME`` or
    ``... -m mazebot.services.launch.crashguard``."""
    for i, arg in enumerate(argv):
        if arg == "mazebot.common.cli" and i + 1 < len(argv):
            return argv[i + 1]
        if arg.startswith("mazebot.") and argv[i - 1 : i] == ["-m"]:
            return arg.rsplit(".", 1)[-1]
    return ""


def _supervisor_env(pid: int) -> dict[str, str]:
    """The ``SUPERVISOR_*`` variables of ``pid``'s environment (empty if unreadable)."""
    try:
        raw = Path(f"/proc/{pid}/environ").read_bytes()
    except OSError:
        return {}
    pairs = (item.partition("=") for item in raw.decode(errors="replace").split("\0"))
    return {k: v for k, _, v in pairs if k.startswith("SUPERVISOR_")}


def session_processes(sid: int, socket: Path) -> list[Orphan]:
    """The processes in session ``sid`` that the supervisord of ``socket`` started, this
    process excepted."""
    found = []
    proc = Path("/proc")
    if not proc.is_dir():
        return []
    for entry in proc.iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        pid = int(entry.name)
        st = _stat(pid)
        if st is None or st[1] != sid:
            continue
        env = _supervisor_env(pid)
        if env.get("SUPERVISOR_SERVER_URL") != f"unix://{socket}":
            continue
        try:
            argv = (entry / "cmdline").read_bytes().decode(errors="replace").split("\0")
        except OSError:
            continue
        found.append(Orphan(pid, st[0], env.get("SUPERVISOR_PROCESS_NAME")
                            or program_name(argv) or "?"))
    return sorted(found, key=lambda o: o.pid)


def supervisord_session(run_dir: Path) -> int | None:
    """The session id of the run folder's supervisord (its pid), from its pid file."""
    try:
        text = (run_dir / "supervisord.pid").read_text().strip()
    except OSError:
        return None
    return int(text) if text.isdigit() else None


def _wait_gone(pids: list[int], timeout_s: float) -> list[int]:
    """Wait (on pidfds, no polling) until every pid has exited; the ones left."""
    fds = {}
    for pid in pids:
        try:
            fds[pid] = os.pidfd_open(pid)
        except (OSError, AttributeError):  # gone already (or no pidfd: not Linux)
            continue
    try:
        poller = select.poll()
        for fd in fds.values():
            poller.register(fd, select.POLLIN)
        left = dict(fds)
        deadline = time.monotonic() + timeout_s
        while left and (remaining := deadline - time.monotonic()) > 0:
            for fd, _ in poller.poll(remaining * 1000):
                poller.unregister(fd)
                left = {p: f for p, f in left.items() if f != fd}
        return sorted(left)
    finally:
        for fd in fds.values():
            os.close(fd)


def stop_orphans(orphans: list[Orphan], *, timeout_s: float = 10.0) -> list[Orphan]:
    """SIGINT to each orphan's process group (a graceful stop: the recorder finishes its
    file), SIGKILL to whatever is left after ``timeout_s``; returns those still alive."""
    for sig, wait_s in ((signal.SIGINT, timeout_s), (signal.SIGKILL, 5.0)):
        for o in orphans:
            try:
                if o.pgid == o.pid:  # its own group (supervisord's programs): all of it
                    os.killpg(o.pgid, sig)
                else:
                    os.kill(o.pid, sig)
            except ProcessLookupError:
                pass
        left = set(_wait_gone([o.pid for o in orphans], wait_s))
        orphans = [o for o in orphans if o.pid in left]
        if not orphans:
            break
    return orphans
