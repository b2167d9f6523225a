"""Bounded reading of every file a command is given (a scenario, the files it names, a
recording): one reader, so that no input can hang a command, exhaust its memory or end
in a traceback.

* only a regular file is read: a FIFO, a device or a folder is refused without blocking
  (it is opened non-blocking and checked before the first read);
* a size cap per kind of file (`TOML_BYTES`, `CSV_BYTES`), checked on the size and again
  on the bytes read (a /proc file reports size 0);
* text is UTF-8: a UTF-8 byte-order mark (as Excel and Notepad write) is skipped, a
  UTF-16/32 one is named, a byte that is not UTF-8 or a NUL byte is refused at its offset;
* TOML (files and `--set` values) nested deeper than `TOML_DEPTH` levels is refused
  before Python's recursion limit is met (tomllib recurses per level).

Each refusal raises `UnreadableInput` whose ``reason`` the callers put into their own
one-line error (the file, the key that named it, the reason).
"""

from __future__ import annotations

import codecs
import csv
import os
import stat
import tomllib
from pathlib import Path
from typing import Any

TOML_BYTES = 4 * 2**20  # a scenario of 10 000 robots is ~0.6 MB
CSV_BYTES = 64 * 2**20  # ~2 million t,x,y rows; a recording of hours at 50 Hz
TOML_DEPTH = 16  # tables and arrays: a scenario needs 4
BRACKETS = 100  # open brackets in a row: refused before tomllib's recursion (~3 frames a level) nears 1000
BOMS = {codecs.BOM_UTF32_LE: "UTF-32", codecs.BOM_UTF32_BE: "UTF-32", codecs.BOM_UTF16_LE: "UTF-16",
        codecs.BOM_UTF16_BE: "UTF-16"}  # UTF-32 LE first: it starts with UTF-16 LE's mark


class UnreadableInput(ValueError):
    """A file or text that formsafe will not read; ``reason`` says why (without the path)."""

    def __init__(self, path: str | Path, reason: str):
        self.path, self.reason = str(path), reason
        super().__init__(f"{path}: {reason}")


def _mib(n: int) -> str:
    return f"{n / 2**20:g} MiB"


def read_bytes(path: str | Path, limit: int) -> bytes:
    """The bytes of a regular file of at most `limit` bytes (else `UnreadableInput`)."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)  # a FIFO's open must not wait for a writer
    except FileNotFoundError:
        raise UnreadableInput(path, "file not found") from None
    except OSError as exc:
        raise UnreadableInput(path, f"cannot be opened ({exc.strerror or exc})") from None
    with os.fdopen(fd, "rb") as fh:
        st = os.fstat(fh.fileno())
        if not stat.S_ISREG(st.st_mode):
            raise UnreadableInput(path, "not a regular file (a FIFO, device, socket or folder): formsafe reads files")
        if st.st_size > limit:
            raise UnreadableInput(path, f"{st.st_size} bytes, more than the {_mib(limit)} such a file may have")
        try:
            data = fh.read(limit + 1)
        except OSError as exc:  # e.g. /proc/self/mem: EIO
            raise UnreadableInput(path, f"cannot be read ({exc.strerror or exc})") from None
    if len(data) > limit:
        raise UnreadableInput(path, f"more than the {_mib(limit)} such a file may have")
    return data


def decode_text(data: bytes, path: str | Path) -> str:
    """UTF-8 text (a leading UTF-8 byte-order mark skipped; see the module docstring)."""
    for bom, name in BOMS.items():
        if data.startswith(bom):
            raise UnreadableInput(path, f"{name} text (byte-order mark {bom.hex(' ').upper()}): save it as UTF-8")
    skip = len(codecs.BOM_UTF8) if data.startswith(codecs.BOM_UTF8) else 0
    try:
        text = data[skip:].decode("utf-8")
    except UnicodeDecodeError as exc:
        raise UnreadableInput(path, f"not UTF-8 text (byte {exc.start + skip})") from None
    nul = text.find("\0")
    if nul >= 0:
        raise UnreadableInput(path, f"not a text file (a NUL byte at character {nul + skip})")
    return text


def read_text(path: str | Path, limit: int) -> str:
    """A bounded regular file as UTF-8 text."""
    return decode_text(read_bytes(path, limit), path)


def csv_rows(text: str, path: str | Path) -> list[list[str]]:
    """The rows of a CSV text (a field past csv's limit or a stray quote: `UnreadableInput`)."""
    try:
        return list(csv.reader(text.splitlines()))
    except csv.Error as exc:
        raise UnreadableInput(path, f"not a readable CSV ({exc})") from None


def _depth(value: Any) -> int:
    """How deep tables and arrays nest in a parsed TOML value (iterative: no recursion limit)."""
    deepest, stack = 0, [(value, 0)]
    while stack:
        node, d = stack.pop()
        if isinstance(node, dict):
            stack += [(v, d + 1) for v in node.values()]
        elif isinstance(node, list):
            stack += [(v, d + 1) for v in node]
        deepest = max(deepest, d)
    return deepest


def parse_toml(text: str, where: str | Path) -> dict[str, Any]:
    """tomllib.loads, with nesting deeper than TOML_DEPTH refused (UnreadableInput) and
    a syntax error re-raised as tomllib.TOMLDecodeError."""
    # Every level of nesting opens a bracket or a brace (a dotted key does not recurse): count
    # them before tomllib recurses into them; the parsed value's depth then decides exactly.
    if text.count("[") + text.count("{") > BRACKETS and _bracket_depth(text) > BRACKETS:
        raise UnreadableInput(where, f"nested deeper than {TOML_DEPTH} levels of arrays and tables")
    try:
        data = tomllib.loads(text)
    except RecursionError:
        raise UnreadableInput(where, f"nested deeper than {TOML_DEPTH} levels of arrays and tables") from None
    if _depth(data) > TOML_DEPTH + 1:
        raise UnreadableInput(where, f"nested deeper than {TOML_DEPTH} levels of arrays and tables")
    return data


def _bracket_depth(text: str) -> int:
    """The deepest run of open [ and { outside quoted strings and comments (an upper bound
    on tomllib's recursion; a table header [a] opens and closes at once)."""
    depth = deepest = 0
    quote, comment, escaped = "", False, False
    for ch in text:
        if comment:
            comment = ch != "\n"
        elif quote:
            if escaped:
                escaped = False
            elif ch == "\\" and quote == '"':
                escaped = True
            elif ch == quote or ch == "\n":
                quote = ""
        elif ch in "\"'":
            quote = ch
        elif ch == "#":
            comment = True
        elif ch in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif ch in "]}":
            depth = max(depth - 1, 0)
    return deepest
