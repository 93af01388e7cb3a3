"""All-or-nothing outputs: everything is written beside its target first, then moved into place.

A command that writes several files (a render's folder, a family of renders, identified
tables and their figure, a diagnosis report and its figure) stages each output in a hidden
temporary folder beside the target (``.NAME.XXXXXX.partial``, on the same file system, so
the final move is a rename). Only when every writer has succeeded are the outputs moved into
place; if anything fails — an exception, Ctrl-C, SIGTERM — the staging folders are removed
and no output, half-written or whole, is left behind::

    with atomic.outputs() as staging:
        write_csv(staging.file(out / "table.csv"), table)
        save_figure(staging.file(figure_path))

A staged folder whose target does not exist yet is renamed into place as a whole; into an
existing folder its files are moved one by one. Missing parent folders are created only
when the outputs are moved into place. Moving is a critical section
(:func:`bio2haptic.interrupts.deferred`): a signal that arrives during it takes effect once
every output is in place, never between two of them.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path

from kernel.validation import ParameterError

from . import interrupts

STAGING_SUFFIX = ".partial"


class Staging:
    """Outputs staged for one all-or-nothing write; use through :func:`outputs`."""

    def __init__(self) -> None:
        self._moves: list[tuple[Path, Path]] = []  # (staged, target)
        self._scratch: list[Path] = []  # staging folders, removed at the end

    def file(self, target: str | Path) -> Path:
        """Where to write the file that becomes ``target``; the name (and so the suffix) is kept.

        Parameters
        ----------
        target : str or Path
            The file the caller wants in the end.

        Returns
        -------
        Path
            A path in a fresh staging folder beside ``target``; the caller writes it.
        """
        target = Path(target)
        if target.is_dir():
            raise ParameterError(f"output {target} is a folder; give a file name")
        staged = self._stage(target) / target.name
        self._moves.append((staged, target))
        return staged

    def folder(self, target: str | Path) -> Path:
        """An empty folder whose contents become ``target`` (created or merged into).

        Parameters
        ----------
        target : str or Path
            The folder the caller wants in the end.

        Returns
        -------
        Path
            An existing empty staging folder; the caller writes files and sub-folders into it.
        """
        target = Path(target)
        if target.exists() and not target.is_dir():
            raise ParameterError(f"output folder {target} is a file; give a folder name")
        staged = self._stage(target) / target.name
        staged.mkdir()
        self._moves.append((staged, target))
        return staged

    def _stage(self, target: Path) -> Path:
        if any(target.resolve() == existing.resolve() for _, existing in self._moves):
            raise ParameterError(f"output {target} is named twice")
        anchor = target.absolute().parent
        while not anchor.exists():  # the nearest existing folder: parents are made only on success
            anchor = anchor.parent
        if not anchor.is_dir():
            raise ParameterError(f"cannot write {target}: {anchor} is a file, not a folder")
        try:
            scratch = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=STAGING_SUFFIX, dir=anchor))
        except OSError as error:
            raise ParameterError(f"cannot write {target}: {error.strerror} in {anchor}") from None
        self._scratch.append(scratch)
        return scratch

    def commit(self) -> list[Path]:
        """Move every staged output into place; returns the targets.

        Raises
        ------
        bio2haptic.interrupts.Interrupted
            If a signal arrived before (even one whose exception a library swallowed): then
            nothing is moved. One that arrives while moving is raised after the last move.
        """
        interrupts.raise_if_received()
        for staged, target in self._moves:
            if not staged.exists():
                raise RuntimeError(f"output {target} was not written")
            _check_merge(staged, target)
        try:
            with interrupts.deferred():
                for staged, target in self._moves:
                    target.parent.mkdir(parents=True, exist_ok=True)
                    _move(staged, target)
        except interrupts.Interrupted as interruption:
            interruption.outputs_written = True
            raise
        return [target for _, target in self._moves]

    def discard(self) -> None:
        """Remove the staging folders and whatever is still in them."""
        with interrupts.deferred():
            for scratch in self._scratch:
                shutil.rmtree(scratch, ignore_errors=True)
            self._scratch.clear()


@contextmanager
def outputs():
    """Stage outputs; move them into place if the block succeeds, remove them if it does not.

    Yields
    ------
    Staging
        Ask it for :meth:`Staging.file` and :meth:`Staging.folder` paths to write to.
    """
    staging = Staging()
    try:
        yield staging
        staging.commit()
    finally:
        staging.discard()


def _check_merge(staged: Path, target: Path) -> None:
    """Refuse before moving anything if a staged file would land on a folder, or a folder on a file."""
    if not target.exists():
        return
    if staged.is_dir() != target.is_dir():
        what = "a folder" if target.is_dir() else "a file"
        raise ParameterError(f"cannot write {target}: it exists as {what}")
    if staged.is_dir():
        for child in staged.iterdir():
            _check_merge(child, target / child.name)


def _move(staged: Path, target: Path) -> None:
    if staged.is_dir() and target.is_dir():
        for child in staged.iterdir():
            _move(child, target / child.name)
        return
    os.replace(staged, target)
