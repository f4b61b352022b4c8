"""Output sinks: what the host hands every batch of frames the firmware sent.

The host (``drivers/firmware_host``) calls ``outputs(t_us, frames)`` after every firmware call
(frame or tick, an empty batch too: it tells the sinks the time). :class:`Outputs` decodes the
STERN_* frames once (``firmware_py.solution.OutputTap``) and gives each sink the same
:class:`~firmware_py.solution.Solution`, so NMEA 0183 and NMEA 2000 say exactly what
STERN_ATTITUDE says for the same instant.
"""
from __future__ import annotations

import logging
from typing import Callable, Iterable, Protocol

from firmware_py.solution import OutputTap, Solution

log = logging.getLogger(__name__)


class SolutionSink(Protocol):
    def on_solution(self, t_us: int, sol: Solution) -> None: ...

    def on_tick(self, t_us: int) -> None: ...

    def close(self) -> None: ...

    def summary(self) -> str: ...


class Outputs:
    def __init__(self, tap: OutputTap, sinks: list[SolutionSink]):
        self.tap = tap
        self.sinks = sinks
        self.errors = 0

    def __bool__(self) -> bool:
        return bool(self.sinks)

    def __call__(self, t_us: int, frames: Iterable[tuple[int, bytes]]) -> None:
        feed = self.tap.feed
        for can_id, data in frames:
            sol = feed(t_us, can_id, data)
            if sol is not None:
                for s in self.sinks:
                    self._guard(s.on_solution, t_us, sol)
        for s in self.sinks:
            self._guard(s.on_tick, t_us)

    def _guard(self, fn, *args) -> None:
        # an output port that fails (a pulled USB adapter, a full socket) must not stop the
        # unit's main job, the CAN output: counted and logged, never raised
        try:
            fn(*args)
        except Exception as exc:   # noqa: BLE001
            self.errors += 1
            if self.errors == 1 or self.errors % 1000 == 0:
                log.warning("output sink failed (%d so far): %s", self.errors, exc)

    def close(self) -> None:
        for s in self.sinks:
            s.close()

    def summary(self) -> str:
        return "; ".join(s.summary() for s in self.sinks) + (f"; {self.errors} sink errors" if self.errors else "")


def build(cfg, codec_factory, nmea_targets: list[str] = (), n2k_log: str | None = None,
          n2k_port=None, file_path: Callable[[str], object] | None = None) -> Outputs:
    """Sinks from the configuration plus command-line targets.

    ``codec_factory()`` returns a fresh Codec like the firmware's (the tap must not share its
    receive state). ``n2k_log``: a replay's candump -L path for the node; ``n2k_port``: an open
    ``CanPort`` on the live N2K bus. ``file_path(final)``: the path to write instead of a file
    output's final one (a replay's ``drivers.outfiles.OutputFiles.path``: temporary, renamed at
    the end). Raises ValueError (bad target, budget) or OSError (cannot open).
    """
    file_path = file_path or str
    from firmware_py import nmea0183

    sinks: list[SolutionSink] = []
    sec = cfg.nmea0183
    texts = ([sec.target] if sec.target else []) + list(nmea_targets)
    if texts:
        from drivers.nmea_out import Nmea0183Output, open_writer

        rates = sec.rates_hz()
        targets = [nmea0183.parse_target(t, sec.baud) for t in texts]
        for t in targets:
            nmea0183.check_target(t, rates)
        writers = []
        try:
            for t in targets:
                writers.append(open_writer(t, file_path))
        except BaseException:
            for w in writers:
                w.close()
            raise
        sinks.append(Nmea0183Output(nmea0183.SentenceScheduler(rates, sec.talker), writers))
    if n2k_log is not None or n2k_port is not None:
        from drivers.n2k_out import LogTransport, N2kOutput, PortTransport, load_address
        from firmware_py.n2k_node import N2kNode, NodeConfig

        n2 = cfg.nmea2000
        stored = None
        if n2.address_file:
            stored, warning = load_address(n2.address_file)
            if warning:
                log.warning(warning)
        transport = (LogTransport(str(file_path(n2k_log)), n2.channel) if n2k_log is not None
                     else PortTransport(n2k_port))
        node = N2kNode(NodeConfig.from_section(n2), stored)
        sinks.append(N2kOutput(node, transport, n2.address_file, saved=stored))
    return Outputs(OutputTap(codec_factory()), sinks)
