"""The Foxglove layout of a fleet's recording (``<run dir>/foxglove-layout.json``): the
shipped single-robot layout (``deploy/foxglove/layout.json``) made for N robots: the 3D
panel shows the merged maze and every robot's body, scan (in its colour), plan, held cells
and trail; the command plot has every robot's linear speed; the log panel every robot's
events."""

from __future__ import annotations

import copy
import json
from collections.abc import Sequence
from typing import Any

from mazebot.common.config import deploy_path

from .fleetscene import FLEET_NAMESPACE
from .foxglove import PALETTE

SHIPPED = "foxglove/layout.json"


def _hex(rgba: tuple[float, float, float, float]) -> str:
    return "#" + "".join(f"{round(c * 255):02x}" for c in rgba[:3]) + "ff"


def fleet_layout(names: Sequence[str]) -> dict[str, Any]:
    """The layout for robots ``names`` (their namespaces)."""
    base: dict[str, Any] = json.loads(deploy_path(SHIPPED).read_text())
    out = copy.deepcopy(base)
    panels = out["configById"]
    three_d = panels["3D!maze"]
    single = three_d["topics"]
    topics: dict[str, Any] = {f"{FLEET_NAMESPACE}/foxglove/walls":
                              single["bot/foxglove/walls"]}
    for k, ns in enumerate(names):
        colour = _hex(PALETTE[k % len(PALETTE)])
        for what in ("robot", "plan", "scan", "trail"):
            entry = copy.deepcopy(single[f"bot/foxglove/{what}"])
            if what == "scan":
                entry["flatColor"] = colour
            if what == "trail":
                entry["gradient"] = [colour, colour]
            topics[f"{ns}/foxglove/{what}"] = entry
    three_d["topics"] = topics
    panels["Plot!cmdvel"]["paths"] = [
        {"value": f'"{ns}/cmd_vel".linear_mps', "enabled": True,
         "timestampMethod": "receiveTime", "label": f"{ns} linear (m/s)"} for ns in names]
    panels["Plot!errors"]["paths"] = [
        {"value": f'"{ns}/cmd_vel".distance_error_m', "enabled": True,
         "timestampMethod": "receiveTime", "label": f"{ns} distance error (m)"}
        for ns in names]
    # The log panel shows one topic: the first robot's (the fleet's outcome is there too).
    panels["RosOut!events"]["topicToRender"] = f"{names[0]}/foxglove/log"
    panels["RawMessages!status"]["topicPath"] = f"{names[0]}/foxglove/status"
    return out
