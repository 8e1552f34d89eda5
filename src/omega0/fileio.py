"""Atomic file writes: a reader sees the old file or the new one, never a part of either.

    atomic_write(path, write_fn)    write_fn(tmp) writes a temporary file beside `path`;
                                    it is fsynced and renamed over `path`
    atomic_write_bytes / _text / _json(path, ...)
    replace_dir(tmp, final, old)    a complete directory `tmp` renamed into place as `final`

A write that fails (an exception, a KeyboardInterrupt) leaves `path` as it was and removes
the temporary file. The temporary file is created like any other (the umask sets its
mode), so the result has the permissions a plain `open(path, "w")` would give it.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any


def atomic_write(path: str | os.PathLike, write_fn: Callable[[Path], Any], *, suffix: str = ".tmp") -> Path:
    """Write `path` atomically: `write_fn(tmp)` fills a temporary file beside it, then it replaces `path`.

    `suffix` ends the temporary name (for writers that pick a format from it, e.g. ".mp4").
    Missing parent directories are created. Returns `path`.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _new_temp(path, suffix)
    try:
        write_fn(tmp)
        _fsync(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    return atomic_write(path, lambda tmp: tmp.write_bytes(data))


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    return atomic_write(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))


def atomic_write_json(path: str | os.PathLike, obj: Any, *, indent: int = 4, sort_keys: bool = False) -> Path:
    """`obj` as UTF-8 JSON with a final newline."""
    text = json.dumps(obj, indent=indent, sort_keys=sort_keys, ensure_ascii=False) + "\n"
    return atomic_write_text(path, text)


def replace_dir(tmp: str | os.PathLike, final: str | os.PathLike, old: str | os.PathLike) -> Path:
    """Rename the complete directory `tmp` to `final`. A `final` already there is first renamed to `old`
    (a name the caller's recovery knows) and removed afterwards, so that a complete directory is in place
    at every moment but between the two renames. Returns `final`."""
    tmp, final, old = Path(tmp), Path(final), Path(old)
    if final.exists():
        os.replace(final, old)
        os.replace(tmp, final)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, final)
    return final


def _new_temp(path: Path, suffix: str) -> Path:
    """Create an empty, uniquely named file beside `path` (hidden, so no listing mistakes it for `path`)."""
    for _ in range(100):
        tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}{suffix}")
        try:
            os.close(os.open(tmp, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666))
        except FileExistsError:
            continue
        return tmp
    raise FileExistsError(f"no free temporary name beside {path}")


def _fsync(path: Path) -> None:
    """Flush `path` to disk before the rename, so that a power loss cannot leave a renamed empty file."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


__all__ = ["atomic_write", "atomic_write_bytes", "atomic_write_json", "atomic_write_text"]
