"""Running the whole stack: supervisord deployment, ``mazebot up/status/down/run``."""
