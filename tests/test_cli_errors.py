"""Bad files and flags: one line naming the file or flag, exit code 2, nothing started.

Called through the real entry point (``mazebot.common.cli.main``) in this process: every case
fails before a process or a run folder is made, which each test checks (no ``runs/`` in the
working folder, no supervisord socket)."""

from __future__ import annotations

import shlex
import socket
import time
from pathlib import Path

import pytest

from mazebot.common.cli import main
from mazebot.common.maze import Maze
from mazebot.common.mazeio import MAX_MAZE_BYTES, load_maze, save_maze, seed_maze_path
from mazebot.services.launch.config import StackConfig, stack_plan
from mazebot.services.launch.preflight import check_maze
from mazebot.sim.config import MAX_MAZE_SIDE


@pytest.fixture(scope="module")
def bad_inputs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp_path = tmp_path_factory.mktemp("bad")
    (tmp_path / "empty.txt").write_bytes(b"")
    (tmp_path / "blank.txt").write_text("\n  \n\t\n")
    # Open inside, walls around: parsed fast, refused for its size only.
    save_maze(Maze.empty(MAX_MAZE_SIDE + 1, 3, fill=0, boundary=1), tmp_path / "wide.txt")
    save_maze(Maze.empty(200, 200, fill=0, boundary=1), tmp_path / "big.txt")
    (tmp_path / "binary.toml").write_bytes(bytes(range(256)))
    (tmp_path / "huge.txt").write_bytes(b"o" * (MAX_MAZE_BYTES + 1))
    (tmp_path / "bad.toml").write_text("timeout_s = \n")
    (tmp_path / "nan.toml").write_text("timeout_s = nan\n")
    (tmp_path / "negative.toml").write_text("max_sim_s = -1.0\n")
    return tmp_path


