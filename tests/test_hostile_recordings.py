"""Recordings as untrusted input: MCAP files built here record by record, with the lies a
hostile or corrupt file tells (a chunk that inflates to gigabytes, sizes of 2**63, lengths
past the end of the file, random bytes, forged extremes in well-formed messages), read by
every tool that reads a recording: ``bag info``, ``bag export --ros2``, ``plot pid`` and
``replay`` (onto the bus, and ``--into planner``).

Each malformed file must end the command at once with one line naming the file and what was
wrong (exit 2), in bounded memory; a forged sample in a well-formed file is skipped and
counted, and the command says how many it skipped."""

from __future__ import annotations

import json
import math
import random
import struct
import subprocess
import sys
import zlib
from collections.abc import Callable
from pathlib import Path

import lz4.frame
import msgspec
import pytest
import zstandard
from mcap.writer import Writer

from mazebot.common import topics as T
from mazebot.common.errors import BagError
from mazebot.common.messages import (
    Odometry,
    Plan,
    VelocityCommand,
    WallMap,
    encode,
    json_schema,
)
from mazebot.common.recording import DEFAULT_MAX_CHUNK_BYTES, iter_decoded, read_bag
from mazebot.common.screen import MAX_MAGNITUDE, SPAN_MARGIN_NS, plausible, run_span
from mazebot.services.controller import plot
from mazebot.services.recorder import baginfo, replay
from mazebot.services.recorder.replay_planner import planner_ticks
from mazebot.services.ros2 import bag as ros2bag
from tests.helpers import python_env
from tests.recorder_samples import TICK_NS, lockstep_run

MIB = 1 << 20
GIB = 1 << 30

# ----- MCAP records, byte by byte (the format's own layout, so each can lie) ---------------
MAGIC = b"\x89MCAP0\r\n"


def _str(text: str) -> bytes:
    b = text.encode()
    return struct.pack("<I", len(b)) + b


def record(opcode: int, body: bytes) -> bytes:
    return struct.pack("<BQ", opcode, len(body)) + body


def header() -> bytes:
    return record(0x01, _str("") + _str("hostile"))


def schema(sid: int, name: str) -> bytes:
    return record(0x03, struct.pack("<H", sid) + _str(name) + _str("jsonschema")
                  + struct.pack("<I", 2) + b"{}")


def channel(cid: int, sid: int, topic: str) -> bytes:
    return record(0x04, struct.pack("<HH", cid, sid) + _str(topic) + _str("json")
                  + struct.pack("<I", 0))


def message(cid: int, stamp_ns: int, data: bytes) -> bytes:
    return record(0x05, struct.pack("<HIQQ", cid, 0, stamp_ns, stamp_ns) + data)


def chunk(records: bytes, *, declared: int, compression: str = "zstd", crc: int = 0,
          stored: int | None = None) -> bytes:
    """A chunk record: ``records`` as given (already compressed), ``declared`` its stated
    uncompressed size, ``stored`` the stated length of ``records`` (default: the truth)."""
    n = len(records) if stored is None else stored
    return record(0x06, struct.pack("<QQQI", 0, 0, declared, crc) + _str(compression)
                  + struct.pack("<Q", n) + records)


def footer() -> bytes:
    return record(0x02, struct.pack("<QQI", 0, 0, 0)) + MAGIC


def opening() -> bytes:
    """Magic, header, and an odom channel (id 1) of namespace bot."""
    return MAGIC + header() + schema(1, "mazebot.Odometry") + channel(1, 1, "bot/odom")


