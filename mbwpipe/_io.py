"""Small file helpers shared by every format: atomic writes and hashes."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, BinaryIO


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike[str]) -> Iterator[BinaryIO]:
    """Open a temporary file beside ``path``; rename it onto ``path`` on success.

    On any exception the temporary file is removed and ``path`` is left as
    it was, so a failed stage never leaves a half-written output.  Missing
    parent directories are made; the file gets mode 0o644.

    Parameters
    ----------
    path : path-like
        The output file.

    Yields
    ------
    BinaryIO
        The temporary file, open for binary writing (flushed and synced
        before the rename).

    Raises
    ------
    IsADirectoryError
        ``path`` is a directory.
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
    """A temporary path beside ``path`` for writers that take a file name; renamed onto ``path`` on success.

    On any exception the temporary file is removed and ``path`` is left as
    it was.  Missing parent directories are made; the file gets mode 0o644.

    Parameters
    ----------
    path : path-like
        The output file.

    Yields
    ------
    Path
        The temporary file (it exists, empty) for the writer to overwrite.
    """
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
    """Write ``data`` to ``path`` through :func:`atomic_output`: a failure leaves ``path`` as it was.

    Parameters
    ----------
    path : path-like
        The output file.
    data : bytes
        Its whole content.
    """
    with atomic_output(path) as fh:
        fh.write(data)


def write_all_atomic(items: Sequence[tuple[str | os.PathLike[str], bytes]]) -> None:
    """Write several outputs of one stage: a failure while writing leaves none of them.

    Every output is written to a temporary file beside it (:func:`atomic_output`)
    and the files are renamed only once all are written.

    Parameters
    ----------
    items : sequence of (path-like, bytes)
        Each output file and its whole content.
    """
    with contextlib.ExitStack() as stack:
        handles = [(stack.enter_context(atomic_output(path)), data) for path, data in items]
        for fh, data in handles:
            fh.write(data)


def read_json_document(path: str | os.PathLike[str], format_name: str, supported: int, what: str) -> dict[str, Any]:
    """A versioned JSON file as a dict: it exists, parses, names ``format_name`` and a version up to ``supported``.

    Parameters
    ----------
    path : path-like
        The JSON file (UTF-8).
    format_name : str
        The value its ``format`` key must have (e.g. ``"mbwpipe.gap"``).
    supported : int
        The newest ``version`` this mbwpipe reads.
    what : str
        The kind of file, for the errors (``"parameter"``, ``"diagnosis"``).

    Returns
    -------
    dict
        The file's top-level object, unchanged.

    Raises
    ------
    FormatError
        No such file, not UTF-8 JSON, not an object naming ``format_name``,
        or a missing, invalid or newer version (:func:`check_version`).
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
    """SHA-256 of a file's bytes, read in 1 MiB chunks.

    Parameters
    ----------
    path : path-like
        The file.

    Returns
    -------
    str
        The digest, 64 lowercase hex digits.
    """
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
    """SHA-256 of ``data``.

    Parameters
    ----------
    data : bytes
        The bytes to hash.

    Returns
    -------
    str
        The digest, 64 lowercase hex digits.
    """
    return hashlib.sha256(data).hexdigest()


def to_json(obj: object, *, indent: int = 2) -> str:
    """JSON text with objects indented and lists of numbers/strings on one line.

    Deterministic (key order kept, floats as ``repr``), not ASCII-escaped,
    ends with a newline.  A list of such flat lists (a matrix) has one row
    per line.

    Parameters
    ----------
    obj : object
        Dicts (keys written with ``str``), lists, tuples, strings, numbers,
        booleans and None.
    indent : int, optional
        Spaces per nesting level.

    Returns
    -------
    str
        The JSON text.

    Raises
    ------
    ValueError
        A NaN or infinite float in ``obj``.
    TypeError
        A value JSON cannot represent (e.g. a numpy array).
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

    Parameters
    ----------
    origin : object
        What the errors name as the source, usually the file's path.
    what : str
        The kind of file, for the errors (``"parameter"``, ``"recording"``).
    version : object
        The version as read from the file (None when it has none).
    supported : int
        The newest version this mbwpipe reads.

    Returns
    -------
    int
        The version.

    Raises
    ------
    FormatError
        A missing or unreadable version, one that is not a whole number >= 1
        (booleans and fractional floats included), or one newer than ``supported``.
    """
    from ._version import __version__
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


def check_keys(table: Mapping[str, Any], known: Sequence[str], *, prefix: str = "") -> None:
    """A key the format does not know is an error naming it and the closest known key (a typo is not a default).

    Parameters
    ----------
    table : mapping
        The table read.
    known : sequence of str
        The keys it may have.
    prefix : str
        Put before the keys in the error (e.g. ``"sensor."``).

    Returns
    -------
    None

    Raises
    ------
    InputError
        An unknown key.
    """
    import difflib

    from .errors import InputError

    for key in table:
        if key not in known:
            close = difflib.get_close_matches(key, known, n=1, cutoff=0.6)
            hint = f" (did you mean {prefix}{close[0]}?)" if close else f" (known: {', '.join(known)})"
            raise InputError(f"unknown key {prefix}{key}{hint}")
