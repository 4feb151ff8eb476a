"""Atomic file writes (a reader never sees a half-written file, an interrupt leaves none), the
package's shipped data files, and TOML reading with one-line errors."""

from __future__ import annotations

import importlib.resources
import os
import tempfile
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any


def _read_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_UMASK = _read_umask()


def atomic_write(path: str | Path, write: Callable[[str], None]) -> None:
    """Call ``write(tmp_path)`` on a temporary file next to ``path``, then rename it into place."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=path.suffix)
    os.close(fd)
    try:
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600; give the file normal permissions
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: str | Path, text: str) -> None:
    def write(tmp: str) -> None:
        Path(tmp).write_text(text)

    atomic_write(path, write)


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


def data_path(*parts: str) -> Path:
    """A file or folder shipped in ``lrcam/data`` (``data_path()`` is the folder itself,
    ``data_path("training", "paper_metrics.jsonl")`` a file in it), found with
    ``importlib.resources`` so it works from a source checkout and an installed wheel alike."""
    where = importlib.resources.files("lrcam") / "data"
    for part in parts:
        where = where / part
    return Path(str(where))
