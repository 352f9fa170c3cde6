"""mazebot: a ROS-free maze-robot stack, as a library (docs/api.md)."""

__version__ = "0.1.0"
