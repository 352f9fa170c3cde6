"""The TurtleBot3-Burger-like differential-drive robot (``burger.urdf``) in pybullet."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import pybullet as pb

WHEEL_RADIUS_M = 0.033
WHEEL_SEPARATION_M = 0.160
ROBOT_RADIUS_M = 0.105
#: Height of base_link (the wheel axle) above the floor.
AXLE_HEIGHT_M = WHEEL_RADIUS_M


def urdf_path() -> Path:
    return Path(__file__).resolve().parent / "burger.urdf"


@dataclass(frozen=True)
class Pose2D:
    """Planar pose of base_link in the map frame: metres, radians (yaw CCW from +x)."""

    x_m: float
    y_m: float
    yaw_rad: float


def wheel_speeds(v_mps: float, w_radps: float, *, radius_m: float = WHEEL_RADIUS_M,
                 separation_m: float = WHEEL_SEPARATION_M) -> tuple[float, float]:
    """Left and right wheel angular speeds (rad/s) for a body velocity (m/s, rad/s)."""
    half = separation_m / 2.0
    return (v_mps - w_radps * half) / radius_m, (v_mps + w_radps * half) / radius_m


class Robot:
    """The robot body in one pybullet client: wheels velocity-controlled, caster frictionless,
    every link in collision group ``group`` (so the LIDAR's rays can skip it)."""

    def __init__(self, client: int, x_m: float, y_m: float, yaw_rad: float = 0.0, *,
                 wheel_torque_nm: float, group: int = 2) -> None:
        self.client = client
        self.wheel_torque_nm = wheel_torque_nm
        orn = pb.getQuaternionFromEuler((0.0, 0.0, yaw_rad))
        self.body_id = pb.loadURDF(str(urdf_path()), (x_m, y_m, AXLE_HEIGHT_M), orn,
                                   flags=pb.URDF_USE_IMPLICIT_CYLINDER, physicsClientId=client)
        names = {pb.getJointInfo(self.body_id, j, physicsClientId=client)[1].decode(): j
                 for j in range(pb.getNumJoints(self.body_id, physicsClientId=client))}
        self.left = names["wheel_left_joint"]
        self.right = names["wheel_right_joint"]
        self.caster = names["caster_back_joint"]
        for link in (-1, *names.values()):
            pb.setCollisionFilterGroupMask(self.body_id, link, group, 0xFFFF,
                                           physicsClientId=client)
        pb.changeDynamics(self.body_id, self.caster, lateralFriction=0.0, spinningFriction=0.0,
                          rollingFriction=0.0, physicsClientId=client)
        for wheel in (self.left, self.right):
            pb.changeDynamics(self.body_id, wheel, lateralFriction=1.0, spinningFriction=0.0,
                              rollingFriction=0.0, physicsClientId=client)
        info = pb.getDynamicsInfo(self.body_id, -1, physicsClientId=client)
        # getBasePositionAndOrientation reports the centre-of-mass frame; keep its inverse
        # local inertial frame to recover the URDF base_link frame.
        self._inv_inertial = pb.invertTransform(info[3], info[4])
        self.set_velocity(0.0, 0.0)

    def set_velocity(self, v_mps: float, w_radps: float) -> None:
        """Drive the wheels at the speeds that give body velocity (v, w)."""
        wl, wr = wheel_speeds(v_mps, w_radps)
        pb.setJointMotorControlArray(self.body_id, [self.left, self.right],
                                     pb.VELOCITY_CONTROL, targetVelocities=[wl, wr],
                                     forces=[self.wheel_torque_nm] * 2,
                                     physicsClientId=self.client)

    def pose(self) -> Pose2D:
        """True pose of base_link."""
        pos, orn = self._base_frame()
        yaw = pb.getEulerFromQuaternion(orn)[2]
        return Pose2D(pos[0], pos[1], yaw)

    def position3d(self) -> tuple[float, float, float]:
        pos, _ = self._base_frame()
        return (pos[0], pos[1], pos[2])

    def velocity(self) -> tuple[float, float]:
        """True body-frame forward speed (m/s) and yaw rate (rad/s)."""
        lin, ang = pb.getBaseVelocity(self.body_id, physicsClientId=self.client)
        yaw = self.pose().yaw_rad
        return lin[0] * math.cos(yaw) + lin[1] * math.sin(yaw), ang[2]

    def wheel_angles(self) -> tuple[float, float]:
        """Left and right wheel joint angles, radians (unwrapped)."""
        states = pb.getJointStates(self.body_id, [self.left, self.right],
                                   physicsClientId=self.client)
        return states[0][0], states[1][0]

    def _base_frame(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        com_pos, com_orn = pb.getBasePositionAndOrientation(self.body_id,
                                                            physicsClientId=self.client)
        pos, orn = pb.multiplyTransforms(com_pos, com_orn, *self._inv_inertial)
        return tuple(pos), tuple(orn)


class WheelOdometry:
    """Dead reckoning from wheel angles (midpoint integration), with optional calibration
    errors: the assumed radius and separation are the true ones times (1 + error)."""

    def __init__(self, start: Pose2D, angles: tuple[float, float], *,
                 radius_error: float = 0.0, separation_error: float = 0.0) -> None:
        self.x_m, self.y_m, self.yaw_rad = start.x_m, start.y_m, start.yaw_rad
        self.radius_m = WHEEL_RADIUS_M * (1.0 + radius_error)
        self.separation_m = WHEEL_SEPARATION_M * (1.0 + separation_error)
        self._last = angles
        self.v_mps = 0.0
        self.w_radps = 0.0

    def update(self, angles: tuple[float, float], dt_s: float) -> None:
        dl = (angles[0] - self._last[0]) * self.radius_m
        dr = (angles[1] - self._last[1]) * self.radius_m
        self._last = angles
        ds = (dl + dr) / 2.0
        dyaw = (dr - dl) / self.separation_m
        mid = self.yaw_rad + dyaw / 2.0
        self.x_m += ds * math.cos(mid)
        self.y_m += ds * math.sin(mid)
        self.yaw_rad = math.atan2(math.sin(self.yaw_rad + dyaw), math.cos(self.yaw_rad + dyaw))
        if dt_s > 0:
            self.v_mps, self.w_radps = ds / dt_s, dyaw / dt_s

    def pose(self) -> Pose2D:
        return Pose2D(self.x_m, self.y_m, self.yaw_rad)
