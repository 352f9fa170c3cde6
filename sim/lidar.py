"""A planar 360-ray LIDAR like the LDS-01, cast with one ``rayTestBatch`` per scan.

Rays start at ``range_min_m`` from the sensor (outside the robot's 0.105 m radius) and only
test collision group ``hit_mask``. The simulator casts them in a client of their own that
holds the walls alone (:func:`sim.world.build_ray_world`), so they never hit the robot. A ray with
no return within [range_min, range_max] reads ``range_max + 1`` (JSON has no NaN/inf).
Noise is Gaussian with a seeded generator; noisy returns are kept within the valid range.
"""

from __future__ import annotations

import math

import numpy as np
import pybullet as pb

from mazebot.common.messages import LaserScan


class Lidar:
    """Ray geometry and noise of one scanner. Ray ``i`` points at ``i * 2 pi / rays``
    counter-clockwise from the robot's +x axis."""

    def __init__(self, client: int, *, rays: int = 360, range_min_m: float = 0.12,
                 range_max_m: float = 3.5, noise_sigma_m: float = 0.01, height_m: float = 0.17,
                 seed: int = 0, hit_mask: int = 1) -> None:
        self.client = client
        self.rays = rays
        self.range_min_m = range_min_m
        self.range_max_m = range_max_m
        self.noise_sigma_m = noise_sigma_m
        self.height_m = height_m
        self.hit_mask = hit_mask
        self.angle_increment_rad = 2.0 * math.pi / rays
        angles = np.arange(rays) * self.angle_increment_rad
        self._cos = np.cos(angles)
        self._sin = np.sin(angles)
        self._z = np.full(rays, height_m)
        self.rng = np.random.default_rng(seed)
        #: Body ids hit by the last cast (-1: no hit); for tests and diagnostics.
        self.last_hit_ids: list[int] = []

    def true_ranges(self, x_m: float, y_m: float, yaw_rad: float) -> np.ndarray:
        """Noise-free ranges (metres) from a sensor at (x, y) with heading yaw; no return is
        ``inf``."""
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        dx = self._cos * c - self._sin * s
        dy = self._cos * s + self._sin * c
        # Lists, not arrays: pybullet reads a sequence element by element.
        start = np.column_stack((x_m + dx * self.range_min_m, y_m + dy * self.range_min_m,
                                 self._z)).tolist()
        end = np.column_stack((x_m + dx * self.range_max_m, y_m + dy * self.range_max_m,
                               self._z)).tolist()
        # One thread: two cast 360 rays in 0.35 ms instead of 0.5 ms on an idle machine, but
        # in the stack the second core is the other services', and the simulator then took
        # more CPU per tick, not less (in the walls-only client, 0.44 ms against 0.38 ms).
        hits = pb.rayTestBatch(start, end, collisionFilterMask=self.hit_mask,
                               numThreads=1, physicsClientId=self.client)
        self.last_hit_ids = [h[0] for h in hits]
        ids = np.array(self.last_hit_ids, dtype=np.int64)
        fractions = np.array([h[2] for h in hits], dtype=float)
        ranges = self.range_min_m + fractions * (self.range_max_m - self.range_min_m)
        ranges[ids < 0] = np.inf
        return ranges

    def measure(self, x_m: float, y_m: float, yaw_rad: float) -> np.ndarray:
        """Noisy ranges as published: no return is ``range_max + 1``."""
        ranges = self.true_ranges(x_m, y_m, yaw_rad)
        hit = np.isfinite(ranges)
        noise = self.rng.normal(0.0, self.noise_sigma_m, self.rays) if self.noise_sigma_m else 0.0
        noisy = np.clip(ranges + noise, self.range_min_m, self.range_max_m)
        return np.where(hit, noisy, self.range_max_m + 1.0)

    def scan(self, stamp_ns: int, x_m: float, y_m: float, yaw_rad: float) -> LaserScan:
        return LaserScan(stamp_ns=stamp_ns, angle_min_rad=0.0,
                         angle_increment_rad=self.angle_increment_rad,
                         range_min_m=self.range_min_m, range_max_m=self.range_max_m,
                         ranges_m=self.measure(x_m, y_m, yaw_rad).tolist())