@pytest.fixture
def files(bad_inputs: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """The folder of bad inputs; the cli runs in it (a run folder would go to runs/)."""
    monkeypatch.chdir(bad_inputs)
    return bad_inputs


# (argv, what the one line must name)
CASES = [
    (["run", "--maze", "empty.txt"], "empty.txt:1:1: empty maze file"),
    (["run", "--maze", "blank.txt"], "blank.txt:1:1: empty maze file"),
    (["run", "--maze", "big.txt"], f"--maze big.txt: a 200x200 maze is above the simulator's "
                                   f"limit of {MAX_MAZE_SIDE}x{MAX_MAZE_SIDE} cells"),
    (["run", "--maze", "wide.txt"], f"limit of {MAX_MAZE_SIDE}x{MAX_MAZE_SIDE}"),
    (["run", "--maze", "missing.txt"], "--maze: no such file missing.txt"),
    (["run", "--timeout", "-5"], "--timeout: expected a finite number of seconds > 0, got -5"),
    (["run", "--timeout", "nan"], "--timeout: expected a finite number of seconds > 0, got nan"),
    (["run", "--timeout", "inf"], "--timeout: expected a finite number of seconds > 0, got inf"),
    (["run", "--timeout", "0"], "--timeout: expected a finite number"),
    (["run", "--config", "binary.toml"], "binary.toml: not a TOML text file (byte 128 is not "
                                         "UTF-8)"),
    (["run", "--config", "bad.toml"], "bad.toml: invalid TOML"),
    (["run", "--config", "nan.toml"], "nan.toml: timeout_s must be a finite number > 0"),
    (["run", "--config", "negative.toml"], "negative.toml: max_sim_s must be a finite number"),
    (["run", "--config", "."], ".: cannot read config"),
    (["run", "--router", "udp/1.2.3.4:9"], "--router udp/1.2.3.4:9: cannot listen there"),
    (["run", "--router", "tcp/127.0.0.1"], "--router 'tcp/127.0.0.1': expected "
                                           "PROTOCOL/HOST:PORT"),
    (["up", "--config", "binary.toml"], "binary.toml: not a TOML text file"),
    (["maze", "show", "empty.txt"], "empty.txt:1:1: empty maze file"),
    # Not files: read without bound, they would never end.
    (["maze", "show", "/dev/zero"], "/dev/zero:0:0: not a regular file"),
    (["explore", "--maze", "/dev/zero"], "/dev/zero:0:0: not a regular file"),
    (["run", "--maze", "/dev/zero"], "/dev/zero:0:0: not a regular file"),
    (["maze", "show", "."], ".:0:0: not a regular file"),
    (["maze", "show", "huge.txt"], f"huge.txt:0:0: larger than {MAX_MAZE_BYTES} bytes"),
    (["maze", "gen", "--width", "5", "--height", "5", "--seed", "1", "--out",
      "/nonexistent/x"], "--out /nonexistent/x: no such folder /nonexistent"),
    (["maze", "gen", "--width", "5", "--height", "5", "--seed", "1", "--out", "."],
     "--out .: cannot write: Is a directory"),
    (["maze", "gen", "--width", "0", "--height", "5", "--seed", "1", "--out", "x.txt"],
     "--width: expected 1 to 1024 cells (a maze is at least 1x1), got 0"),
    (["maze", "gen", "--width", "5", "--height", "5", "--seed", "1", "--braid", "nan",
      "--out", "x.txt"], "--braid: expected a fraction in [0, 1], got nan"),
]


@pytest.mark.parametrize(("argv", "says"), CASES, ids=[" ".join(a) for a, _ in CASES])
def test_bad_input_is_one_line_and_exit_2(files: Path, capsys: pytest.CaptureFixture[str],
                                          argv: list[str], says: str) -> None:
    t0 = time.monotonic()
    code = main(argv)
    elapsed = time.monotonic() - t0
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert code == 2, (code, out, err)
    assert len(lines) == 1, err
    assert says in lines[0], lines[0]
    assert "Traceback" not in out + err
    # Refused before anything was started or made.
    assert not (files / "runs").exists()
    assert not (files / "runs" / "stack").exists() and not (files / "x.txt").exists()
    assert elapsed < 5.0, f"{argv}: {elapsed:.1f} s to refuse"


def test_a_router_port_in_use_is_refused_before_anything_starts(
        files: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A second stack on a router port in use (here a socket of ours) fails at once, naming
    the port, and starts nothing: no supervisord in its run folder."""
    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen(1)
        port = held.getsockname()[1]
        (files / "stack.toml").write_text(f'router = "tcp/127.0.0.1:{port}"\n'
                                          'services = ["router", "recorder"]\n')
        t0 = time.monotonic()
        assert main(["up", "--config", "stack.toml", "--run-dir", "second"]) == 2
        assert time.monotonic() - t0 < 5.0
        err = capsys.readouterr().err.strip().splitlines()
        assert err == [f"mazebot up: error: router tcp/127.0.0.1:{port}: cannot listen there: "
                       "the port is in use (another stack's router?)"]
        assert not (files / "second" / "supervisor.sock").exists()
        assert not (files / "second" / "supervisord.pid").exists()
        # mazebot run --router on that port: the same, before its run folder is made.
        assert main(["run", "--router", f"tcp/127.0.0.1:{port}"]) == 2
        assert f"--router tcp/127.0.0.1:{port}: cannot listen there: the port is in use" in \
            capsys.readouterr().err
        assert not (files / "runs").exists()


def test_a_maze_path_with_a_space_works(tmp_path: Path) -> None:
    """A maze path with a space is taken as it is: checked, shown, and passed to every
    program as one argument (supervisord splits its command lines as shlex does)."""
    maze = tmp_path / "my mazes" / "seed maze.txt"
    maze.parent.mkdir()
    maze.write_bytes(seed_maze_path().read_bytes())
    assert check_maze(maze, what="--maze").width == load_maze(seed_maze_path()).width
    assert main(["maze", "show", str(maze)]) == 0
    plan = stack_plan(StackConfig(maze=str(maze)), tmp_path / "run dir")
    conf = plan.supervisord_conf()
    for prog in ("range_detect", "planner", "sim"):
        line = next(ln for ln in conf.splitlines() if ln.startswith("command = ")
                    and f" {prog} " in ln)
        argv = shlex.split(line.removeprefix("command = ").replace("%%", "%"))
        assert argv[argv.index("--maze") + 1] == str(maze)
