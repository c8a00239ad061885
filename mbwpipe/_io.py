"""Small file helpers shared by every format: atomic writes and hashes."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, BinaryIO


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike[str]) -> Iterator[BinaryIO]:
    """Open a temporary file beside ``path``; rename it onto ``path`` on success.

    On any exception the temporary file is removed and ``path`` is left as
    it was, so a failed stage never leaves a half-written output.
    """
    target = Path(path)
    if target.exists() and target.is_dir():
        raise IsADirectoryError(f"{target} is a directory")
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """A temporary path beside ``path`` for writers that take a file name; renamed onto ``path`` on success."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, 0o644)
        os.replace(tmp, target)
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes) -> None:
    with atomic_output(path) as fh:
        fh.write(data)


def write_all_atomic(items: Sequence[tuple[str | os.PathLike[str], bytes]]) -> None:
    """Write several outputs of one stage: all are written to temporary files first, then renamed, so a
    failure while writing leaves none of them."""
    with contextlib.ExitStack() as stack:
        handles = [(stack.enter_context(atomic_output(path)), data) for path, data in items]
        for fh, data in handles:
            fh.write(data)


def read_json_document(path: str | os.PathLike[str], format_name: str, supported: int, what: str) -> dict[str, Any]:
    """A versioned JSON file as a dict: it exists, parses, names ``format_name`` and a version up to ``supported``.

    ``what`` names the kind of file in the errors (``"parameter"``, ``"diagnosis"``).
    """
    from .errors import FormatError

    p = Path(path)
    if not p.is_file():
        raise FormatError(f"{p}: no such {what} file")
    try:
        body = json.loads(p.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise FormatError(f"{p}: not a JSON {what} file ({exc})") from None
    if not isinstance(body, dict) or body.get("format") != format_name:
        raise FormatError(f"{p}: not an {format_name} file")
    check_version(p, what, body.get("version"), supported)
    return body


def sha256_file(path: str | os.PathLike[str]) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def file_provenance(**files: str | os.PathLike[str]) -> dict[str, str]:
    """Name and SHA-256 of each input file, e.g. ``{"recording": "r.mcap", "recording_sha256": "..."}``.

    Parameters
    ----------
    **files : path-like
        The files by the role they play (``recording=...``, ``params=...``).

    Returns
    -------
    dict
        ``ROLE`` (the file's name) and ``ROLE_sha256`` for each role, in the order given.
    """
    out: dict[str, str] = {}
    for role, path in files.items():
        out[role] = Path(path).name
        out[f"{role}_sha256"] = sha256_file(path)
    return out


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def to_json(obj: object, *, indent: int = 2) -> str:
    """JSON text with objects indented and lists of numbers/strings on one line.

    Deterministic (key order kept, floats as ``repr``), no NaN or infinity
    (raises ``ValueError``), ends with a newline.
    """

    def enc(o: object, level: int) -> str:
        pad = " " * (indent * (level + 1))
        end = " " * (indent * level)
        if isinstance(o, dict):
            if not o:
                return "{}"
            items = [f"{pad}{json.dumps(str(k), ensure_ascii=False)}: {enc(v, level + 1)}" for k, v in o.items()]
            return "{\n" + ",\n".join(items) + "\n" + end + "}"
        if isinstance(o, (list, tuple)):
            if not o:
                return "[]"
            if all(not isinstance(v, (dict, list, tuple)) for v in o):
                return "[" + ", ".join(enc(v, level + 1) for v in o) + "]"
            if all(isinstance(v, (list, tuple)) and all(not isinstance(x, (dict, list, tuple)) for x in v) for v in o):
                return "[\n" + ",\n".join(pad + enc(v, level + 1) for v in o) + "\n" + end + "]"
            return "[\n" + ",\n".join(pad + enc(v, level + 1) for v in o) + "\n" + end + "]"
        return json.dumps(o, ensure_ascii=False, allow_nan=False)

    return enc(obj, 0) + "\n"


def check_version(origin: object, what: str, version: object, supported: int) -> int:
    """Validate an integer format version: an error names the file, the format and both versions.

    Raises :class:`mbwpipe.errors.FormatError` for a missing, invalid or newer version.
    """
    from . import __version__
    from .errors import FormatError

    try:
        v = int(version)  # type: ignore[call-overload]
    except (TypeError, ValueError):
        raise FormatError(f"{origin}: unreadable {what} format version {version!r}") from None
    if isinstance(version, bool) or v < 1 or (isinstance(version, float) and version != v):
        raise FormatError(f"{origin}: invalid {what} format version {version!r}")
    if v > supported:
        raise FormatError(
            f"{origin}: {what} format version {v} is newer than this mbwpipe {__version__} reads "
            f"(up to {supported}); upgrade mbwpipe"
        )
    return v
