"""The planner service: the seed's BFS, A*, D* Lite and flood fill over the tri-state wall
map, the grid-level explorer, and the node that answers each tick with a Plan."""
