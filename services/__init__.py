"""mazebot services: range detection, planner, controller, recorder, launch."""
