"""``mazebot router``: a Zenoh router (a Python session in router mode) from a config file."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

import zenoh

from .bus import StopFlag, configure_logging
from .config import deploy_path
from .errors import ConfigError

log = logging.getLogger("mazebot.router")


def router_config(config_file: Path, *, listen: list[str] | None = None,
                  connect: list[str] | None = None) -> zenoh.Config:
    """A router config from a JSON5 file, with listen/connect endpoints overridden."""
    try:
        conf = zenoh.Config.from_file(str(config_file))
    except (OSError, zenoh.ZError) as e:
        raise ConfigError(f"{config_file}: cannot load zenoh router config: {e}") from e
    conf.insert_json5("mode", '"router"')
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(listen))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(connect))
    return conf


def main(config_file: Path, *, listen: list[str] | None = None,
         connect: list[str] | None = None) -> int:
    conf = router_config(config_file, listen=listen, connect=connect)
    stop = StopFlag().install()
    with zenoh.open(conf) as session:
        log.info("router %s listening on %s", session.zid(), listen or "config endpoints")
        print(f"router ready zid={session.zid()}", flush=True)
        stop.wait()
    log.info("router stopped")
    return 0


def cli(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="mazebot router", description=__doc__)
    p.add_argument("--config", type=Path, default=None,
                   help="zenoh router config (JSON5; default zenoh/router.json5 of the config "
                        "folder or deploy/)")
    p.add_argument("--config-dir", type=Path, default=None, metavar="DIR",
                   help="config folder whose files override the shipped deploy/ files")
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable)")
    p.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="another router to connect to (multi-host; repeatable)")
    p.add_argument("--log-level", default="INFO")
    a = p.parse_args(argv)
    configure_logging(a.log_level)
    try:
        config = a.config or deploy_path("zenoh/router.json5", config_dir=a.config_dir)
        return main(config, listen=a.listen, connect=a.connect)
    except ConfigError as e:
        print(f"mazebot router: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(cli())
