"""Files in and out. Reading: one safe reader for every user-named path (a world, demonstrations, a
checkpoint, a config), whose errors name the file and the fix. Writing: atomic, a file is either the old
one or the complete new one, never half-written.

This module imports torch only when a ``.pt`` file is read or written, so world and config checks stay
fast (``cirl_rl.model.world`` reads through it before any heavy import).
"""

from __future__ import annotations

import json
import math
import os
import tempfile
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = ["InputError", "atomic_torch_save", "atomic_write", "atomic_write_json", "atomic_write_text",
           "check_output_dir", "fmt_num", "load_json_text", "read_bytes", "read_text", "torch_load"]

#: files larger than this are refused before they are read (a world or a config is a few kB)
MAX_TEXT_BYTES = 64 * 2 ** 20


class InputError(ValueError):
    """Bad user input (a file or a field). The message names the file or key, the field and the fix."""


def fmt_num(x: Any) -> str:
    """A number as a user wrote it: ``0.1``, ``1e+300``, ``nan`` (never ``np.float64(0.1)``)."""
    if isinstance(x, bool):
        return str(x).lower()
    if isinstance(x, int):
        return str(x)
    try:
        f = float(x)
    except (TypeError, ValueError, OverflowError):
        return repr(x)
    if math.isnan(f) or math.isinf(f):
        return str(f)
    return f"{f:.10g}"


def fmt_value(x: Any, limit: int = 80) -> str:
    """A JSON-ish value, plain numbers, shortened to ``limit`` characters."""
    if isinstance(x, (list, tuple)):
        s = "[" + ", ".join(fmt_value(v, limit) for v in x) + "]"
    elif isinstance(x, dict):
        s = "{" + ", ".join(f"{k!r}: {fmt_value(v, limit)}" for k, v in x.items()) + "}"
    elif isinstance(x, (int, float)) or type(x).__module__ == "numpy":
        s = fmt_num(x)
    else:
        s = repr(x)
    return s if len(s) <= limit else s[: limit - 3] + "..."


def read_bytes(path: str | Path, what: str = "file", max_bytes: int | None = None) -> bytes:
    """The bytes of a regular file, or an :class:`InputError` naming ``path`` and the fix.

    A directory, a missing file, an unreadable one (permissions, a device) or one larger than
    ``max_bytes`` is refused before anything is read.
    """
    path = Path(path)
    try:
        if not path.exists():
            raise InputError(f"{path}: no such {what}; check the path")
        if path.is_dir():
            raise InputError(f"{path}: is a directory, not a {what}; pass the file inside it")
        if not path.is_file():
            raise InputError(f"{path}: is not a regular file (a device or a pipe), not a {what}; pass the file")
        size = path.stat().st_size
        if max_bytes is not None and size > max_bytes:
            raise InputError(f"{path}: is {size} bytes, too large for a {what} (at most {max_bytes}); "
                             f"pass the right file")
        with open(path, "rb") as f:
            return f.read()
    except InputError:
        raise
    except (OSError, MemoryError) as e:
        why = getattr(e, "strerror", None) or type(e).__name__
        raise InputError(f"{path}: cannot be read as a {what} ({why}); check the path and its permissions") from None


def read_text(path: str | Path, what: str = "text file", max_bytes: int = MAX_TEXT_BYTES) -> str:
    """A UTF-8 text file (a BOM is allowed), or an :class:`InputError` that says it is binary or not UTF-8."""
    data = read_bytes(path, what, max_bytes)
    if not data.strip():
        raise InputError(f"{path}: is empty, not a {what}; pass a {what} (see envs/ and recipes/configs/)")
    if b"\x00" in data[:8192]:
        raise InputError(f"{path}: is a binary file (it holds NUL bytes), not a {what}; pass the text {what}")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        line = data[: e.start].count(b"\n") + 1
        raise InputError(f"{path}: is not UTF-8 text (byte 0x{data[e.start]:02x} on line {line}); "
                         f"save the {what} as UTF-8") from None


def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict:
    out: dict = {}
    for k, v in pairs:
        if k in out:
            raise _DuplicateKey(k)
        out[k] = v
    return out


