"""The shipped configuration files decode strictly and agree where they must."""

from __future__ import annotations

from pathlib import Path

import pytest
from mazebot.common.config import deploy_path, load_config
from mazebot.common.errors import ConfigError
from mazebot.services.controller.core import ControllerConfig
from mazebot.services.launch.config import ALL_SERVICES, load_stack_config
from mazebot.services.planner.node import PlannerConfig
from mazebot.services.range_detect.node import RangeConfig
from mazebot.sim.config import SimConfig


def test_every_service_config_decodes() -> None:
    sim = load_config(deploy_path("sim.toml"), SimConfig)
    rng = load_config(deploy_path("range_detect.toml"), RangeConfig)
    planner = load_config(deploy_path("planner.toml"), PlannerConfig)
    ctl = load_config(deploy_path("controller.toml"), ControllerConfig)
    stack = load_stack_config(None)
    assert set(stack.services) == set(ALL_SERVICES)
    # Range detection models the simulator's walls: the two must describe the same world.
    assert rng.detector.wall_thickness_m == sim.wall_thickness_m
    # Cell sensing must have decided a cell's walls by the tick the planner sees arrival.
    assert rng.detector.sense_radius_m >= planner.arrive_tol_m
    # The controller's hold zone sits inside the planner's arrival tolerance, or the robot
    # would stop short of arriving.
    assert ctl.reached_tolerance_m < planner.arrive_tol_m
    # The report's gains are the defaults.
    assert (ctl.distance.kp, ctl.distance.ki, ctl.distance.kd) == (1.5, 0.5, 0.5)
    assert (ctl.heading.kp, ctl.heading.ki, ctl.heading.kd) == (1.5, 0.0, 0.5)


def test_host_configs_decode() -> None:
    for name in ("hosts/robot.toml", "hosts/workstation.toml"):
        cfg = load_stack_config(deploy_path(name))
        assert set(cfg.services) <= set(ALL_SERVICES), name


def test_a_bad_value_names_the_file_and_field(tmp_path: Path) -> None:
    p = tmp_path / "controller.toml"
    p.write_text("[distance]\nkp = 'fast'\n")
    with pytest.raises(ConfigError, match=r"controller\.toml: .*\$\.distance\.kp"):
        load_config(p, ControllerConfig)
    p.write_text("no_such_option = 1\n")
    with pytest.raises(ConfigError, match=r"no_such_option"):
        load_config(p, ControllerConfig)
