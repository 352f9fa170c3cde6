"""The shipped configuration (TOML, supervisord, zenoh JSON5, systemd units, Foxglove layout),
installed as package data and read through :mod:`importlib.resources`."""
