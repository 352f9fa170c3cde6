"""Where each lockstep tick's time goes, from the timings every process of a profiled run
wrote (:mod:`mazebot.common.timing`, ``$MAZEBOT_PROFILE``).

A tick is followed along its critical path: the simulator publishes ``odom`` k, range
detection has its last input of tick k (``recv``), begins its step (``ready``) and publishes
``obstacles`` k (``sent``), then the planner, the controller, and the simulator receives
``cmd_vel`` k and publishes ``odom`` k+1. Each stretch is one segment: a hop (put to the
receiving callback: encoding is in the sender's segment, the router and the wire in the
hop), a hand-off (the callback to the step: decoding, the checks and the join; with a node
run with ``inline=False``, the inbox and the thread switch too) or a service's step and
publishing. The segments add up to the tick.
"""

from __future__ import annotations

import json
import statistics
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mazebot.common.pipeline import tick_chain

#: The tick's path: who publishes what, in order (the pipeline's); the simulator closes the
#: loop.
CHAIN = tick_chain()


@dataclass
class ServiceTiming:
    service: str
    cpu_s: float = 0.0
    wall_s: float = 0.0
    phases: dict[str, list[float]] = field(default_factory=dict)
    first: dict[tuple[str, str, int], int] = field(default_factory=dict)
    sent: Counter[str] = field(default_factory=Counter)
    #: stamp -> the first arrival instant of each input topic of that stamp
    recv: dict[int, dict[str, int]] = field(default_factory=dict)


def load(folder: Path) -> dict[str, ServiceTiming]:
    """Every timing file in ``folder``, merged per service (a restarted one has several)."""
    out: dict[str, ServiceTiming] = {}
    for path in sorted(folder.glob("*.json")):
        data: dict[str, Any] = json.loads(path.read_text())
        st = out.setdefault(data["service"], ServiceTiming(data["service"]))
        st.cpu_s += data["cpu_s"]
        st.wall_s = max(st.wall_s, data["wall_s"])
        for name, (secs, n) in data["phases"].items():
            p = st.phases.setdefault(name, [0.0, 0])
            p[0] += secs
            p[1] += n
        for event, topic, stamp, wall in data["marks"]:
            k = (event, topic, stamp)
            if k not in st.first or wall < st.first[k]:
                st.first[k] = wall
            if event == "sent":
                st.sent[topic] += 1
            elif event == "recv":
                by_topic = st.recv.setdefault(stamp, {})
                by_topic[topic] = min(wall, by_topic.get(topic, wall))
        for name, (_secs, n) in data["phases"].items():
            if name.startswith("put_raw "):
                st.sent[name.removeprefix("put_raw ")] += int(n)
    return out


def published(timings: dict[str, ServiceTiming]) -> Counter[str]:
    """Messages published per topic by every timed service (re-sent ones included)."""
    total: Counter[str] = Counter()
    for st in timings.values():
        total.update(st.sent)
    return total


def segments(timings: dict[str, ServiceTiming], *, tick_ns: int) -> dict[str, list[float]]:
    """Per segment, its duration in ms for every tick followed end to end."""
    need = [s for s, _ in CHAIN]
    if any(s not in timings for s in need):
        return {}
    sim = timings["sim"]
    out: dict[str, list[float]] = defaultdict(list)
    stamps = sorted(st for (ev, tp, st) in sim.first if ev == "sent" and tp == "odom")
    for s in stamps:
        start = sim.first.get(("sent", "odom", s))
        end = sim.first.get(("sent", "odom", s + tick_ns))
        if start is None or end is None:
            continue
        row: list[tuple[str, float]] = []
        prev = start
        ok = True
        for svc, topic in CHAIN[1:]:
            st = timings[svc]
            ready = st.first.get(("ready", svc, s))
            sent = st.first.get(("sent", topic, s))
            if ready is None or sent is None:
                ok = False
                break
            arrivals = [w for w in st.recv.get(s, {}).values() if w <= ready]
            last = max(arrivals) if arrivals else ready
            row += [(f"hop to {svc}", last - prev), (f"{svc} hand-off", ready - last),
                    (f"{svc} step and publish", sent - ready)]
            prev = sent
        cmd = sim.first.get(("recv", "cmd_vel", s))
        if not ok or cmd is None:
            continue
        row += [("hop to sim", cmd - prev), ("sim: ack, physics, publish", end - cmd)]
        for name, ns in row:
            out[name].append(ns / 1e6)
        out["tick"].append((end - start) / 1e6)
    return out


