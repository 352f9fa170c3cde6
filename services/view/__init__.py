"""``mazebot view``: the running stack, live, in Foxglove (WebSocket protocol)."""


def view_line(url: str) -> str:
    """What a run or ``up`` prints of its live view."""
    return f"live view: {url} (Foxglove: Open connection, Foxglove WebSocket)"
