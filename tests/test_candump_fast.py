"""The vectorized replay reader gives exactly what the frame-by-frame reader gives: the same
(t_us, can_id, data) sequence, the same errors (same line numbers), the frames before a bad line
delivered first."""
from __future__ import annotations

import io
import random

import pytest

from drivers import candump, candump_fast
from drivers.candump import CandumpFormatError, LogFrame, format_line


def _rows(stream_text: str) -> list[tuple[int, int, bytes]]:
    return [(f.t_us, f.can_id, f.data) for f in candump.read_rx(io.StringIO(stream_text))]


def _fast_rows(stream_text: str) -> list[tuple[int, int, bytes]]:
    return [r for cols in candump_fast.iter_columns(io.StringIO(stream_text)) for r in zip(*cols)]


def _random_log(rng: random.Random, n: int, odd_every: int = 0) -> str:
    lines = []
    t = rng.randrange(0, 10**7)
    for k in range(n):
        t += rng.randrange(0, 3_000_000)          # crosses decades of seconds: the width changes
        data = bytes(rng.randrange(256) for _ in range(8))
        f = LogFrame(t, "can0", rng.randrange(0x800), data)
        if odd_every and k % odd_every == 0:
            kind = rng.randrange(5)
            if kind == 0:
                f = LogFrame(t, "can0", rng.randrange(1 << 29), data[:rng.randrange(9)], extended=True)
            elif kind == 1:
                f = LogFrame(t, "vcan1", f.can_id, data)
            elif kind == 2:
                f = LogFrame(t, "can0", f.can_id, b"", remote=True, remote_dlc=3)
            elif kind == 3:
                lines.append("\n")                  # blank line
            else:
                f = LogFrame(t, "can0", f.can_id, data[:3])
        line = format_line(f)
        if not f.remote and rng.random() < 0.05:
            line = line[:line.index("#") + 1] + line[line.index("#") + 1:].lower()   # lower-case data
        lines.append(line + "\n")
    return "".join(lines)


@pytest.mark.parametrize("odd_every", [0, 997, 50, 3])
def test_same_frames_as_the_frame_by_frame_reader(odd_every):
    text = _random_log(random.Random(odd_every), 7000, odd_every)
    assert _fast_rows(text) == _rows(text)
    assert _fast_rows(text.rstrip("\n")) == _rows(text.rstrip("\n"))   # last line without newline


def test_a_simulated_log_takes_the_vectorized_path(tmp_path, monkeypatch):
    text = _random_log(random.Random(1), 3 * candump_fast.CHUNK_LINES)
    slow = []
    orig = candump_fast._slow
    monkeypatch.setattr(candump_fast, "_slow", lambda lines, n, sk: slow.append(n) or orig(lines, n, sk))
    p = tmp_path / "bus.log"
    p.write_text(text)
    assert [r for c in candump_fast.iter_columns(p) for r in zip(*c)] == _rows(text)
    assert len(slow) <= 3     # only chunks where the seconds' width changes


@pytest.mark.parametrize("bad", ["(1.000000) can0 12G#00\n", "(1.000000) can0 123#000\n",
                                 "(1.000000) can0 123##00\n", "(1.0000000) can0 123#00\n",
                                 "(1.000000) can0 abc#00\n", "(1.000000) can0 123#0\u0661\n"])
def test_bad_line_same_error_after_the_same_frames(bad):
    text = _random_log(random.Random(7), 3000)
    # a bad line of the same width as its neighbours, in the second chunk
    lines = text.splitlines(keepends=True)
    lines[2500] = bad
    text = "".join(lines)
    got_rows = []
    with pytest.raises(CandumpFormatError) as fast_err:
        for cols in candump_fast.iter_columns(io.StringIO(text)):
            got_rows.extend(zip(*cols))
    want_rows = []
    with pytest.raises(CandumpFormatError) as slow_err:
        for f in candump.read_rx(io.StringIO(text)):
            want_rows.append((f.t_us, f.can_id, f.data))
    assert str(fast_err.value) == str(slow_err.value)
    assert "line 2501" in str(fast_err.value)
    assert got_rows == want_rows and len(got_rows) == 2500


def test_lenient_reading_skips_and_counts_the_same_lines():
    lines = _random_log(random.Random(5), 5000, 97).splitlines(keepends=True)
    for k in (10, 2500, 2501, 4000):
        lines[k] = lines[k][: len(lines[k]) // 2] + "\n"          # cut lines
    lines[3000] = "(1.000000) can0 1\udcff3#00\n"               # a non-ASCII byte (surrogateescape)
    text = "".join(lines)
    sk_fast, sk_slow = candump.SkippedLines(), candump.SkippedLines()
    fast = [r for c in candump_fast.iter_columns(io.StringIO(text), sk_fast) for r in zip(*c)]
    slow = [(f.t_us, f.can_id, f.data) for f in candump.read_rx(io.StringIO(text), sk_slow)]
    assert fast == slow and sk_fast.count == sk_slow.count >= 4
    assert [e.lineno for e in sk_fast.first] == [e.lineno for e in sk_slow.first]


def test_same_width_line_of_another_shape_is_not_misread():
    # "(10.000000) can 123#.." has the width of "(1.000000) can0 123#..": columns differ
    text = "(1.000000) can0 123#0011\n" * 5 + "(10.000000) can 123#0011\n" + "(2.000000) can0 7FF#\n"
    assert _fast_rows(text) == _rows(text)


def test_replay_of_columns_makes_the_calls_replay_of_frames_makes(tmp_path):
    from drivers.firmware_host import replay, replay_columns
    from firmware_py.codec import Codec
    from firmware_py.config import default_config
    from firmware_py.loop import Firmware
    from tools.sim.harness import sim_frames

    _, frames = sim_frames(duration=30.0)      # > 20000 frames: progress is called
    p = tmp_path / "bus.log"
    p.write_text("".join(format_line(LogFrame(f.t_us, "can0", f.can_id, f.data)) + "\n" for f in frames))
    cfg = default_config()
    period = int(1e6 / cfg.rates.loop_hz)
    calls = []
    for run in (lambda fw, sink, prog, outs: replay(fw, candump.read_rx(p), period, sink, prog, outs),
                lambda fw, sink, prog, outs: replay_columns(fw, candump_fast.iter_columns(p), period, sink,
                                                            prog, outs)):
        got = {"sink": [], "progress": [], "outputs": []}
        n = run(Firmware(cfg, Codec.from_file()), lambda t, c, d: got["sink"].append((t, c, d)),
                got["progress"].append, lambda t, outs: got["outputs"].append((t, list(outs))))
        calls.append((n, got))
    assert calls[0] == calls[1]
    n, got = calls[0]
    assert n == len(frames) and got["progress"] == list(range(20000, n + 1, 20000)) and len(got["progress"]) >= 1
    assert len(got["outputs"]) > n      # one per frame and per tick, empty batches included
