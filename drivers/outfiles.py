"""Files a command writes: never over an input, never half-written under the final name.

Every writing command goes through :class:`OutputFiles`:

- each final path is checked against the command's inputs (same path or same inode, through
  hard links and symlinks) before anything is opened: ``shipatt replay X -o X`` must not truncate
  the sea-trial log X;
- and against the command's other outputs (two outputs on one file would interleave, the second
  rename would drop the first): ``--nmea0183 file:A --n2k-log A`` is refused, naming both options;
- each file is written to a temporary name in the final directory (created if missing) and
  renamed over the final name by :meth:`OutputFiles.commit` (``os.replace``: atomic on POSIX), so a
  crash or Ctrl-C never leaves a half file that looks complete;
- on Ctrl-C (``KeyboardInterrupt``) what was written so far is kept as ``NAME.partial`` and
  recorded in :data:`INTERRUPTED`, which the ``shipatt`` entry point prints on stderr; on any
  other error the temporary files are removed.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Iterable

PARTIAL_SUFFIX = ".partial"
#: ``(final path, partial path or None, bytes)`` of every output cut short by Ctrl-C in this process.
INTERRUPTED: list[tuple[Path, Path | None, int]] = []


class OutputError(ValueError):
    """An output that would overwrite an input, or cannot be created."""


def same_file(a: str | os.PathLike, b: str | os.PathLike) -> bool:
    """True when ``a`` and ``b`` name the same file (path, symlink or hard link)."""
    pa, pb = Path(a), Path(b)
    try:
        if pa.resolve() == pb.resolve():
            return True
        return pa.exists() and pb.exists() and os.path.samefile(pa, pb)
    except OSError:
        return False


def refuse_inputs(outputs: Iterable[str | os.PathLike], inputs: Iterable[str | os.PathLike | None],
                  option: str = "-o") -> None:
    """Raise :class:`OutputError` if any output is one of the inputs (``option``: the one that
    named the output, for the hint)."""
    ins = [i for i in inputs if i is not None]
    for out in outputs:
        for i in ins:
            if same_file(out, i):
                raise OutputError(f"{out}: is the input {i}; refusing to overwrite it (choose another {option})")


def refuse_output(final: str | os.PathLike, option: str, inputs: Iterable[str | os.PathLike | None],
                  others: Iterable[tuple[str, str | os.PathLike]] = ()) -> None:
    """Raise :class:`OutputError` if the output ``final`` (named by ``option``) is one of the
    ``inputs`` or the file of another output (``others``: (option, path) pairs): two outputs on one
    file would interleave, or the second would replace the first."""
    refuse_inputs([final], inputs, option)
    for other_opt, other in others:
        if same_file(final, other):
            raise OutputError(f"{option} {final}: same file as {other_opt} {other}")


def refuse_outputs(files: Iterable[tuple[str, str | os.PathLike]],
                   inputs: Iterable[str | os.PathLike | None] = ()) -> None:
    """:func:`refuse_output` over a command's (option, path) outputs, for a command that writes
    them in place (a live run's ``file:`` NMEA target) rather than through :class:`OutputFiles`."""
    ins, seen = [i for i in inputs if i is not None], []
    for opt, p in files:
        refuse_output(p, opt, ins, seen)
        seen.append((opt, p))


class OutputFiles:
    """A command's output files, committed together at the end (a context manager).

    ``with OutputFiles(inputs=[log]) as outs: p = outs.path("dir/out.log"); write to p`` writes to a
    temporary ``p`` and renames it to ``dir/out.log`` when the block ends without an exception.
    """

    def __init__(self, inputs: Iterable[str | os.PathLike | None] = ()) -> None:
        self.inputs = [i for i in inputs if i is not None]
        # final -> (temporary, the option that named it: for the hint when another output is on it)
        self._files: dict[Path, tuple[Path, str]] = {}
        self._made: list[Path] = []                # directories this created (removed again on abort if empty)

    def path(self, final: str | os.PathLike, option: str = "-o") -> Path:
        """The temporary path to write instead of ``final`` (same directory, same suffix, so
        e.g. numpy's savez does not append another ``.npz``). ``option``: the command-line option
        that named ``final``, for the hint when it is an input or another output's file. Each
        final is asked for once."""
        final_p = Path(final)
        refuse_output(final_p, option, self.inputs, [(opt, f) for f, (_, opt) in self._files.items()])
        if final_p.is_dir():
            raise OutputError(f"{final_p}: is a directory, not a file")
        try:
            missing = [d for d in (final_p.parent, *final_p.parent.parents) if not d.exists()]
            final_p.parent.mkdir(parents=True, exist_ok=True)
            self._made += missing
        except OSError as exc:
            raise OutputError(f"{final_p.parent}: cannot create the output directory: {exc.strerror}") from None
        tmp = final_p.with_name(f".{final_p.stem}.tmp{os.getpid()}{final_p.suffix}")
        self._files[final_p] = (tmp, option)
        return tmp

    def commit(self) -> list[Path]:
        done = []
        for final, (tmp, _) in self._files.items():
            if tmp.exists():
                os.replace(tmp, final)
                done.append(final)
        self._files.clear()
        return done

    def abort(self, interrupted: bool = False) -> None:
        for final, (tmp, _) in self._files.items():
            if not tmp.exists():
                continue
            size = tmp.stat().st_size
            if interrupted and size:
                partial = final.with_name(final.name + PARTIAL_SUFFIX)
                os.replace(tmp, partial)
                INTERRUPTED.append((final, partial, size))
            else:
                tmp.unlink()
                if interrupted:
                    INTERRUPTED.append((final, None, 0))
        self._files.clear()
        for d in self._made:        # deepest first
            try:
                d.rmdir()
            except OSError:
                pass                # not empty (a .partial kept, or other files): leave it
        self._made.clear()

    def __enter__(self) -> "OutputFiles":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.commit()
        else:
            self.abort(interrupted=issubclass(exc_type, KeyboardInterrupt))


def interrupted_report() -> list[str]:
    """Lines for stderr after a Ctrl-C: what was and was not written."""
    lines = []
    for final, partial, size in INTERRUPTED:
        if partial is not None:
            lines.append(f"interrupted: {final} not written; the {size} bytes written so far are in {partial}")
        else:
            lines.append(f"interrupted: {final} not written (nothing written yet)")
    return lines
