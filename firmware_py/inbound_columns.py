"""Column-wise inbound path for a replay (issue 17): a chunk of frames checked and decoded with
numpy, then given to the firmware set by set instead of frame by frame.

Why: a frame that only fills a slot of its set still costs :meth:`Firmware.on_frame` the replay
guard's ``admit`` and ``accepted``, and the codec's CRC, counter, range check, unpacking and set
assembly, one Python call after the other: about 2 us per frame, 522k frames in a 600 s log, the
largest part of a replay after the filter and the strapdown (``python -m bench.profile_replay``).
A ship's IMU and master send their sets the same way for hours, so nearly every frame of a log
is such a frame and the work can be done for a whole chunk at once.

What :meth:`ColumnInbound.plan` computes per chunk, for the frames of the inbound sets (IMU,
MASTER, MASTER_POS):

* the E2E CRC (the message's data ID and the frame's counter, as the codec checks it), the DBC
  [min|max] check and the unpacked values, per message, as the generated unpackers compute them
  (the same float operations in the same order, hence the same bits);
* each frame's place in its message's counter sequence and in its set's member sequence, against
  the previous frame of the same message and set (the first one of the chunk against the codec's
  state);
* candidate repeats: a frame whose id and bytes occur earlier in the chunk or are in the replay
  guard's memory (every other frame is new to the guard: its memory only holds accepted frames).

A frame that passes all of it and is no candidate is *plain*: the codec accepts it, counts no
error and no lost frame, and the guard lets it through alone; it only fills its set's slot. The
plain last frame of a set *completes* it: the set is built from its slots by the codec's own
builder, with the time reference the firmware would pass, and handed to
:meth:`Firmware.on_data_set`. A frame of no inbound set (in a log of the whole bus: the unit's
own outputs, other nodes) is *foreign*: the codec decodes it alone, as on_frame would, and it
touches none of the inbound receive state. Every other frame is *special* and goes through
:meth:`Firmware.on_frame` itself.

Exactness (the outputs and every counter are those of the frame-by-frame path;
tests/test_inbound_columns.py compares the two on faulty logs, and the golden replays):

* the receive state the frame-by-frame path would have written for the plain and completing
  frames (the codec's counters and partial sets, the guard's memory, counters and window) is
  written back before each special frame, before an internal error is handled, and at the end of
  the chunk. Nothing reads it in between: the rest of the firmware reads the frame count, the
  clock and the codec's time reference, which are kept up to date, and its lost-frame total,
  which plain frames do not change;
* after a special frame the plan resumes only once the codec's and the guard's state is what the
  chunk's own sequence implies (no frame held back, every counter and partial set as the checks
  assumed); until then every frame goes through ``on_frame``. A rejected or held frame costs
  frame-by-frame work until its set is over, never a different result;
* a chunk whose times go backwards is not planned (the guard's window assumes ordered times);
* a host's per-frame callback (the NMEA/N2K outputs of a replay) still gets every frame's batch,
  empty ones included, in order: the planned frames sent nothing.
"""
from __future__ import annotations

from bisect import bisect_left
from operator import itemgetter
from typing import Callable

import numpy as np

from .codec import FRAME_LEN, INBOUND_SETS, SETS
from .e2e import COUNTER_MASK, CRC8_H2F_TABLE

_CRC = np.array(CRC8_H2F_TABLE, np.uint8)
_ID_SPACE = 1 << 11             # protocol ids are 11-bit (Codec checks it)

Emit = Callable[[int, list], None]       # the host's: send one frame's (or tick's) batch


