"""Sweeps: planners over many mazes, on the grid or in physics, on the local cores or a Dask
cluster (docs/sweeps.md). :func:`mazebot.sweep` and ``mazebot sweep`` run them."""
