"""The controller service: the seed's PID loops turning the planner's waypoint into cmd_vel."""
