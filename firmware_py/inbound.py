"""Inbound replay guard: an old frame replayed onto the bus must not break a data set, and a
genuine frame must never be taken for a replay.

Why a guard at all: the E2E alive counter only catches an immediate repeat. An old frame replayed
(by a faulty gateway, a babbling node, a test rig left connected) passes CRC and counter (a
counter skip is only counted as lost frames) and would abandon or corrupt the set being assembled.

What says a frame is new: the set's time of validity and its counter sequence, not its bytes.
A frame byte-identical to one accepted within :data:`REPLAY_WINDOW_US` is a *candidate* replay;
it is a genuine repeat of the sensor's value (a stationary or quiet IMU quantizes to the same
bytes, a slow master signal such as the longitude repeats) when

- it belongs to a set whose current counter was already proven new by a frame of that set that is
  *not* a repeat (the time-of-validity frame of a master set comes first and is always new), or
- its set has no time-of-validity frame and it is next in its own counter sequence, or
- (IMU: the time-of-validity frame ends the set) it is held back until its set is decided: a new
  frame that follows it in its set, with its counter, releases it (before that frame, so the set
  still completes at the same frame as without the guard); a frame carrying the next counter
  after it releases it too (the rest of its set was lost: the codec counts that set INCOMPLETE,
  as without a repeat).

A candidate is a replay (counted ``COUNTER`` by the caller) when it is a time-of-validity frame
(an old time of validity is never new), repeats the counter its message last had, or when
evidence arrives that contradicts it: a frame with its counter that comes before it in the set
(or is of the same message: the device sends one per set), or a frame of its set out of its
counter sequence.

The firmware and ``shipatt decode`` both run every inbound frame through this class before the
codec, so the decoder counts exactly what the unit counts.
"""
from __future__ import annotations

from collections import deque

from .codec import FRAME_LEN, INBOUND_SETS, SCHEMA, SETS, Codec

REPLAY_WINDOW_US = 20_000_000   # a repeat of a frame accepted this recently is a candidate replay
COUNTER_MASK = 0x0F             # the E2E alive counter: low nibble of byte 1
TOV_SUFFIX = "_TOV"

Frame = tuple[int, int, bytes]  # (t_us, can_id, data)