class _Message:
    """One inbound message as the column checks need it."""

    def __init__(self, rx, set_index: int, size: int):
        self.rx = rx                    # the codec's _RxMessage (counter, slot, unpacker layouts)
        self.set_index = set_index
        self.k = rx.index               # its slot in the set
        self.size = size                # frames in its set
        self.signals = []
        for s in rx.layouts:            # what codec_gen.make_unpacker generates, as columns
            kind = s.kind
            k, o = s.si_linear if kind == "float" else (0.0, 0.0)
            sb = 1 << (s.length - 1) if s.signed else 0
            self.signals.append((s.start, s.mask, sb, s.range_checked, s.raw_min, s.raw_max, kind, k, o))

    def unpack(self, v: np.ndarray) -> tuple[list, np.ndarray]:
        """(values per frame as the unpacker's tuples, in range) for the frames ``v`` (uint64)."""
        ok = np.ones(v.shape[0], bool)
        cols = []
        for start, mask, sb, checked, lo, hi, kind, k, o in self.signals:
            r = ((v >> np.uint64(start)) & np.uint64(mask)).astype(np.int64)
            if sb:
                r = (r ^ sb) - sb
            if checked:
                ok &= (r >= lo) & (r <= hi)
            if kind == "bool":
                cols.append((r != 0).tolist())
            elif kind == "int":
                cols.append(r.tolist())
            else:
                x = r.astype(np.float64) * k
                if o:
                    x = x + o
                cols.append(x.tolist())
        return list(zip(*cols)), ok


class ColumnInbound:
    """The column-wise inbound path of one firmware (its codec and replay guard)."""

    def __init__(self, fw) -> None:
        self.fw = fw
        codec = fw.codec
        self.sets = [codec._rx_sets[s] for s in INBOUND_SETS]
        self.messages: list[_Message] = []
        self._lut = np.full(_ID_SPACE, -1, np.int64)
        for si, s in enumerate(INBOUND_SETS):
            for name in SETS[s]:
                rx = codec._rx[codec.ids[name]]
                self._lut[rx.can_id] = len(self.messages)
                self.messages.append(_Message(rx, si, len(SETS[s])))
        self._base = np.array([m.rx.base for m in self.messages], np.int64)
        self._k = np.array([m.k for m in self.messages], np.int64)
        self._size = np.array([m.size for m in self.messages], np.int64)
        self._set = np.array([m.set_index for m in self.messages], np.int64)

    def plan(self, ts: list, ids: list, ds: list) -> "ChunkPlan | None":
        """The plan of one chunk (lists of host times, ids, payloads), or None: feed it frame by
        frame (times going backwards, or no frame of an inbound set)."""
        n = len(ts)
        if n == 0:
            return None
        t = np.array(ts, np.int64)
        if n > 1 and bool((t[1:] < t[:-1]).any()):
            return None
        fifo = self.fw._inbound._fifo
        if fifo and ts[0] < fifo[-1][0]:
            return None
        ida = np.array(ids, np.int64)
        inside = (ida >= 0) & (ida < _ID_SPACE)
        msg = np.where(inside, self._lut[np.where(inside, ida, 0)], -1)
        lens = np.fromiter(map(len, ds), np.int64, n)
        chain = np.flatnonzero((msg >= 0) & (lens == FRAME_LEN))   # frames with a message's place
        if chain.size == 0:
            return None
        every = chain.size == n         # the usual chunk: nothing but inbound frames
        b = np.frombuffer(b"".join(ds if every else [ds[i] for i in chain.tolist()]),
                          np.uint8).reshape(-1, FRAME_LEN)
        m = msg[chain]
        c = (b[:, 1] & COUNTER_MASK).astype(np.int64)
        # the E2E CRC as Codec.decode computes it (e2e.frame_crc)
        x = _CRC[0xFF ^ b[:, 1]]
        for col in range(2, FRAME_LEN):
            x = _CRC[x ^ b[:, col]]
        x = _CRC[x ^ ((self._base[m] + 16 * c) & 0xFF).astype(np.uint8)] ^ 0xFF
        good = x == b[:, 0]
        # a frame the codec rejects by CRC changes no state: it takes no place in a sequence
        keep = np.flatnonzero(good)
        if keep.size < chain.size:
            chain, b, m, c = chain[keep], b[keep], m[keep], c[keep]
            every = False
        v = np.ascontiguousarray(b).view("<u8").ravel()
        clean = np.zeros(chain.size, bool)
        groups = [(mi, np.flatnonzero(m == mi)) for mi in np.unique(m).tolist()]
        flat: list = []
        for mi, sel in groups:
            tuples, ok = self.messages[mi].unpack(v[sel])
            clean[sel] = ok
            flat += tuples
        # the values per chain index (message by message above, back into the chunk's order)
        where = np.empty(chain.size, np.int64)
        where[np.concatenate([sel for _, sel in groups])] = np.arange(chain.size)
        vals = _pick(flat, where.tolist())
        k = self._k[m]
        size = self._size[m]
        si = self._set[m]
        prev_msg = _previous(m)
        prev_set = _previous(si)
        # the counter sequence of each message (a repeat is COUNTER, a skip counts lost frames)
        has = prev_msg >= 0
        p = prev_msg[has]
        ctr_ok = np.empty(chain.size, bool)
        ctr_ok[has] = ((c[has] - c[p]) & COUNTER_MASK) == 1
        for j in np.flatnonzero(~has).tolist():
            last = self.messages[int(m[j])].rx.last_counter
            ctr_ok[j] = last < 0 or ((int(c[j]) - last) & COUNTER_MASK) == 1
        # the member sequence of each set: slot after slot with one counter, then a new set
        has = prev_set >= 0
        p = prev_set[has]
        done = k[p] == size[has] - 1
        set_ok = np.empty(chain.size, bool)
        set_ok[has] = np.where(done, k[has] == 0, (k[has] == k[p] + 1) & (c[has] == c[p]))
        for j in np.flatnonzero(~has).tolist():
            st = self.sets[int(si[j])]
            kj = int(k[j])
            set_ok[j] = (kj == 0) if st.have == 0 else (st.have == (1 << kj) - 1 and st.counter == int(c[j]))
        # candidate repeats: the same id and bytes earlier in the chunk, or in the guard's memory
        cand = np.zeros(chain.size, bool)
        order = np.lexsort((np.arange(chain.size), v, m))
        same = (m[order][1:] == m[order][:-1]) & (v[order][1:] == v[order][:-1])
        cand[order[1:][same]] = True
        seen = self.fw._inbound._seen
        cds = ds if every else [ds[i] for i in chain.tolist()]
        for mi, sel in groups:
            mine = _pick(cds, sel.tolist())
            old = seen[self.messages[mi].rx.can_id].keys() & set(mine)
            if old:
                cand[sel[[d in old for d in mine]]] = True
        plain = clean & ctr_ok & set_ok & ~cand
        # 0 special, 1 plain, 2 completes its set, 3 foreign (no inbound message: decoded alone)
        kind = np.where(msg < 0, 3, 0).astype(np.int8)
        kind[chain[plain]] = 1
        kind[chain[plain & (k == size - 1)]] = 2
        place = np.full(n, -1, np.int64)         # chunk index -> index in the chain arrays
        place[chain] = np.arange(chain.size)
        return ChunkPlan(self, ts, ids, ds, vals, kind, chain, c.tolist(), k.tolist(), size.tolist(),
                         si.tolist(), m.tolist(), prev_set.tolist(), place.tolist())