def zeros_frame(*, content_size: int | None, inflates_to: int) -> bytes:
    """A zstd frame of zero bytes, by hand: RLE blocks of 128 KiB, 4 bytes each, so 1 GiB
    costs 32 KiB and no compression time. ``content_size``: what its header states (None:
    nothing), whatever it really inflates to."""
    block = 128 * 1024
    if content_size is None:
        head = bytes([0x00, 0x38])  # no content size; window 128 KiB
    else:
        head = bytes([0xC0, 0x38]) + struct.pack("<Q", content_size)
    n = inflates_to // block
    blocks = (((1 if i == n - 1 else 0) | 1 << 1 | block << 3).to_bytes(3, "little") + b"\0"
              for i in range(n))
    return b"\x28\xb5\x2f\xfd" + head + b"".join(blocks)


ODOM = encode(Odometry(stamp_ns=0, x_m=0.5, y_m=0.5, yaw_rad=0.0))


def good_records(n: int = 3) -> bytes:
    return b"".join(message(1, k * TICK_NS, ODOM) for k in range(n))


def bomb(declared: int, inflates_to: int) -> bytes:
    """One zstd chunk declaring ``declared`` bytes whose frame inflates to ``inflates_to``
    (and says so in its header)."""
    frame = zeros_frame(content_size=inflates_to, inflates_to=inflates_to)
    return opening() + chunk(frame, declared=declared) + footer()


def write(tmp_path: Path, data: bytes, name: str = "hostile.mcap") -> Path:
    path = tmp_path / name
    path.write_bytes(data)
    return path


# Each: a malformed file and what its error must say.
def _lz4_bomb() -> bytes:
    return opening() + chunk(lz4.frame.compress(b"\0" * (16 * MIB)), declared=MIB,
                             compression="lz4") + footer()


