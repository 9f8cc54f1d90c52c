"""Atomic file output, the project's only way to write a result: write beside the target,
then rename. A failed write never leaves a half-written file, and readers never see one.

``durable=True`` also fsyncs the data and the directory before returning, for state that
must survive a power cut or a kill -9 in the middle of training (checkpoints).
"""

from __future__ import annotations

import contextlib
import gzip
import io
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Iterable


def _fsync_file(path) -> None:
    with open(path, "rb") as f:
        os.fsync(f.fileno())


def _fsync_dir(path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:            # not every platform opens directories
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path, suffix: str = ".tmp", durable: bool = False):
    """Yield a temporary path in ``path``'s directory; rename it onto ``path`` on success."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, 0o644)          # mkstemp's 0600 would hide shared data files
        if durable:
            _fsync_file(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    if durable:
        _fsync_dir(path.parent)


def atomic_write_bytes(path, data: bytes, durable: bool = False) -> Path:
    with atomic_path(path, durable=durable) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def atomic_write_text(path, text: str, durable: bool = False) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"), durable=durable)


def atomic_write_lines(path, lines: Iterable[str]) -> Path:
    """Each line and a newline, UTF-8; gzip-compressed when ``path`` ends in .gz, with no
    file name and mtime 0 in the gzip header: the same data gives the same bytes."""
    path = Path(path)
    with atomic_path(path) as tmp, contextlib.ExitStack() as stack:
        if path.suffix == ".gz":
            raw = stack.enter_context(open(tmp, "wb"))
            gz = stack.enter_context(gzip.GzipFile(filename="", mode="wb", fileobj=raw, mtime=0))
            f = stack.enter_context(io.TextIOWrapper(gz, encoding="utf-8"))
        else:
            f = stack.enter_context(open(tmp, "w", encoding="utf-8"))
        for line in lines:
            f.write(line)
            f.write("\n")
    return path


def atomic_savez(path, **arrays) -> Path:
    """np.savez into ``path`` atomically."""
    import numpy as np

    with atomic_path(path, suffix=".tmp.npz") as tmp:
        np.savez(tmp, **arrays)
    return Path(path)


@contextlib.contextmanager
def atomic_dir(path, durable: bool = False):
    """Yield an empty temporary folder beside ``path``; on success it takes ``path``'s place
    (a folder already there is moved aside, then removed). Its name starts with a dot, so
    globs for the final names never see it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    try:
        yield tmp
        os.chmod(tmp, 0o755)          # mkdtemp's 0700
        if durable:
            for f in tmp.rglob("*"):
                if f.is_file():
                    _fsync_file(f)
        stale = None
        if path.exists():
            stale = path.with_name(f".{path.name}.old-{os.getpid()}-{time.time_ns()}")
            os.replace(path, stale)
        os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if stale is not None:
        shutil.rmtree(stale, ignore_errors=True)
    if durable:
        _fsync_dir(path.parent)


def atomic_copytree(src, dst, durable: bool = False) -> Path:
    """Copy the folder ``src`` onto ``dst`` (replacing it) so that ``dst`` is always either
    the old folder or the complete copy."""
    with atomic_dir(dst, durable=durable) as tmp:
        shutil.copytree(src, tmp, dirs_exist_ok=True)
    return Path(dst)
