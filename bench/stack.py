"""``mazebot bench stack``: the whole stack in lockstep on a maze, through the real processes
(or ``--bus memory``, in one process): simulated time over wall time counted over the
stepping (first tick to last) and over the whole run (start-up, shutdown and figures
included), per planner/sensing, repeated. Every run checks that the recording holds every
message the services published. ``--profile`` prints where each tick's time goes."""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any

import msgspec

from mazebot.common import timing
from mazebot.common import topics as T
from mazebot.services.launch import tickprofile
from mazebot.services.launch.config import StackConfig, load_stack_config, sim_tick_ns
from mazebot.services.launch.monitor import StackRun
from mazebot.services.launch.result import BusName


def recorded_counts(run_dir: Path, namespace: str) -> Counter[str]:
    """Messages per topic in the run's recordings."""
    from mazebot.common.recording import iter_decoded
    from mazebot.services.launch.summary import recordings

    it = iter_decoded(recordings(run_dir), namespace=namespace, topics=list(T.TOPICS))
    for _ in it:
        pass
    out: Counter[str] = Counter()
    for key, n in it.counts.items():
        t = T.topic_for_key(key, namespace)
        if t is not None:
            out[t.name] += n
    return out


def one_run(cfg: StackConfig, *, bus: BusName, profile: bool,
            tick_ns: int) -> dict[str, Any]:
    """One run with every service timed; its figures (and the profile's lines)."""
    with tempfile.TemporaryDirectory(prefix="mazebot-bench-") as d:
        folder = Path(d) / "timing"
        os.environ[timing.ENV] = str(folder)  # inherited by supervisord and its programs
        try:
            t_start = time.monotonic()
            stack = StackRun(cfg, Path(d) / "run", quiet=True, bus=bus)
            cpu: dict[str, float] = {}
            try:
                stack.start()
                stack.watch()
                if stack.supervisor is not None:
                    for p in stack.supervisor.processes():
                        if p.get("pid"):
                            cpu[p["name"]] = tickprofile.proc_cpu_s(p["pid"])
            finally:
                stack.stop()
            timing.dump_all()  # the in-process run's services (the processes dumped on exit)
            s = stack.finish().as_dict()
            s["command_wall_s"] = time.monotonic() - t_start
            timings = tickprofile.load(folder)
            s["published"] = tickprofile.published(timings)
            s["recorded"] = recorded_counts(Path(d) / "run", cfg.namespace)
            s["profile"] = tickprofile.report(timings, tick_ns=tick_ns, cpu_by_program=cpu,
                                              stepping_wall_s=s["stepping_wall_s"],
                                              lockstep=cfg.mode == "lockstep"
                                              ) if profile else []
        finally:
            os.environ.pop(timing.ENV, None)
    return s


def lost_line(s: dict[str, Any]) -> str:
    """"" when the recording has every published message, else what differs."""
    pub, rec = s["published"], s["recorded"]
    diff = {t: (pub.get(t, 0), rec.get(t, 0)) for t in set(pub) | set(rec)
            if pub.get(t, 0) != rec.get(t, 0)}
    return "" if not diff else "; ".join(f"{t}: published {p}, recorded {r}"
                                         for t, (p, r) in sorted(diff.items()))


def cli(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="mazebot bench stack", description=__doc__)
    p.add_argument("--maze", default="", help="maze file (default: the seed maze)")
    p.add_argument("--repeat", type=int, default=2)
    p.add_argument("--configs", nargs="+", default=["seed:cell", "dstar:lidar"],
                   help="planner:sensing pairs")
    p.add_argument("--bus", choices=("zenoh", "memory"), default="zenoh")
    p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep",
                   help="realtime: give --max-sim-s too (the run takes that long)")
    p.add_argument("--max-sim-s", type=float, default=0.0, metavar="S",
                   help="end each run at this simulated time (0: at the goal)")
    p.add_argument("--profile", action="store_true",
                   help="print where each tick's time goes (segments of the tick's path, "
                        "each service's phases, CPU per process)")
    p.add_argument("--config-dir", type=Path, default=None, metavar="DIR",
                   help="config folder whose files override the shipped deploy/ files (to "
                        "compare a setting, e.g. a recorder.toml with nice = 0)")
    a = p.parse_args(argv)
    base = load_stack_config(None, config_dir=a.config_dir)
    tick_ns = sim_tick_ns(base)
    print(f"{'planner':<10} {'sensing':<7} {'moves':>5} {'sim s':>7} {'stepping s':>10} "
          f"{'x stepping':>10} {'command s':>9} {'x command':>9}  recording")
    worst = float("inf")
    lost = 0
    for pair in a.configs:
        planner, sensing = pair.split(":")
        factors = []
        for _ in range(a.repeat):
            cfg = msgspec.structs.replace(base, maze=a.maze, planner=planner, sensing=sensing,
                                          router="auto", timeout_s=600, mode=a.mode)
            if a.max_sim_s > 0:
                cfg = msgspec.structs.replace(cfg, max_sim_s=a.max_sim_s)
            s = one_run(cfg, bus=a.bus, profile=a.profile, tick_ns=tick_ns)
            step_x = s["sim_time_s"] / max(s["stepping_wall_s"], 1e-9)
            cmd_x = s["sim_time_s"] / s["command_wall_s"]
            missing = lost_line(s)
            lost += bool(missing)
            factors.append(step_x)
            print(f"{planner:<10} {sensing:<7} {s['moves']:>5} {s['sim_time_s']:>7.1f} "
                  f"{s['stepping_wall_s']:>10.2f} {step_x:>9.1f}x {s['command_wall_s']:>9.2f} "
                  f"{cmd_x:>8.1f}x  {missing or 'every published message recorded'}",
                  flush=True)
            for line in s["profile"]:
                print(line, flush=True)
        worst = min(worst, min(factors))
        print(f"{planner:<10} {sensing:<7} median {statistics.median(factors):.1f}x real time "
              f"over the stepping, {len(factors)} runs ({a.bus} bus)")
    print(f"slowest run: {worst:.1f}x real time over the stepping; runs with messages not "
          f"recorded: {lost}")
    return 1 if lost else 0


if __name__ == "__main__":
    sys.exit(cli(sys.argv[1:]))