class _DuplicateKey(Exception):
    def __init__(self, key: str):
        super().__init__(key)
        self.key = key


def load_json_text(text: str, where: str, what: str = "JSON file") -> Any:
    """Parse JSON strictly: a key twice in one object, a syntax error or a number too long to read is an
    :class:`InputError` naming ``where``. (NaN and Infinity parse; the field checks reject them by name.)"""
    try:
        return json.loads(text, object_pairs_hook=_no_duplicates)
    except _DuplicateKey as e:
        raise InputError(f"{where}: field '{e.key}' appears twice in one object; JSON would silently keep the "
                         f"last one: remove one of them") from None
    except json.JSONDecodeError as e:
        raise InputError(f"{where}: not valid JSON ({e.msg} at line {e.lineno}, column {e.colno}); "
                         f"fix the syntax there") from None
    except (ValueError, RecursionError, MemoryError) as e:  # an integer of 5000 digits, [[[[...]]]] 10^5 deep
        raise InputError(f"{where}: cannot be read as a {what} ({type(e).__name__}: {str(e)[:120]}); "
                         f"fix the value") from None


def check_output_dir(path: str | Path, key: str) -> Path:
    """``path`` can be an output folder: it does not exist yet, or it is a writable folder. Else an
    :class:`InputError` naming the config ``key``. Nothing is created here."""
    path = Path(path).expanduser()
    p = path
    while not p.exists() and p != p.parent:
        p = p.parent
    if p.exists() and not p.is_dir():
        where = "is" if p == path else f"lies under {p}, which is"
        raise InputError(f"config key '{key}': {path} {where} a file, not a folder; choose a folder path")
    if p.exists() and not os.access(p, os.W_OK | os.X_OK):
        raise InputError(f"config key '{key}': {p} is not writable; choose a folder you can write")
    return path


def atomic_write(path: str | Path, write: Callable[[Any], None], mode: str = "wb") -> Path:
    """Call ``write(fileobj)`` on a temporary file beside ``path``, fsync it, then ``os.replace`` it.

    If ``write`` raises, the temporary file is removed and ``path`` is untouched.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; give the file normal permissions
    try:
        with os.fdopen(fd, mode) as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path


def atomic_torch_save(obj: Any, path: str | Path) -> Path:
    """``torch.save`` made atomic."""
    import torch

    return atomic_write(path, lambda f: torch.save(obj, f))


def atomic_write_text(path: str | Path, text: str) -> Path:
    return atomic_write(path, lambda f: f.write(text), mode="w")


def atomic_write_json(path: str | Path, obj: Any) -> Path:
    return atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=False, default=_json_default) + "\n")


def _json_default(x):
    if hasattr(x, "tolist"):  # torch tensors, numpy arrays and scalars
        return x.tolist()
    if isinstance(x, Path):
        return str(x)
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def torch_load(path: str | Path, what: str = "file") -> Any:
    """``torch.load`` with ``weights_only=True``, or an :class:`InputError` that names the file and the fix.

    A missing path, a directory, an empty, truncated or foreign file all give one line. The advice of
    torch to load with ``weights_only=False`` is never passed on: that would run code from the file.
    """
    import io as _io

    import torch

    path = Path(path)
    data = read_bytes(path, what)
    if not data:
        raise InputError(f"{path}: is empty (0 bytes), not a {what}; it was not written completely, regenerate it")
    try:
        with warnings.catch_warnings():  # torch's warnings about a foreign file's pickle protocol: the error says it
            warnings.simplefilter("ignore")
            return torch.load(_io.BytesIO(data), map_location="cpu", weights_only=True)
    except MemoryError:
        raise InputError(f"{path}: too large to load as a {what}; pass the right file") from None
    except Exception as e:  # truncated, foreign, corrupted, or pickles something other than tensors
        kind = "holds objects other than tensors and plain values" if "Unsupported global" in str(e) \
            else "is truncated, corrupt or not written by torch.save"
        raise InputError(f"{path}: cannot be read as a cirl-rl {what}: it {kind} ({type(e).__name__}); "
                         f"pass a {what} that cirl-rl wrote, or regenerate it") from None
