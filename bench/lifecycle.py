"""Lifecycle timings: how fast processes answer a signal while connecting, how fast a run
with a router that cannot start fails, how fast ``mazebot down`` stops orphans.

    mazebot bench lifecycle [--trials 3]

1. Each service started against a port where no router listens, signalled (SIGINT, then
   SIGTERM on the next trial) once it has said it is retrying: seconds from the signal to
   its exit (code 0 expected).
2. ``mazebot run`` with a router config the router refuses, and with ``--router
   udp/1.2.3.4:9`` (not this host's address): seconds from the start to exit 2.
3. ``mazebot up`` (router, recorder, controller), SIGKILL to its supervisord, ``mazebot
   down``: seconds ``down`` takes to stop the orphans.
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from mazebot.common.pipeline import PIPELINE

CLI = [sys.executable, "-m", "mazebot.common.cli"]
#: The pipeline's services with a bus session, each with what it needs on its command line
#: beyond the bus flags (the recorder: a file of its own per run).
SERVICES = {s.name: (["--out", "{tmp}/run{k}.mcap"] if "{recording}" in s.args else [])
            for s in PIPELINE if s.bus and not s.optional}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def signal_while_connecting(name: str, sig: signal.Signals, tmp: Path, k: int
                            ) -> tuple[float, int]:
    args = [a.format(tmp=tmp, k=k) for a in SERVICES[name]]
    p = subprocess.Popen([*CLI, name, "--connect", f"tcp/127.0.0.1:{free_port()}", *args],
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                         env={**os.environ, "PYTHONUNBUFFERED": "1"})
    assert p.stdout is not None
    for line in p.stdout:  # bounded by the process: it prints this, or exits
        if "no router at" in line:
            break
    t0 = time.monotonic()
    p.send_signal(sig)
    try:
        code = p.wait(timeout=10)
    except subprocess.TimeoutExpired:
        p.kill()
        code = p.wait(timeout=10)
    return time.monotonic() - t0, code


def timed(argv: list[str], *, cwd: Path) -> tuple[float, int, str]:
    t0 = time.monotonic()
    r = subprocess.run(argv, cwd=cwd, capture_output=True, text=True, timeout=120)
    return time.monotonic() - t0, r.returncode, (r.stderr.strip().splitlines() or [""])[-1]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="mazebot bench lifecycle",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=3)
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="mazebot-bench-") as d:
        tmp = Path(d)
        print("1. signal -> exit while connecting (s)")
        for name in SERVICES:
            times, codes = [], set()
            for k in range(a.trials):
                sig = signal.SIGINT if k % 2 == 0 else signal.SIGTERM
                t, code = signal_while_connecting(name, sig, tmp, k)
                times.append(t)
                codes.add(code)
            print(f"   {name:<13} median {statistics.median(times):.2f}  max {max(times):.2f}"
                  f"  exit codes {sorted(codes)}")
        conf = tmp / "conf"
        (conf / "zenoh").mkdir(parents=True)
        (conf / "zenoh" / "router.json5").write_text("{ listen: not json5 ")
        print("2. mazebot run with a router that cannot start (s to exit)")
        for what, argv in (("router config refused", [*CLI, "run", "--config-dir", str(conf),
                                                     "--out", str(tmp / "r1")]),
                           ("--router udp/1.2.3.4:9", [*CLI, "run", "--router",
                                                       "udp/1.2.3.4:9"])):
            t, code, last = timed(argv, cwd=tmp)
            print(f"   {what:<24} {t:5.2f}  exit {code}: {last[:100]}")
        print("3. mazebot down after SIGKILL to supervisord (s)")
        stack = tmp / "stack.toml"
        stack.write_text(f'router = "tcp/127.0.0.1:{free_port()}"\n'
                         'services = ["router", "recorder", "controller"]\n')
        run_dir = tmp / "stack"
        t, code, last = timed([*CLI, "up", "--config", str(stack), "--run-dir", str(run_dir)],
                              cwd=tmp)
        print(f"   up                       {t:5.2f}  exit {code}")
        os.kill(int((run_dir / "supervisord.pid").read_text()), signal.SIGKILL)
        t0 = time.monotonic()
        r = subprocess.run([*CLI, "down", "--run-dir", str(run_dir)], capture_output=True,
                           text=True, timeout=60)
        print(f"   down                     {time.monotonic() - t0:5.2f}  exit {r.returncode}: "
              f"{r.stdout.strip()[:120]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
