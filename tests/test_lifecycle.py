"""Process lifecycle: signals while connecting, a router that cannot start, orphans of a
killed supervisord, run folders of runs started in the same second. Real processes, a real
supervisord; every wait is on a line, a process exit or a pidfd, with a timeout."""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from mazebot.common.cli import main
from mazebot.common.security import SECRETS_ENV
from mazebot.services.launch.orphans import session_processes
from mazebot.services.launch.run import out_dir
from mazebot.services.launch.supervise import Supervisor
from tests.helpers import free_port, mazebot_cmd, start_process

#: How long a wait on an event (a line, an exit, a pidfd) may take before the test fails: a
#: bound for a failure only, far above what a loaded machine needs.
WAIT_S = 60.0
#: What `mazebot run` gives its router to come up before it fails (its _wait_router timeout).
ROUTER_WAIT_S = 30.0

#: Every service, with the arguments it needs besides the bus, and the signal it gets.
SERVICES = [
    ("controller", (), signal.SIGINT),
    ("planner", (), signal.SIGTERM),
    ("range_detect", (), signal.SIGINT),
    ("sim", (), signal.SIGTERM),
    ("recorder", ("--out", "{tmp}/run.mcap"), signal.SIGINT),
]


@pytest.mark.slow
def test_every_service_stops_on_a_signal_while_still_connecting(tmp_path: Path) -> None:
    """No router listens on the port: each service is still waiting for its first session
    (it has said so) when it is signalled, and exits 0, saying it stopped while connecting.
    A service retries a missing router for ever: only the signal can end it."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    procs = [(start_process(name, mazebot_cmd(name, "--connect", endpoint, *[
        a.format(tmp=tmp_path) for a in extra]), log_dir=tmp_path), sig)
        for name, extra, sig in SERVICES]
    try:
        for proc, _ in procs:
            proc.wait_for_line("no router at", timeout_s=WAIT_S)
        for proc, sig in procs:
            proc.popen.send_signal(sig)
        for proc, sig in procs:
            try:
                code = proc.child.wait_exit(timeout_s=WAIT_S)
            except subprocess.TimeoutExpired:
                raise AssertionError(
                    f"timed out after {WAIT_S:g}s waiting for {proc.name} to exit on "
                    f"{signal.Signals(sig).name}:\n{proc.log_text()}") from None
            text = proc.log_text()
            assert code == 0, f"{proc.name} exited {code}:\n{text}"
            assert f"signal {int(sig)}: stopping" in text, text
            assert (f"{proc.name}: stop asked for while connecting to {endpoint}: exiting"
                    in text), text
            assert "Traceback" not in text, text
    finally:
        for proc, _ in procs:
            proc.stop(timeout_s=2.0)


@pytest.mark.slow
def test_a_router_that_cannot_start_fails_the_run_at_once(tmp_path: Path,
                                                          monkeypatch: pytest.MonkeyPatch,
                                                          capsys: pytest.CaptureFixture[str]
                                                          ) -> None:
    """A router config the router refuses (passes every check made before the start): the
    run fails with the router's own error as soon as the router has exited, not after the
    ROUTER_WAIT_S it would give a router still coming up, and leaves no process behind."""
    conf = tmp_path / "conf"
    (conf / "zenoh").mkdir(parents=True)
    (conf / "zenoh" / "router.json5").write_text("{ listen: not json5 ")
    (conf / "stack.toml").write_text('services = ["router", "recorder", "controller"]\n'
                                     "await_services = []\n")
    monkeypatch.chdir(tmp_path)
    t0 = time.monotonic()
    code = main(["run", "--config-dir", str(conf), "--out", "out"])
    elapsed = time.monotonic() - t0
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2, err
    # Half the router wait: ten times what the whole run (supervisord, the router's start
    # and failure, the shutdown) takes on an idle machine, yet short of the wait it skips.
    assert elapsed < ROUTER_WAIT_S / 2, f"{elapsed:.1f} s to fail: the router wait ran out?"
    assert err[-1].startswith("mazebot run: error: the router could not start: mazebot "
                              "router: error: "), err
    assert "router.json5: cannot load zenoh router config" in err[-1]
    assert str(tmp_path / "out" / "logs" / "router.log") in err[-1]
    sid_left = Supervisor(tmp_path / "out").socket.exists()
    assert not sid_left, "supervisord still up"


def _gone(pids: list[int], timeout_s: float) -> list[int]:
    """The pids still alive after waiting on their pidfds (an exited orphan no parent reaps
    stays a zombie: it counts as gone)."""
    fds = {}
    for pid in pids:
        try:
            fds[os.pidfd_open(pid)] = pid
        except ProcessLookupError:
            continue
    try:
        poller = select.poll()
        for fd in fds:
            poller.register(fd, select.POLLIN)
        deadline = time.monotonic() + timeout_s
        left = dict(fds)
        while left and (remaining := deadline - time.monotonic()) > 0:
            for fd, _ in poller.poll(remaining * 1000):
                poller.unregister(fd)
                left.pop(fd, None)
        return sorted(left.values())
    finally:
        for fd in fds:
            os.close(fd)


@pytest.mark.slow
def test_down_stops_the_orphans_of_a_killed_supervisord(tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str],
                                                         monkeypatch: pytest.MonkeyPatch
                                                         ) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv(SECRETS_ENV, raising=False)
    run_dir = tmp_path / "runs" / "stack"  # up's default, beside the tools
    stack = tmp_path / "stack.toml"
    view_port = free_port()
    router = f"tcp/127.0.0.1:{free_port()}"
    stack.write_text(f'router = "{router}"\nview_port = {view_port}\n'
                     'services = ["router", "recorder", "controller", "view"]\n')
    capsys.readouterr()
    assert main(["up", "--config", str(stack)]) == 0
    assert f"live view: ws://127.0.0.1:{view_port} " in capsys.readouterr().out
    # A tool beside the stack finds its credentials in the run folder: no flag needed.
    assert main(["topic", "list", "--connect", router, "--window", "0.5", "--all"]) == 0, \
        capsys.readouterr().err
    listed = capsys.readouterr().out
    assert "bot/odom" in listed and "controller" in listed, listed
    sup = Supervisor(run_dir)
    pids: dict[str, int] = {}
    try:
        pids = {p["name"]: p["pid"] for p in sup.processes()
                if p["pid"] > 0 and p["name"] != "crashguard"}  # pid 0: not started
        assert sorted(pids) == ["controller", "recorder", "router", "view"]
        supervisord = int((run_dir / "supervisord.pid").read_text())
        os.kill(supervisord, signal.SIGKILL)
        assert _gone([supervisord], WAIT_S) == [], "supervisord outlived its SIGKILL"
        left = {o.name: o.pid for o in session_processes(supervisord, sup.socket)}
        assert {n: left.get(n) for n in pids} == pids, "they outlive their supervisord"
        capsys.readouterr()
        assert main(["status"]) == 1  # says which still run, and what stops them
        said = capsys.readouterr().err
        assert "supervisord of runs/stack is gone, its programs still run:" in said, said
        assert all(f"{n} (pid {pid})" in said for n, pid in pids.items()), said
        assert "mazebot down --run-dir runs/stack stops them" in said, said
        capsys.readouterr()
        assert main(["down", "--run-dir", str(run_dir)]) == 0
        said = capsys.readouterr().out
        for name, pid in pids.items():
            assert f"{name} (pid {pid})" in said, said
        assert _gone(list(pids.values()), WAIT_S) == [], said
        # Nothing left to stop, and the run folder can hold a new stack.
        assert main(["down", "--run-dir", str(run_dir)]) == 1
    finally:
        for pid in pids.values():  # each is its own process group (supervisord's setpgrp)
            try:
                if pid > 0 and os.getpgid(pid) == pid:
                    os.killpg(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


def test_run_folders_of_runs_started_in_the_same_second_differ(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    got: list[Path] = []
    lock = threading.Lock()
    start = threading.Barrier(8)

    def make() -> None:
        start.wait(timeout=WAIT_S)
        folder = out_dir(None)
        with lock:
            got.append(folder)

    threads = [threading.Thread(target=make) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=WAIT_S)
    assert len(got) == 8 and len(set(got)) == 8, got
    assert all(f.is_dir() and f.parent == Path("runs") for f in got)


#: A process whose main thread waits on its StopFlag while the signal lands on another
#: thread (the kernel may deliver a process-directed signal to any thread: zenoh's, say).
SIGNAL_ON_ANOTHER_THREAD = """
import logging, signal, threading
logging.basicConfig(level=logging.INFO)
from mazebot.common.bus import StopFlag
stop = StopFlag().install()
parked = threading.Event()
other = threading.Thread(target=lambda: (parked.set(), threading.Event().wait(60)),
                         daemon=True)
other.start()
parked.wait()
signal.pthread_kill(other.ident, signal.SIGINT)
print("stopped" if stop.wait(20) else "still waiting", flush=True)
"""


def test_a_signal_landing_on_another_thread_still_stops_the_waiting_main_thread() -> None:
    """The main thread is blocked in a wait, where no Python signal handler runs until it
    wakes: the stop comes through the wakeup pipe, not from the handler."""
    out = subprocess.run([sys.executable, "-c", SIGNAL_ON_ANOTHER_THREAD], capture_output=True,
                         text=True, timeout=WAIT_S)
    assert out.stdout.strip() == "stopped", (out.stdout, out.stderr)
    assert "signal 2: stopping" in out.stderr
