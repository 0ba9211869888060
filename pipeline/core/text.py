"""Decoding the text files a user gives (split files, benchmark JSON, predictions, configs).

UTF-8, with a leading byte-order mark dropped (editors on Windows write one; kept, it would
be part of the first scene id or JSON token), and JSON nested too deep for the parser
refused like malformed JSON: every problem is one `InputError` naming the file.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from pipeline.core.errors import InputError

BOM = "\ufeff"


def decode_utf8(data: bytes, where: Path | str) -> str:
    """`data` as UTF-8 text without a leading BOM; bad bytes are an `InputError` naming
    `where` and the first bad byte (counted from 1)."""
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as err:
        raise InputError(where, f"not valid UTF-8 (byte {err.start + 1})") from err
    return text.removeprefix(BOM)


def read_text(path: Path | str) -> str:
    """The text of the UTF-8 file at `path` (see `decode_utf8`)."""
    path = Path(path)
    return decode_utf8(path.read_bytes(), path)


def parse_json(text: str, where: Path | str) -> Any:
    """The JSON value of `text`; malformed, or nested deeper than the parser recurses (about
    a thousand levels, far beyond any benchmark file), is an `InputError` naming `where`."""
    try:
        return json.loads(text)
    except json.JSONDecodeError as err:
        position = f"line {err.lineno}, column {err.colno}"
        raise InputError(where, f"not valid JSON ({err.msg}, {position})") from err
    except RecursionError as err:
        raise InputError(where, "not valid JSON (nested too deep to parse)") from err


def read_json(path: Path | str) -> Any:
    """The JSON value in the UTF-8 file at `path`, with the errors above."""
    path = Path(path)
    return parse_json(read_text(path), path)