def _cut_frame() -> bytes:
    whole = zstandard.compress(good_records(200))
    return opening() + chunk(whole[:len(whole) // 2], declared=len(good_records(200))) \
        + footer()


def _bad_crc() -> bytes:
    inner = good_records()
    return opening() + chunk(zstandard.compress(inner), declared=len(inner),
                             crc=zlib.crc32(inner) ^ 1) + footer()


def _inner_length_lies() -> bytes:
    inner = bytearray(good_records())
    inner[1:9] = struct.pack("<Q", 1 << 40)  # the first message claims a TiB
    return opening() + chunk(zstandard.compress(bytes(inner)), declared=len(inner)) + footer()


def _undeclared_channel() -> bytes:
    inner = message(9, 0, ODOM)
    return opening() + chunk(zstandard.compress(inner), declared=len(inner)) + footer()


def _random_after_magic() -> bytes:
    rng = random.Random(7)
    body = bytes(rng.randrange(256) for _ in range(4096))
    return MAGIC + (b"\x44" + body[1:])  # a first opcode that is no header's


MALFORMED: dict[str, tuple[Callable[[], bytes], str]] = {
    "4 GiB declared": (lambda: opening() + chunk(zeros_frame(content_size=4 * GIB,
                                                              inflates_to=MIB),
                                                  declared=4 * GIB) + footer(),
                       "declares 4096.0 MiB uncompressed, over the 256.0 MiB cap per chunk"),
    "2**63 declared": (lambda: opening() + chunk(b"x" * 10, declared=2**63) + footer(),
                       f"declares {2**63} bytes uncompressed, over the 256.0 MiB cap"),
    "stored length past the end": (lambda: opening() + chunk(b"x" * 10, declared=10,
                                                             stored=2**62) + footer(),
                                   f"its records claim {2**62} bytes, past the end of the "
                                   "chunk"),
    "declared size a lie": (lambda: bomb(MIB, 64 * MIB), "inflates past its declared 1.0 MiB"),
    "frame states no size": (lambda: opening() + chunk(
        zeros_frame(content_size=None, inflates_to=64 * MIB), declared=MIB) + footer(),
        "inflates past its declared 1.0 MiB"),
    "lz4 bomb": (_lz4_bomb, "inflates past its declared 1.0 MiB"),
    "cut compressed data": (_cut_frame, "inflates to 0 bytes, not its declared"),
    "bad crc": (_bad_crc, "fails its CRC check"),
    "unknown compression": (lambda: opening() + chunk(b"abc", declared=3, compression="xz")
                            + footer(), "unsupported compression 'xz'"),
    "inner length past the chunk": (_inner_length_lies, "declares 1099511627776 bytes, past "
                                    "the end of the chunk"),
    "undeclared channel": (_undeclared_channel, "a message on channel 9"),
    "random bytes": (_random_after_magic, "not an MCAP recording"),
}


@pytest.mark.parametrize("kind", list(MALFORMED))
def test_a_malformed_recording_is_one_bag_error_naming_the_file(tmp_path: Path,
                                                                kind: str) -> None:
    make, says = MALFORMED[kind]
    path = write(tmp_path, make())
    with pytest.raises(BagError) as e:
        read_bag(path)
    assert str(e.value).startswith(f"{path}: ") and says in str(e.value), str(e.value)
    assert "\n" not in str(e.value)
    with pytest.raises(BagError):  # the streaming reader of the plots and summaries too
        list(iter_decoded(path, namespace=None, topics=T.TOPICS))


def _commands(path: Path, out: Path) -> dict[str, tuple[Callable[[list[str]], int],
                                                      list[str]]]:
    return {"bag info": (baginfo.cli, ["info", str(path)]),
            "bag export": (ros2bag.cli, ["--ros2", str(path), str(out)]),
            "plot": (plot.cli, ["pid", str(path), "-o", str(out / "pid.png")]),
            "replay": (replay.cli, [str(path), "--into", "planner", "--no-progress"])}


@pytest.mark.parametrize("kind", ["4 GiB declared", "2**63 declared",
                                  "stored length past the end", "random bytes", "bad crc"])
def test_every_reading_command_fails_on_one_line_with_exit_2(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], kind: str) -> None:
    path = write(tmp_path, MALFORMED[kind][0]())
    out = tmp_path / "out"
    for name, (cli, argv) in _commands(path, out).items():
        assert cli(argv) == 2, name
        err = capsys.readouterr().err.strip()
        assert err.startswith(f"mazebot {name.split()[0]}") and ": error: " in err, err
        assert str(path) in err and "\n" not in err, err
        assert not out.exists(), f"{name} left {out}"


# The probe runs the commands (argv lists, JSON) one after the other in a fresh interpreter
# and prints, per command, its exit code, its stderr, the CPU seconds it took (user and
# system: unlike wall time, not stretched by other tests on the same CPUs) and the process's
# peak RSS so far in KiB (a peak no command passed is one no command reached). The peak is
# the kernel's high-water mark of this interpreter's own memory (VmHWM), not getrusage's
# ru_maxrss: Linux carries that one over an exec, so it would report the pytest worker the
# probe was forked from, if that worker ever had more resident.
PROBE = """
import contextlib, io, json, resource, sys
from mazebot.common.cli import main

def cpu():
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime

def peak_kib():
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmHWM:"))

for argv in json.loads(sys.argv[1]):
    err = io.StringIO()
    before = cpu()
    with contextlib.redirect_stderr(err):
        code = main(argv)
    print(json.dumps([code, err.getvalue(), cpu() - before, peak_kib()]), flush=True)
"""


@pytest.mark.slow
def test_a_decompression_bomb_ends_each_command_fast_in_bounded_memory(
        tmp_path: Path) -> None:
    """The default cap, a chunk that declares just under it (so it is inflated) and a frame
    that states and inflates to 1 GiB: the reader stops at the cap, each command in well
    under 5 s and 500 MB (the 4 GiB declared case is refused before inflating anything)."""
    path = write(tmp_path, bomb(DEFAULT_MAX_CHUNK_BYTES - MIB, GIB))
    out = tmp_path / "out"
    commands = {"bag info": ["bag", "info", str(path)],
                "bag export": ["bag", "export", "--ros2", str(path), str(out)],
                "plot pid": ["plot", "pid", str(path), "-o", str(out / "pid.png")],
                "replay": ["replay", str(path), "--into", "planner", "--no-progress"]}
    done = subprocess.run([sys.executable, "-c", PROBE, json.dumps(list(commands.values()))],
                          env=python_env(), capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    results = [json.loads(line) for line in done.stdout.splitlines()]
    assert len(results) == len(commands), done.stdout
    for name, (code, err, cpu_s, peak_kib) in zip(commands, results, strict=True):
        err = err.strip()
        assert code == 2, (name, err)
        assert "\n" not in err and "inflates past its declared 255.0 MiB" in err, (name, err)
        assert err.startswith(f"mazebot {name.split()[0]}") and str(path) in err, err
        assert cpu_s < 5.0, f"{name} took {cpu_s:.1f} s of CPU"
        assert peak_kib / 1024 < 500, f"{name}: the peak reached {peak_kib / 1024:.0f} MB"
    assert not out.exists()


def test_the_cap_is_a_keyword_and_a_flag(tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    inner = good_records(12_000)
    assert MIB < len(inner) < 2 * MIB
    path = write(tmp_path, opening() + chunk(zstandard.compress(inner), declared=len(inner))
                 + footer())
    assert len(read_bag(path).messages) == 12_000  # under the default cap
    with pytest.raises(BagError, match="over the 1.0 MiB cap per chunk"):
        read_bag(path, max_chunk_bytes=MIB)
    assert baginfo.cli(["info", str(path), "--max-chunk-mib", "1"]) == 2
    assert "--max-chunk-mib raises it" in capsys.readouterr().err
    assert baginfo.cli(["info", str(path), "--max-chunk-mib", "2"]) == 0
    assert "Messages:          12000" in capsys.readouterr().out


def test_a_record_past_the_end_of_the_file_is_a_truncation_not_an_error(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A recorder killed mid-write leaves a last record cut short: whatever its length says
    (2**62 here), what came before is recovered, as ``bag info``'s exit 3 says."""
    inner = good_records(5)
    data = (opening() + chunk(zstandard.compress(inner), declared=len(inner))
            + struct.pack("<BQ", 0x06, 2**62) + b"\0" * 40)
    path = write(tmp_path, data)
    bag = read_bag(path)
    assert len(bag.messages) == 5 and not bag.complete
    assert "declares 4611686018427387904 bytes, past the end of the file" in bag.error
    assert baginfo.cli(["info", str(path)]) == baginfo.EXIT_TRUNCATED
    assert "Recovered 5 messages in 1 complete chunks" in capsys.readouterr().err


@pytest.mark.parametrize("content", ["random bytes", "unreadable chunk", "nothing whole"])
def test_export_of_nothing_readable_fails_and_writes_no_bag(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], content: str) -> None:
    data = {"random bytes": _random_after_magic(),
            "unreadable chunk": opening() + chunk(b"not zstd at all", declared=100) + footer(),
            "nothing whole": opening() + struct.pack("<BQ", 0x06, 10_000) + b"\0" * 50,
            }[content]
    path = write(tmp_path, data)
    out = tmp_path / "bag"
    assert ros2bag.cli(["--ros2", str(path), str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("mazebot bag export: error: ") and "\n" not in err, err
    assert "wrote" not in err and not out.exists()


# ----- forged extremes in well-formed messages ------------------------------------------------
NS = "bot"
TICKS = 40
FAR_FUTURE_NS = 2**62  # the largest stamp a message may carry


def forged_run(path: Path) -> dict[str, int]:
    """A lockstep run of TICKS ticks, plus forged samples: odometry and a command of 1e308,
    a command stamped in the far future, and a payload of 1e999 (no JSON float: it does not
    decode). Returns the forgeries per kind."""
    f = open(path, "wb")  # noqa: SIM115 - closed below
    w = Writer(f, chunk_size=4096)
    w.start(profile="", library="test")
    channels: dict[str, int] = {}

    def put(topic: T.Topic, stamp: int, data: bytes) -> None:
        if topic.name not in channels:
            sid = w.register_schema(name=f"mazebot.{topic.type.__name__}",
                                    encoding="jsonschema",
                                    data=json.dumps(json_schema(topic.type)).encode())
            channels[topic.name] = w.register_channel(topic=topic.key(NS),
                                                      message_encoding="json", schema_id=sid)
        w.add_message(channels[topic.name], log_time=stamp, publish_time=stamp, data=data)

    w.add_metadata("mazebot", {"namespace": NS, "planner": "astar"})
    for topic, msg in lockstep_run(TICKS):
        put(topic, msg.stamp_ns, encode(msg))
        if msg.stamp_ns == 20 * TICK_NS and topic is T.CMD_VEL:
            s = msg.stamp_ns
            put(T.ODOM, s, b'{"stamp_ns":%d,"x_m":1e308,"y_m":-1e308,"yaw_rad":0}' % s)
            put(T.CMD_VEL, s, b'{"stamp_ns":%d,"linear_mps":1e308,"angular_radps":0,'
                              b'"distance_error_m":1e308,"heading_error_rad":0}' % s)
            put(T.CMD_VEL, s, b'{"stamp_ns":%d,"linear_mps":1e999,"angular_radps":0}' % s)
            put(T.ODOM, FAR_FUTURE_NS, encode(Odometry(stamp_ns=FAR_FUTURE_NS, x_m=0.5,
                                                       y_m=0.5, yaw_rad=0.0)))
            put(T.CMD_VEL, FAR_FUTURE_NS, encode(VelocityCommand(
                stamp_ns=FAR_FUTURE_NS, linear_mps=0.1, angular_radps=0.0)))
    w.finish()
    f.close()
    return {"huge": 2, "future": 2, "undecodable": 1}


def test_plot_pid_skips_forged_extremes_and_says_how_many(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "run.mcap"
    forged_run(path)
    run = plot.read_run(path)
    assert len(run.commands) == TICKS and len(run.odoms) == TICKS
    assert run.screened == 4 and run.rejected == 1
    assert all(abs(c.linear_mps) < 1 and c.stamp_ns < TICKS * TICK_NS for c in run.commands)
    png = tmp_path / "pid.png"
    assert plot.cli(["pid", str(path), "-o", str(png)]) == 0
    line = capsys.readouterr().out.strip()
    assert png.read_bytes().startswith(b"\x89PNG")
    assert f"({TICKS} commands, 1 malformed skipped; skipped 4: " in line, line
    assert "2 with a number not finite or past ±1e9 on bot/cmd_vel, bot/odom" in line, line
    assert "2 stamped outside the run's time span" in line, line


def test_bag_info_rates_ignore_a_far_future_stamp(tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "run.mcap"
    forged_run(path)
    assert baginfo.cli(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "Duration:          3.900 s" in out, out
    assert "Outliers:          2 stamped outside the run's time span" in out, out
    odom = next(ln for ln in out.splitlines() if ln.strip().startswith("bot/odom "))
    assert " 42 " in odom, odom  # every record is counted
    # bag info reads no payload: the 1e308 odom counts, inside the span; the future one not
    info = baginfo.bag_info(path)
    assert info.rate_hz("bot/odom") == pytest.approx(40 / 3.9)
    assert info.rate_hz("bot/scan") == pytest.approx(5.0)
    assert info.outside == 2 and info.end_ns == (TICKS - 1) * TICK_NS


def test_replays_leave_forged_samples_out(tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "run.mcap"
    forged_run(path)
    bag = read_bag(path)
    items = replay.bus_messages(bag)
    stamps = [m.log_time_ns for _, m in items]
    assert max(stamps) == (TICKS - 1) * TICK_NS  # pacing would wait 146 years otherwise
    assert sum(1 for t, _ in items if t is T.ODOM) == TICKS
    err = capsys.readouterr().err
    assert "left out 1 recorded message that does not decode" in err, err
    assert "left out 4 recorded messages: 2 with a number not finite" in err, err
    ticks = planner_ticks(bag)
    assert len(ticks.ticks) == TICKS and ticks.screened == 2  # odom's two forgeries


def test_export_skips_forged_samples_and_counts_them(tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]
                                                     ) -> None:
    path = tmp_path / "run.mcap"
    forged_run(path)
    out = tmp_path / "bag"
    assert ros2bag.cli(["--ros2", str(path), str(out)]) == 0
    text = capsys.readouterr().out
    assert "skipped 4: 2 with a number not finite" in text, text
    counts = ros2bag.summary_counts(out)
    assert counts[f"/{NS}/odom"][1] == TICKS and counts[f"/{NS}/cmd_vel"][1] == TICKS


# ----- the rules themselves ------------------------------------------------------------------
def test_run_span_keeps_a_run_and_fences_off_far_stamps() -> None:
    run = [k * TICK_NS for k in range(1000)]
    span = run_span(run)
    assert span is not None and all(s in span for s in run)
    # up to a fifth of the stamps forged far out moves no fence past them
    forged = run + [FAR_FUTURE_NS] * 200 + [10**15] * 40
    span = run_span(forged)
    assert span is not None and all(s in span for s in run)
    assert FAR_FUTURE_NS not in span and 10**15 not in span
    # a burst of messages on a few ticks moves no fence: the run keeps its end
    skewed = [0] * 3000 + [TICK_NS] * 3000 + run
    span = run_span(skewed)
    assert span is not None and run[-1] in span
    # a short recording keeps its ends (the margin), and nothing is no span
    for few in ([5], [0, TICK_NS], [0, TICK_NS, 2 * TICK_NS], [0, 9 * TICK_NS]):
        span = run_span(few)
        assert span is not None and all(s in span for s in few)
        assert span.end_ns - few[-1] >= SPAN_MARGIN_NS - 9 * TICK_NS
    assert run_span([]) is None


@pytest.mark.parametrize("msg, ok", [
    (Odometry(stamp_ns=FAR_FUTURE_NS, x_m=1e6, y_m=-3.0, yaw_rad=math.pi), True),
    (msgspec.structs.replace(Odometry(stamp_ns=0, x_m=0, y_m=0, yaw_rad=0), x_m=1e308), False),
    (VelocityCommand(stamp_ns=0, linear_mps=0.0, angular_radps=-MAX_MAGNITUDE * 2), False),
    (Plan(stamp_ns=0, status="exploring", path=[(0, 0), (10**12, 1)], next_x_m=0,
          next_y_m=0, planner="a"), False),
    (Plan(stamp_ns=0, status="exploring", path=[(0, 0), (3, 1)], next_x_m=0.5,
          next_y_m=1.5, planner="a"), True),
    (WallMap(stamp_ns=0, width=2, height=2, cell_size_m=1.0, h_walls=[-1] * 6,
             v_walls=[1] * 6, version=0), True),
])
def test_plausible_checks_every_number_but_the_stamp(msg: msgspec.Struct, ok: bool) -> None:
    assert plausible(msg) is ok


def test_plausible_rejects_nan_and_inf_in_lists() -> None:
    from mazebot.common.messages import LaserScan

    scan = LaserScan(stamp_ns=0, angle_min_rad=0.0, angle_increment_rad=0.1, range_min_m=0.1,
                     range_max_m=3.5, ranges_m=[1.0] * 36)
    assert plausible(scan)
    for bad in (math.nan, math.inf, -1e300):
        scan.ranges_m[10] = bad  # past the checks of decoding, as a caller's own struct can be
        assert not plausible(scan), bad