def _pick(seq, idx: list) -> list:
    """``[seq[i] for i in idx]`` at C speed (itemgetter)."""
    if len(idx) > 1:
        return list(itemgetter(*idx)(seq))
    return [seq[i] for i in idx]


def _previous(key: np.ndarray) -> np.ndarray:
    """Per element, the index of the previous element with the same key (-1: none)."""
    order = np.argsort(key, kind="stable")
    prev = np.full(key.size, -1, np.int64)
    same = key[order][1:] == key[order][:-1]
    prev[order[1:][same]] = order[:-1][same]
    return prev


class ChunkPlan:
    """One chunk's frames, fed to the firmware by :meth:`run` (see the module docstring)."""

    # typed lists: the compiled build indexes them natively (untyped, every ts[i] and place[i]
    # went through the generic item lookup, 5 % of a compiled replay)
    def __init__(self, owner: ColumnInbound, ts: list[int], ids: list[int], ds: list[bytes], vals: list,
                 kind: np.ndarray, chain: np.ndarray, c: list[int], k: list[int], size: list[int],
                 si: list[int], m: list[int], prev_set: list[int], place: list[int]) -> None:
        self.o = owner
        self.fw = owner.fw
        self.ts: list[int] = ts
        self.ids: list[int] = ids
        self.ds: list[bytes] = ds
        self.vals: list = vals
        self.kind: list[int] = kind.tolist()
        self.events: list[int] = np.flatnonzero(kind != 1).tolist()    # all but the plain frames, in order
        self.chain: list[int] = chain.tolist()
        self.c: list[int] = c
        self.k: list[int] = k
        self.size: list[int] = size
        self.si: list[int] = si
        self.m: list[int] = m
        self.prev_set: list[int] = prev_set
        self.place: list[int] = place
        self.n: int = len(ts)
        self.ev: int = 0                 # next entry of events
        self.flushed: int = 0            # frames before this have their receive state written back
        self.fast: bool = self.fw._inbound._n_pending == 0
        # the receive state the chunk's sequence implies, kept while frames go through on_frame
        self.raw: tuple = self._state()

    # ------------------------------------------------------------------ feeding

    def run(self, i: int, limit_us: int, emit: Emit, every_batch: bool = False) -> int:
        """Feed the frames from ``i`` whose time is before ``limit_us`` (the next tick; at least
        frame ``i``) and hand what the firmware returns for each to ``emit(t_us, frames)``;
        returns the index of the next frame. ``every_batch``: the planned frames' empty batches
        too, in frame order (a host whose NMEA/N2K outputs are called once per frame:
        drivers/outputs.py). The last frame of the chunk writes the receive state back."""
        ts = self.ts
        end = bisect_left(ts, limit_us, i)
        if end <= i:
            end = i + 1
        fw = self.fw
        events = self.events
        while i < end:
            if not self.fast:
                emit(ts[i], self._by_frame(i))
                i += 1
                continue
            while self.ev < len(events) and events[self.ev] < i:
                self.ev += 1
            e = events[self.ev] if self.ev < len(events) else self.n
            stop = e if e < end else end
            if stop > i:        # plain frames: each fills its set's slot (written back later)
                fw.codec.time_ref_us = self._taken(ts[stop - 1], stop - i)
                if every_batch:     # they sent nothing (the host's outputs read no firmware state)
                    for j in range(i, stop):
                        emit(ts[j], [])
                i = stop
                continue
            kind = self.kind[e]
            if kind == 2:
                outs = self._complete(e)
            elif kind == 3:
                outs = self._foreign(e)
            else:
                self._flush(e, e)
                self.raw = self._state()
                self.fast = False
                outs = self._by_frame(e)
            emit(ts[e], outs)
            i = e + 1
        if i >= self.n:
            self._flush(self.n, self.n)
        return i

    def _taken(self, t: int, count: int) -> int:
        """``count`` frames up to host time ``t`` taken as on_frame takes each (the frame count,
        the clock); the ship time the codec decodes them against."""
        fw = self.fw
        fw.stats.frames += count
        fw._clock_us = t
        return fw.time.now(t)

    def _instance(self, q: int):
        """Chain indices of the set instance that frame ``q`` belongs to, from ``q`` back to its
        first slot or to the last write-back (earlier slots are in the codec's)."""
        chain, prev_set, k, flushed = self.chain, self.prev_set, self.k, self.flushed
        while q >= 0 and chain[q] >= flushed:
            yield q
            if k[q] == 0:
                return
            q = prev_set[q]

    def _set_state_after(self, j: int) -> tuple[int, int]:
        """(have, counter) of the codec's set after accepting chain frame ``j`` in sequence."""
        k = self.k[j]
        return (0, -1) if k == self.size[j] - 1 else ((1 << (k + 1)) - 1, self.c[j])

    def _complete(self, e: int) -> list:
        """Frame ``e`` completes its set: build it and hand it over, as on_frame would."""
        fw = self.fw
        t = self.ts[e]
        fw.codec.time_ref_us = self._taken(t, 1)
        j = self.place[e]
        st = self.o.sets[self.si[j]]
        parts = list(st.parts)
        for q in self._instance(j):
            parts[self.k[q]] = self.vals[q]
        try:
            result = st.build(parts)
        except Exception as exc:   # noqa: BLE001 - as on_frame: counted, flagged, restarted
            self._flush(e + 1, e)  # the codec had taken the frame, the guard not yet
            self._failed(exc)
            return []
        try:
            return fw.on_data_set(t, result)
        except Exception as exc:   # noqa: BLE001
            self._flush(e + 1, e + 1)
            self._failed(exc)
            return []

    def _foreign(self, e: int) -> list:
        """Frame ``e`` belongs to no inbound set (the unit's own outputs in a log of the whole
        bus, other nodes): what on_frame does with it, which reads and writes none of the
        inbound receive state (the guard does not watch its id; the codec decodes it against its
        own message and set), so the planned frames before it need no write-back."""
        t = self.ts[e]
        try:
            return self.fw._decode(t, self.ids[e], self.ds[e], self._taken(t, 1))
        except Exception as exc:   # noqa: BLE001 - as on_frame
            self._flush(e, e)
            self._failed(exc)
            return []

    def _failed(self, exc: Exception) -> None:
        self.raw = self._state()        # what the chunk's sequence implies from here on
        self.fw._internal_error(self.fw._clock_us, exc)
        self.fast = False

    def _by_frame(self, i: int) -> list:
        """Frame ``i`` through on_frame; the plan resumes after it if the state is as planned."""
        outs = self.fw.on_frame(self.ts[i], self.ids[i], self.ds[i])
        j = self.place[i]
        if j >= 0:      # what the chunk's sequence implies after this frame
            ctr, sets = self.raw
            ctr[self.m[j]] = self.c[j]
            sets[self.si[j]] = self._set_state_after(j)
        self.flushed = i + 1        # on_frame wrote this frame's state itself
        if self._as_planned():
            self.fast = True
        return outs

    # ------------------------------------------------------------------ receive state

    def _state(self) -> tuple:
        """The codec's counters and partial sets now (copies)."""
        return ([msg.rx.last_counter for msg in self.o.messages],
                [(st.have, st.counter) for st in self.o.sets])

    def _as_planned(self) -> bool:
        """Is the receive state what the chunk's checks assumed (see the module docstring)?"""
        if self.fw._inbound._n_pending:
            return False
        ctr, sets = self.raw
        for msg, want in zip(self.o.messages, ctr):
            got = msg.rx.last_counter
            if got != want and got >= 0:    # a forgotten counter (-1) accepts the next one alike
                return False
        for st, (have, counter) in zip(self.o.sets, sets):
            if st.have != have or st.counter != counter:
                return False
        return True

    def _newest(self, frames) -> tuple[dict[int, int], dict[int, int]]:
        """Chain index of the newest of ``frames`` (chunk indices, oldest first) of each message
        and of each set."""
        place, m, si = self.place, self.m, self.si
        n_msg, n_set = len(self.o.messages), len(self.o.sets)
        last_msg: dict[int, int] = {}
        last_set: dict[int, int] = {}
        for i in reversed(frames):
            j = place[i]
            last_msg.setdefault(m[j], j)
            last_set.setdefault(si[j], j)
            if len(last_msg) == n_msg and len(last_set) == n_set:
                break
        return last_msg, last_set

    def _flush(self, upto_codec: int, upto_guard: int) -> None:
        """Write back what on_frame would have left for the frames planned since the last
        write-back, up to (not including) the given indices."""
        a = self.flushed
        if upto_codec <= a:
            self.flushed = max(a, upto_codec)
            return
        place, msgs, sets, c = self.place, self.o.messages, self.o.sets, self.c
        planned = [i for i in range(a, upto_codec) if place[i] >= 0]     # not the foreign ones
        last_msg, last_set = self._newest(planned)
        for mi, j in last_msg.items():
            msgs[mi].rx.last_counter = c[j]
        for s, j in last_set.items():
            st = sets[s]
            st.have, st.counter = self._set_state_after(j)
            if st.have:
                for q in self._instance(j):
                    st.parts[self.k[q]] = self.vals[q]
        if upto_guard < upto_codec:     # the codec took the last one, the guard not yet
            planned = planned[:-1] if planned and planned[-1] >= upto_guard else planned
            last_msg, last_set = self._newest(planned)
        if planned:                     # ReplayGuard.accepted for each of them, in order
            guard = self.fw._inbound
            ts, ids, ds = self.ts, self.ids, self.ds
            seen = guard._seen
            for i in planned:
                seen[ids[i]][ds[i]] = ts[i]
            guard._fifo.extend([(ts[i], ids[i], ds[i]) for i in planned])
            for mi, j in last_msg.items():
                guard._last_ctr[msgs[mi].rx.can_id] = c[j]
            for s, j in last_set.items():
                guard._proven[INBOUND_SETS[s]] = c[j]       # every planned frame was new
            guard.expire(ts[planned[-1]])
        self.flushed = upto_codec
