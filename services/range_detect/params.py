"""Tuning of wall detection: one frozen Struct shared by both sensing modes."""

from __future__ import annotations

from typing import Annotated

import msgspec

Metres = Annotated[float, msgspec.Meta(ge=0.0)]


class DetectorParams(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """How scans become wall knowledge. Lengths in metres, angles in degrees.

    The wall geometry (``wall_thickness_m``) must match the simulator's walls.
    """

    #: Expected rays per scan; a scan of another length is rejected.
    n_rays: Annotated[int, msgspec.Meta(ge=4)] = 360
    #: Walls are boxes centred on cell edges, this thick.
    wall_thickness_m: Metres = 0.05
    #: ``cell`` senses a cell's four walls within this distance of its centre (and ``lidar``
    #: gives that cell's walls decisive weight there). >= the planner's arrival tolerance.
    sense_radius_m: Metres = 0.15
    #: A return this far beyond a wall face (across the wall) still counts as a hit on it.
    hit_tol_m: Metres = 0.05
    #: A ray is known free up to its range minus this (about 5 sigma of range noise).
    free_tol_m: Metres = 0.05
    #: Hits and passes within this distance of an edge's ends (the posts) are ignored.
    end_margin_m: Metres = 0.1
    #: ``cell`` mode uses the rays within this angle of each side's normal.
    cell_window_deg: Annotated[float, msgspec.Meta(gt=0.0, lt=45.0)] = 20.0
    #: A scan observes an edge only with at least this many agreeing rays ...
    min_rays: Annotated[int, msgspec.Meta(ge=1)] = 2
    #: ... and at most this fraction of disagreeing ones.
    conflict_ratio: Annotated[float, msgspec.Meta(ge=0.0, lt=1.0)] = 0.2
    #: Fused score at which an edge is decided (+: wall, -: open). One ``lidar`` observation
    #: adds 1; a ``cell`` observation (the robot at the cell centre) adds this much.
    decide_score: Annotated[float, msgspec.Meta(gt=0.0)] = 2.0
    #: The score is clamped to +-this: how much counter-evidence a decided edge needs to flip.
    max_score: Annotated[float, msgspec.Meta(gt=0.0)] = 6.0
    #: ``lidar`` integrates a scan only after the robot moved this far since the last one it
    #: integrated: scans from one spot are not independent (turning in place adds nothing).
    min_travel_m: Metres = 0.02
