"""A private zenoh router for a tool that needs a bus of its own (e.g. replay into the
planner with nothing else running), and stopping child processes with escalation."""

from __future__ import annotations

import contextlib
import logging
import os
import socket
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

from . import security as S
from .errors import MazebotError
from .procwait import Child, ProcessWaitError, stop_process

log = logging.getLogger("mazebot.localrouter")

__all__ = ["PrivateRouter", "free_loopback_port", "local_router", "stop_process"]


def free_loopback_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class PrivateRouter(str):
    """A private router's endpoint (a ``str``), with the secrets folder its clients take
    their credentials from."""

    secrets: Path

    def __new__(cls, endpoint: str, secrets: Path) -> PrivateRouter:
        obj = super().__new__(cls, endpoint)
        obj.secrets = secrets
        return obj

    @property
    def endpoint(self) -> str:
        return str(self)

    def credentials(self, identity: str) -> str:
        """The credentials file of ``identity`` on this router."""
        return str(S.credentials_file(self.secrets, identity))


@contextlib.contextmanager
def local_router(*, ready_timeout_s: float = 30.0, attempts: int = 3,
                 namespace: str = "*", secrets: Path | None = None) -> Iterator[PrivateRouter]:
    """A zenoh router of our own on a free loopback port, for the duration of the block:
    yields its endpoint; stopped with SIGINT at the end (its exit code is checked). A router
    that exits before it is ready (e.g. the port was taken meanwhile) is retried on another
    port.

    It authenticates and enforces the ACL like every router: with the secrets folder
    ``secrets``, else $MAZEBOT_SECRETS's, else fresh ones for ``namespace`` (``*``: any
    one-chunk namespace) in a temporary folder removed afterwards."""
    with contextlib.ExitStack() as stack:
        folder = secrets or (Path(os.environ[S.SECRETS_ENV])
                             if os.environ.get(S.SECRETS_ENV) else None)
        if folder is None:
            folder = Path(stack.enter_context(
                tempfile.TemporaryDirectory(prefix="mazebot-router-"))) / "secrets"
            S.write_secrets(folder, namespace=namespace)
        last = ""
        for _ in range(attempts):
            endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
            args = [sys.executable, "-m", "mazebot.common.cli", "router", "--listen", endpoint,
                    "--secrets", str(folder)]
            log.info("starting a private router: %s", " ".join(args))
            router = Child(f"the private router on {endpoint}", args)
            try:
                router.wait_for("router ready", timeout_s=ready_timeout_s)
                break
            except ProcessWaitError as e:
                router.stop()
                last = str(e)
                log.warning("%s", last)
        else:
            raise MazebotError(last)
        try:
            yield PrivateRouter(endpoint, folder)
        finally:
            code = router.stop()
            if code == 0:
                log.info("private router %s stopped (exit 0)", endpoint)
            else:
                log.warning("the private router %s exited %d:\n%s", endpoint, code,
                            router.tail(2000))