class ReplayGuard:
    """Per inbound frame: :meth:`admit` says which frames go to the codec now; the caller reports
    every frame the codec accepted with :meth:`accepted`, and counts :meth:`drain_replays`."""

    def __init__(self, codec: Codec, window_us: int = REPLAY_WINDOW_US) -> None:
        self.window_us = window_us
        self._codec = codec
        self._set_of: dict[int, str] = {codec.ids[n]: s for s in INBOUND_SETS for n in SETS[s]}
        # position of each message in its set: a device sends a set's frames back to back in this
        # order (it is also the CAN priority order: ascending ids), so a frame of the set with a
        # higher position arriving later continues the set, a lower one starts another
        self._index: dict[int, int] = {codec.ids[n]: k for s in INBOUND_SETS for k, n in enumerate(SETS[s])}
        self._last_index: dict[str, int] = {s: len(SETS[s]) - 1 for s in INBOUND_SETS}
        self._tov_ids = frozenset(codec.ids[n] for s in INBOUND_SETS for n in SETS[s]
                                  if any(sig.endswith(TOV_SUFFIX) for sig in SCHEMA[n]))
        self._sets_with_tov = frozenset(self._set_of[i] for i in self._tov_ids)
        self._seen: dict[int, dict[bytes, int]] = {i: {} for i in self._set_of}
        self._fifo: deque[Frame] = deque()
        self._last_ctr: dict[int, int] = {i: -1 for i in self._set_of}
        self._proven: dict[str, int] = {s: -1 for s in INBOUND_SETS}   # counter proven new, -1: none
        self._pending: dict[str, list[Frame]] = {s: [] for s in INBOUND_SETS}
        self._n_pending = 0
        self._replays: list[Frame] = []

    # ------------------------------------------------------------------ interface

    def admit(self, t_us: int, can_id: int, data: bytes) -> list[Frame] | None:
        """``None``: decode this frame alone (the usual case, and every id the guard does not
        watch); else the frames to decode now, in order (held-back frames first; maybe empty)."""
        seen = self._seen.get(can_id)
        if seen is None:
            return None
        self.expire(t_us)
        repeat = data in seen
        if not repeat and not self._n_pending:
            return None
        if len(data) != FRAME_LEN:
            return None     # not a frame the codec accepts: it will say why
        return self._judge(t_us, can_id, data, repeat)

    def accepted(self, t_us: int, can_id: int, data: bytes) -> None:
        """The codec accepted this frame (a set member, maybe completing a set)."""
        seen = self._seen.get(can_id)
        if seen is None:
            return
        fresh = data not in seen
        seen[data] = t_us
        self._fifo.append((t_us, can_id, data))
        c = data[1] & COUNTER_MASK
        self._last_ctr[can_id] = c
        s = self._set_of[can_id]
        if fresh:
            self._proven[s] = c
        elif self._proven[s] != c:
            self._proven[s] = -1

    def expire(self, t_us: int) -> None:
        """Forget the frames accepted more than the window before ``t_us`` (unless a repeat
        accepted since renewed them)."""
        fifo = self._fifo
        while fifo and t_us - fifo[0][0] > self.window_us:
            t0, old_id, old = fifo.popleft()
            s = self._seen[old_id]
            if s.get(old) == t0:
                del s[old]

    def drain_replays(self) -> list[Frame]:
        """Frames judged replays since the last call (each one ``COUNTER``)."""
        out, self._replays = self._replays, []
        return out

    def reset(self) -> None:
        """Forget counters and held-back frames (with the codec's :meth:`Codec.reset_rx`)."""
        for s in self._pending.values():
            s.clear()
        self._n_pending = 0
        self._last_ctr = dict.fromkeys(self._last_ctr, -1)
        self._proven = dict.fromkeys(self._proven, -1)

    # ------------------------------------------------------------------ decisions

    def _judge(self, t_us: int, can_id: int, data: bytes, repeat: bool) -> list[Frame]:
        s = self._set_of[can_id]
        c = data[1] & COUNTER_MASK
        k = self._index[can_id]
        frame = (t_us, can_id, data)
        pending = self._pending[s]
        if pending and not repeat and not self._codec.check_e2e(can_id, data):
            return [frame]              # garbage decides nothing; the codec rejects it
        # the new frame's own verdict: "take" (decode now), "hold" (wait for its set) or "replay"
        if not repeat:
            verdict = "take"
        elif can_id in self._tov_ids or c == self._last_ctr[can_id]:
            verdict = "replay"          # an old time of validity, or the counter its message just had
        elif self._proven[s] == c or (s not in self._sets_with_tov
                                      and c == (self._last_ctr[can_id] + 1) & COUNTER_MASK):
            # consistent with its set so far; the set's last frame completes it now, any other
            # waits for a later frame of the set (a replay is then contradicted by the real one)
            verdict = "take" if k == self._last_index[s] else "hold"
        else:
            verdict = "hold"
        out: list[Frame] = []
        if pending:
            keep: list[Frame] = []
            for p in pending:
                pc = p[2][1] & COUNTER_MASK
                if verdict == "replay":
                    # a replay says nothing about p, unless it is its set's (old) time of validity
                    if pc == c and can_id in self._tov_ids:
                        self._replays.append(p)
                    else:
                        keep.append(p)
                elif pc == c:
                    if k <= self._index[p[1]]:
                        # the device's own frame for pc, or one that comes before p in the set,
                        # arrives after p: p is no part of this set
                        self._replays.append(p)
                    elif verdict == "take":
                        out.append(p)       # a later frame of its set goes in: p goes first
                    else:
                        keep.append(p)      # decided with the rest of the set
                elif verdict == "hold":
                    keep.append(p)          # an undecided frame decides nothing
                elif c == (pc + 1) & COUNTER_MASK and pc == (self._last_ctr[p[1]] + 1) & COUNTER_MASK:
                    out.append(p)           # the sequence goes on: p's set lost its other frames
                else:
                    self._replays.append(p)  # out of sequence with the traffic that follows it
            self._n_pending -= len(pending) - len(keep)
            pending[:] = keep
        if verdict == "take":
            out.append(frame)
        elif verdict == "replay":
            self._replays.append(frame)
        else:
            pending.append(frame)
            self._n_pending += 1
        return out
