"""mazebot common layer: messages, topic registry, Zenoh bus, mazes, configuration, CLI."""
