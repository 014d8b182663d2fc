"""Atomic file writes: a reader never sees a half-written file.

Every writer here writes to a temporary file in the *same folder* as the target (so the final
rename stays on one file system), flushes and fsyncs it, then `os.replace`s it onto the target
and fsyncs the folder. On any exception the temporary file is deleted and the target is left as
it was. Parent folders are created as needed.

    atomic_write_bytes(path, data)         raw bytes
    atomic_write_text(path, text)          str (utf-8 by default)
    atomic_write_json(path, obj)           JSON, numpy arrays and scalars converted to lists/numbers
    atomic_write_npy(path, array)          one numpy array (.npy)
    atomic_write_npz(path, **arrays)       several arrays (.npz, zip-compressed)
    with atomic_path(path) as tmp: ...     any writer that wants a file name (meshio, matplotlib)

The temporary name keeps the target's suffix (`.coarse.vtu.<random>.tmp.vtu`) because writers
such as meshio pick the format from the extension. A process killed mid-write (kill -9) leaves its
temporary file behind; `remove_stale_temps(folder)` deletes such leftovers, for a caller that
knows no writer is active there (a run folder under its lock).
"""
from __future__ import annotations

import contextlib
import json
import os
import re
import tempfile
from pathlib import Path
from typing import Any, Iterator

import numpy as np

__all__ = [
    "atomic_path",
    "atomic_write_bytes",
    "atomic_write_text",
    "atomic_write_json",
    "atomic_write_npy",
    "atomic_write_npz",
    "json_default",
    "remove_stale_temps",
]

# `.<target name>.<mkstemp's 8 random characters>.tmp<target suffix>`, as _tmp_for makes them
_TMP_NAME = re.compile(r"^\..+\.[A-Za-z0-9_]{8}\.tmp(\.[^.]+)?$")


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m


def _fsync_dir(folder: Path) -> None:
    """fsync a folder so the rename itself is durable (no-op where the OS does not allow it)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _fsync_file(path: Path) -> None:
    with open(path, "rb+") as f:
        f.flush()
        os.fsync(f.fileno())


def _commit(tmp: Path, target: Path) -> None:
    _fsync_file(tmp)
    # mkstemp makes 0600 files; give the result the permissions a plain open() would.
    os.chmod(tmp, 0o666 & ~_umask())
    os.replace(tmp, target)
    _fsync_dir(target.parent)


def remove_stale_temps(folder: str | os.PathLike, recursive: bool = True) -> list[Path]:
    """Delete the temporary files atomic writes left in `folder` (and its subfolders); return them.

    Only names of this module's pattern are touched. Call it only where no writer can be active.
    """
    root = Path(folder)
    if not root.is_dir():
        return []
    found = [p for p in (root.rglob(".*") if recursive else root.glob(".*"))
             if _TMP_NAME.match(p.name) and p.is_file()]
    for p in found:
        with contextlib.suppress(FileNotFoundError):
            p.unlink()
    return found


def _tmp_for(target: Path) -> Path:
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(
        prefix=f".{target.name}.", suffix=".tmp" + target.suffix, dir=target.parent
    )
    os.close(fd)
    return Path(name)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside `path`; rename it onto `path` when the block succeeds.

    The block must create the file at the yielded path (the name is reserved, the file does not
    exist yet). If the block raises, the temporary file is removed, `path` is untouched and the
    exception propagates. If the block finishes without creating the file, FileNotFoundError is
    raised and `path` is untouched.
    """
    target = Path(path)
    tmp = _tmp_for(target)
    tmp.unlink()  # the random name stays reserved in practice; writers that refuse to overwrite work
    try:
        yield tmp
        if not tmp.exists():
            raise FileNotFoundError(f"atomic write of {target}: the writer did not create {tmp}")
        _commit(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write `data` to `path` atomically; return the path."""
    target = Path(path)
    tmp = _tmp_for(target)
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, target)
        _fsync_dir(target.parent)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise
    return target


def atomic_write_text(path: str | os.PathLike, text: str, encoding: str = "utf-8") -> Path:
    """Write `text` to `path` atomically; return the path."""
    return atomic_write_bytes(path, text.encode(encoding))


def json_default(obj: Any) -> Any:
    """`json.dumps(default=...)` hook: numpy arrays -> lists, numpy scalars -> numbers, paths -> str."""
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    if isinstance(obj, (set, frozenset)):
        return sorted(obj)
    raise TypeError(f"object of type {type(obj).__name__} is not JSON serialisable")


def atomic_write_json(path: str | os.PathLike, obj: Any, indent: int | None = 2,
                      sort_keys: bool = False) -> Path:
    """Write `obj` as JSON (numpy-aware, NaN/inf refused) to `path` atomically; return the path."""
    text = json.dumps(obj, indent=indent, sort_keys=sort_keys, default=json_default, allow_nan=False)
    return atomic_write_text(path, text + "\n")


def atomic_write_npy(path: str | os.PathLike, array: np.ndarray) -> Path:
    """Write one array in .npy format to `path` atomically (no suffix is added); return the path."""
    target = Path(path)
    with atomic_path(target) as tmp:
        with open(tmp, "wb") as f:
            np.save(f, np.asarray(array), allow_pickle=False)
    return target


def atomic_write_npz(path: str | os.PathLike, compressed: bool = True, **arrays: np.ndarray) -> Path:
    """Write named arrays in .npz format to `path` atomically (no suffix is added); return the path."""
    target = Path(path)
    with atomic_path(target) as tmp:
        with open(tmp, "wb") as f:
            (np.savez_compressed if compressed else np.savez)(f, **arrays)
    return target
