"""Reading GNSS text products (RINEX, SP3) that may be gzip-compressed."""

from __future__ import annotations

import gzip
from pathlib import Path

from fgnav.errors import FgnavInputError


def read_bytes_gunzipped(path: Path, kind: str) -> bytes:
    """The bytes of a file, gunzipped when it starts with the gzip magic; unreadable or corrupt files raise
    FgnavInputError naming the file (``kind`` says what it should be, e.g. "RINEX navigation file")."""
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise FgnavInputError(f"{path}: cannot read {kind} ({exc})") from exc
    if raw[:2] == b"\x1f\x8b":
        try:
            raw = gzip.decompress(raw)
        except (OSError, EOFError) as exc:
            raise FgnavInputError(f"{path}: corrupt or truncated gzip stream ({exc})") from exc
    return raw


def read_text_lines(path: Path, kind: str) -> list[str]:
    """The lines of a plain or gzip-compressed ASCII file (:func:`read_bytes_gunzipped`)."""
    return read_bytes_gunzipped(path, kind).decode("ascii", errors="replace").splitlines()
