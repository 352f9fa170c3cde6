"""The pybullet simulator service: maze world, TurtleBot3-Burger-like robot, LIDAR, odometry.

``sim.core.Simulation`` runs without Zenoh (tests, benchmarks); ``sim.node`` wires it to the
bus, in lockstep (it waits for each tick's command) or in real time.
"""