def scan_to_cmd_ms(timings: dict[str, ServiceTiming]) -> list[float]:
    """Per scan, ms from the simulator's put of it to the arrival of the command stamped
    like it, at the simulator (both instants in the simulator's process)."""
    sim = timings.get("sim")
    if sim is None:
        return []
    out = []
    for (ev, topic, stamp), t_scan in sim.first.items():
        if ev == "sent" and topic == "scan":
            t_cmd = sim.first.get(("recv", "cmd_vel", stamp))
            if t_cmd is not None:
                out.append((t_cmd - t_scan) / 1e6)
    return out


def p50_p99(values: list[float]) -> tuple[float, float]:
    """The median and the 99th percentile (nearest rank) of non-empty ``values``."""
    q = sorted(values)
    return q[len(q) // 2], q[min(len(q) - 1, int(len(q) * .99))]


def report(timings: dict[str, ServiceTiming], *, tick_ns: int,
           cpu_by_program: dict[str, float] | None = None,
           stepping_wall_s: float = 0.0, lockstep: bool = True) -> list[str]:
    """The profile as printed lines: the tick's segments (mean, p50, p99 ms, share of the
    tick; lockstep only: in realtime a service answers without waiting for its joined
    inputs, so the tick has no one path), the scan-to-command latency, then each service's
    phases per tick, then CPU per process."""
    lines: list[str] = []
    seg = segments(timings, tick_ns=tick_ns) if lockstep else {}
    ticks = len(seg.get("tick", []))
    if ticks:
        mean_tick = statistics.fmean(seg["tick"])
        lines.append(f"tick critical path over {ticks} ticks: mean {mean_tick:.2f} ms "
                     f"({tick_ns / 1e6 / mean_tick:.1f}x real time while stepping)")
        lines.append(f"  {'segment':<32} {'mean ms':>8} {'p50':>7} {'p99':>7} {'share':>6}")
        for name, vals in seg.items():
            if name == "tick":
                continue
            mean = statistics.fmean(vals)
            p50, p99 = p50_p99(vals)
            lines.append(f"  {name:<32} {mean:>8.3f} {p50:>7.3f} {p99:>7.3f} "
                         f"{mean / mean_tick:>6.1%}")
    else:
        lines.append("tick critical path: none (realtime, or no tick followed end to end)")
    lat = scan_to_cmd_ms(timings)
    if lat:
        p50, p99 = p50_p99(lat)
        lines.append(f"scan to cmd_vel (the simulator's scan put to its command of the same "
                     f"stamp arriving) over {len(lat)} scans: p50 {p50:.3f} ms, "
                     f"p99 {p99:.3f} ms")
    n_ticks = max(ticks or (timings["sim"].sent["odom"] if "sim" in timings else 0), 1)
    lines.append(f"phases per tick (ms, summed over the run / {n_ticks} ticks; count per tick)")
    for svc in sorted(timings):
        st = timings[svc]
        parts = [f"{name} {secs * 1e3 / n_ticks:.3f} ({n / n_ticks:.1f})"
                 for name, (secs, n) in sorted(st.phases.items(), key=lambda kv: -kv[1][0])]
        lines.append(f"  {svc:<13} cpu {st.cpu_s * 1e3 / n_ticks:6.2f} ms/tick: "
                     + ", ".join(parts))
    if cpu_by_program:
        total = sum(cpu_by_program.values())
        wall = stepping_wall_s or 1.0
        lines.append(f"CPU per process over the run ({total:.2f} s in all, "
                     f"{total / wall:.2f} cores busy over {wall:.2f} s of stepping):")
        lines.append("  " + ", ".join(f"{k} {v:.2f} s" for k, v in
                                       sorted(cpu_by_program.items(), key=lambda kv: -kv[1])))
    return lines


def proc_cpu_s(pid: int) -> float:
    """User + system CPU seconds of a live process (Linux /proc), 0 if gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    import os

    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
