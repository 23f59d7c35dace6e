"""Writing files so that a reader never sees half of one."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path


class AtomicFile:
    """A file written under a temporary name beside ``path``, then renamed in one step.

    Write to :attr:`tmp`, then :meth:`commit` (``path`` now holds the new file)
    or :meth:`abort` (``path`` keeps what it had).  The temporary name starts
    with ``.`` and keeps the suffix, so writers that go by the suffix (numpy,
    matplotlib, Rerun) are not confused and a Parquet dataset reader skips it.
    """

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self.tmp = self.path.with_name(f".{self.path.stem}.partial{self.path.suffix}")

    def commit(self) -> None:
        os.replace(self.tmp, self.path)

    def abort(self) -> None:
        self.tmp.unlink(missing_ok=True)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """A temporary path to write; on leaving the block it replaces ``path`` in one step.

    If the block raises, ``path`` keeps what it had and the temporary file is
    removed.
    """
    f = AtomicFile(path)
    try:
        yield f.tmp
        f.commit()
    finally:
        f.abort()


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` atomically (see :func:`atomic_path`)."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)
