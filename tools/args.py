"""One argument parser for every ``shipatt`` command: errors in one line, defaults in the help.

``Parser`` is ``argparse.ArgumentParser`` with
- ``error()`` printing ONE line (``shipatt X: error: ... (shipatt X --help for the options)``)
  and exiting 2, instead of the usage block plus the message;
- a help formatter that keeps the description's line breaks and shows every option's default.
"""
from __future__ import annotations

import argparse
import sys


def _finite(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if v != v or v in (float("inf"), float("-inf")):    # a NaN or infinite duration, rate or limit means nothing
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return v


def nonneg_float(text: str) -> float:
    """argparse type: a finite number >= 0 (a window, a timeout, a speed where 0 has a meaning)."""
    v = _finite(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be 0 or more, got {text!r}")
    return v


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0 (a duration, a rate, a limit)."""
    v = _finite(text)
    if not v > 0:
        raise argparse.ArgumentTypeError(f"must be above 0, got {text!r}")
    return v


class HelpFormatter(argparse.RawDescriptionHelpFormatter, argparse.ArgumentDefaultsHelpFormatter):
    """Description as written; ``(default: X)`` after every option's help unless it says it."""

    def _get_help_string(self, action: argparse.Action) -> str:
        help_text = action.help or ""
        if not action.option_strings or "default" in help_text or action.default is False:
            return help_text      # positional, says it in words, or a flag that is off
        if action.required:
            return help_text if "required" in help_text else f"{help_text} (required)"
        if action.default is None:
            return f"{help_text} (default: none)"
        return super()._get_help_string(action)


class Parser(argparse.ArgumentParser):
    def __init__(self, *args, **kw) -> None:
        kw.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kw)

    def error(self, message: str):  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} ({self.prog} --help for the options)\n")


def bus_options(ap: argparse.ArgumentParser, default_from_config: bool = False) -> None:
    """--interface/--channel with the one default bus of every command (the configuration's, so
    run, emulate, listen and monitor meet on it without flags)."""
    from firmware_py.config import BUS_INTERFACES, default_config
    bus = default_config().bus
    interfaces = " | ".join(BUS_INTERFACES)
    if default_from_config:
        ap.add_argument("--interface", default=None, help=f"{interfaces} "
                        f"(default: the configuration's, built in {bus.interface})")
        ap.add_argument("--channel", default=None, help="e.g. can0, vcan0; udp_multicast: a group "
                        f"address (default: the configuration's, built in {bus.channel})")
    else:
        ap.add_argument("--interface", default=bus.interface, help=interfaces)
        ap.add_argument("--channel", default=bus.channel, help="e.g. can0, vcan0; udp_multicast: a group address")


VIRTUAL_ALONE = ("the virtual bus is in-process only: no other program (emulate, listen, monitor, "
                 "candump) can reach it; use --interface socketcan --channel vcan0")


def warn_if_alone_on_virtual(prog: str, interface: str, emit=None) -> None:
    """python-can's virtual bus exists only inside this process: nobody else can be on it.
    ``emit(text)``: e.g. a logger's warning (default: a line on stderr)."""
    if interface != "virtual":
        return
    if emit is not None:
        emit(VIRTUAL_ALONE)
    else:
        print(f"{prog}: warning: {VIRTUAL_ALONE}", file=sys.stderr, flush=True)


def warn_skipped(prog: str, skipped, path) -> None:
    """The one stderr line about bad lines a lenient log reader skipped (drivers.candump.SkippedLines)."""
    if skipped is not None and skipped.count:
        print(f"{prog}: warning: {skipped.summary(path)}", file=sys.stderr)
