"""``mazebot view``: the running stack, live, in Foxglove (WebSocket protocol)."""
