"""Atomic file writes (a reader never sees a half-written file, an interrupt leaves none), the
package's shipped data files, and TOML and JSON-lines reading with one-line errors."""

from __future__ import annotations

import errno
import importlib.resources
import json
import math
import os
import secrets
import tokenize
import tomllib
import zipfile
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import Any


def _create_beside(path: Path) -> Path:
    """A new empty file in ``path``'s folder (so the rename never crosses a device), named
    ``.NAME.RANDOM.SUFFIX``: hidden, and ending like ``path`` so that a writer which appends a
    suffix to a name it does not recognise (``np.savez``) leaves it alone. Created with mode 0666
    less the umask, the permissions a plain ``open(path, "w")`` gives."""
    for _ in range(100):
        tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}{path.suffix}")
        try:
            os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
        except FileExistsError:
            continue
        except OSError as err:  # e.g. a folder we may not write to: say which file we wanted
            raise _about_target(err, path) from None
        return tmp
    raise FileExistsError(errno.EEXIST, "no free temporary name beside it", str(path))


def _about_target(err: OSError, path: Path) -> OSError:
    """``err``, an error about the temporary file, as the same error about ``path`` (a failed
    rename ``tmp -> path`` becomes one about ``path`` alone), with the original's traceback."""
    return type(err)(err.errno, err.strerror, str(path)).with_traceback(err.__traceback__)


def atomic_write(path: str | Path, write: Callable[[str], None]) -> None:
    """Call ``write(tmp)`` on a new empty file beside ``path``, then rename it to ``path``.

    A reader sees the old file or the whole new one, never half of it. The new file has the
    permissions a plain ``open(path, "w")`` would give it (0666 less the umask). On any failure,
    an interrupt included, the temporary file is removed and ``path`` is left as it was; an
    ``OSError`` names ``path``, never the temporary file.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _create_beside(path)
    try:
        write(str(tmp))
        os.replace(tmp, path)
    except BaseException as err:
        tmp.unlink(missing_ok=True)
        if isinstance(err, OSError) and err.filename == str(tmp):
            raise _about_target(err, path) from None
        raise


def atomic_write_text(path: str | Path, text: str) -> None:
    def write(tmp: str) -> None:
        Path(tmp).write_text(text)

    atomic_write(path, write)


def atomic_write_json(path: str | Path, obj: Any) -> None:
    """``obj`` as indented JSON and a final newline."""
    atomic_write_text(path, json.dumps(obj, indent=2) + "\n")


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    def write(tmp: str) -> None:
        Path(tmp).write_bytes(data)

    atomic_write(path, write)


def read_toml(path: str | Path, what: str) -> dict[str, Any]:
    """A TOML file as a dict; a missing, undecodable or invalid file is a one-line ValueError
    naming it (``what`` says which kind of file, e.g. "config file")."""
    p = Path(path)
    try:
        return tomllib.loads(p.read_text())
    except FileNotFoundError:
        raise ValueError(f"{what} {str(p)!r} does not exist") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"{what} {str(p)!r} is not valid TOML: {err}") from None


# What numpy's np.load (allow_pickle=False) raises for a damaged .npy/.npz file: besides the
# usual I/O and format errors, zipfile's for bad headers (encryption flags, unknown methods and
# versions: RuntimeError, NotImplementedError), zlib's for bad compressed data, and the parser's
# for a garbled .npy header (SyntaxError, tokenize.TokenError).
NPZ_READ_ERRORS = (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error,
                   RuntimeError, SyntaxError, tokenize.TokenError)


def read_jsonl(path: str | Path, what: str, numbers: tuple[str, ...] = ()) -> list[dict[str, Any]]:
    """The rows of a JSON-lines log (one JSON object per line, e.g. a run's metrics.jsonl), each
    holding the keys ``numbers`` as finite numbers. A last line that is not JSON was cut by an
    interruption and is dropped; any other bad line is a one-line ValueError naming the file
    (``what`` says which kind, e.g. "metrics file"), the line and the bad value."""
    p = Path(path)
    try:
        lines = p.read_text().splitlines()
    except FileNotFoundError:
        raise ValueError(f"{what} {str(p)!r} does not exist") from None
    except UnicodeDecodeError:
        raise ValueError(f"{what} {str(p)!r} is not text") from None
    rows = []
    for n, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except (json.JSONDecodeError, RecursionError):
            if n == len(lines):
                break  # cut by an interruption
            raise ValueError(f"{what} {str(p)!r} line {n} is not JSON: {line[:60]!r}") from None
        if not isinstance(row, dict):
            raise ValueError(f"{what} {str(p)!r} line {n} is not a JSON object: {line[:60]!r}")
        for key in numbers:
            v = row.get(key)
            if key not in row:
                raise ValueError(f"{what} {str(p)!r} line {n} has no {key}: {line[:60]!r}")
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ValueError(f"{what} {str(p)!r} line {n}: {key} must be a number, "
                                 f"got {v!r}")
        rows.append(row)
    return rows


def package_path(*parts: str) -> Path:
    """A file or folder shipped in the ``lrcam`` package (``package_path("ros2",
    "cyclonedds-loopback.xml")``), found with ``importlib.resources`` so it works from a source
    checkout and an installed wheel alike."""
    where = importlib.resources.files("lrcam")
    for part in parts:
        where = where / part
    return Path(str(where))


def data_path(*parts: str) -> Path:
    """A file or folder shipped in ``lrcam/data`` (``data_path()`` is the folder itself,
    ``data_path("training", "paper_metrics.jsonl")`` a file in it)."""
    return package_path("data", *parts)
