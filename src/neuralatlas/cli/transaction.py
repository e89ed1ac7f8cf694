"""All files of a command replaced together, and only when the whole command succeeded.

>>> with OutputTransaction() as tx:                      # doctest: +SKIP
...     surf.save(tx.path("out.npz"))                     # a temporary beside out.npz
...     render_preview(surf, tx.path("out.png"))
...     write_report(tx.folder("report"))                 # staged, merged into report/ on commit
... # here out.npz, out.png and report/report.html are all new; on an error or Ctrl-C, all old

Temporaries live beside their targets (same file system, so the final renames
are atomic); on failure or ``KeyboardInterrupt`` they are removed and the
previous outputs stay byte for byte. The commit blocks SIGINT while it renames,
and undoes its renames if one fails.
"""
from __future__ import annotations

import os
import shutil
import signal
import tempfile
import threading
from pathlib import Path

__all__ = ["OutputTransaction"]


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m


class OutputTransaction:
    """Hands out temporary paths for a command's outputs and commits them together (a context manager)."""

    def __init__(self):
        self._files: list[tuple[Path, Path]] = []    # (temporary, target)
        self._folders: list[tuple[Path, Path]] = []  # (staging folder, target folder)
        self._created: list[Path] = []               # folders made for the outputs (removed again on failure)
        self.committed = False

    # -- handing out paths ----------------------------------------------------
    def _mkdirs(self, d: Path) -> None:
        missing = []
        while not d.exists():
            missing.append(d)
            d = d.parent
        for m in reversed(missing):
            m.mkdir()
            self._created.append(m)

    def path(self, target) -> Path:
        """A temporary file beside ``target`` (same suffix) that becomes ``target`` on commit."""
        target = Path(target)
        for tmp, t in self._files:
            if t == target:
                return tmp
        self._mkdirs(target.parent)
        fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.stem}.tmp-", suffix=target.suffix)
        os.close(fd)
        os.unlink(tmp)  # writers create it (some refuse to overwrite, some check the suffix)
        self._files.append((Path(tmp), target))
        return Path(tmp)

    def folder(self, target) -> Path:
        """A staging folder whose entries are moved into ``target`` (created if needed) on commit."""
        target = Path(target)
        for stage, t in self._folders:
            if t == target:
                return stage
        self._mkdirs(target)
        stage = Path(tempfile.mkdtemp(dir=target, prefix=".neuralatlas-tmp-"))
        self._folders.append((stage, target))
        return stage

    def final(self, path):
        """Where a temporary path (or one inside a staging folder) will be after the commit."""
        p = Path(path)
        for tmp, target in self._files:
            if p == tmp:
                return target
        for stage, target in self._folders:
            try:
                return target / p.relative_to(stage)
            except ValueError:
                continue
        return p

    # -- the end --------------------------------------------------------------
    def _moves(self) -> list[tuple[Path, Path]]:
        moves = [(tmp, t) for tmp, t in self._files if tmp.exists() or tmp.is_symlink()]
        for stage, target in self._folders:
            for entry in sorted(stage.iterdir()):
                moves.append((entry, target / entry.name))
        return moves

    def commit(self) -> None:
        """Rename every temporary onto its target (SIGINT deferred; undone if a rename fails)."""
        pending: list[int] = []
        old, installed = None, False
        if threading.current_thread() is threading.main_thread():
            old = signal.signal(signal.SIGINT, lambda s, f: pending.append(s))
            installed = True
        done: list[tuple[Path, Path | None]] = []
        try:
            mode = 0o666 & ~_umask()
            for src, dst in self._moves():
                if src.is_file():
                    os.chmod(src, mode)  # mkstemp makes 0600 files; results are ordinary files
                bak = None
                if dst.exists() or dst.is_symlink():
                    bak = dst.with_name(f".{dst.name}.old-{os.getpid()}")
                    os.replace(dst, bak) if not dst.is_dir() else os.rename(dst, bak)
                try:
                    os.replace(src, dst)
                except BaseException:
                    if bak is not None:
                        os.replace(bak, dst)
                    raise
                done.append((dst, bak))
        except BaseException:
            for dst, bak in reversed(done):  # put the old outputs back
                _remove(dst)
                if bak is not None:
                    os.replace(bak, dst)
            self._cleanup()
            raise
        else:
            for _, bak in done:
                if bak is not None:
                    _remove(bak)
            self.committed = True
            self._cleanup(keep_created=True)
        finally:
            # signal.signal returns None when the previous handler was not set from Python (a C library's):
            # Python's own handler then, never the deferring one left behind (SIGINT would be swallowed)
            if installed:
                signal.signal(signal.SIGINT, old if old is not None else signal.default_int_handler)
        if pending:
            raise KeyboardInterrupt  # after the commit: the new outputs are complete

    def rollback(self) -> None:
        """Remove every temporary (and the folders made for them); the previous outputs are untouched."""
        self._cleanup()

    def _cleanup(self, keep_created: bool = False) -> None:
        for tmp, _ in self._files:
            if tmp.exists() or tmp.is_symlink():
                _remove(tmp)
        for stage, _ in self._folders:
            if stage.exists():
                shutil.rmtree(stage, ignore_errors=True)
        if not keep_created:
            for d in reversed(self._created):
                try:
                    d.rmdir()  # only when empty
                except OSError:
                    pass

    def __enter__(self) -> "OutputTransaction":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.commit()
        else:
            self.rollback()


def _remove(p: Path) -> None:
    if p.is_dir() and not p.is_symlink():
        shutil.rmtree(p, ignore_errors=True)
    else:
        p.unlink(missing_ok=True)
