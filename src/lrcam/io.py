"""Atomic file writes (a reader never sees a half-written file, an interrupt leaves none), a
folder's exclusive lock, the package's shipped data files, and TOML and JSON-lines reading with
one-line errors."""

from __future__ import annotations

import errno
import fcntl
import importlib.resources
import json
import math
import os
import secrets
import stat
import tokenize
import tomllib
import zipfile
import zlib
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any


def name_max(folder: str | Path) -> int:
    """The longest file name (in bytes) ``folder``'s filesystem allows, or of its nearest
    existing folder; 255 where the system does not say."""
    where = Path(folder)
    while not where.exists() and where != where.parent:
        where = where.parent
    try:
        return int(os.pathconf(where, "PC_NAME_MAX"))
    except (OSError, ValueError):
        return 255


def _create_beside(path: Path, shown: Path) -> Path:
    """A new empty file in ``path``'s folder (so the rename never crosses a device), named
    ``.NAME.RANDOM.SUFFIX``, or ``.lrcam.RANDOM.SUFFIX`` where that would be longer than the
    filesystem allows: hidden, and ending like ``path`` so that a writer which appends a suffix
    to a name it does not recognise (``np.savez``) or picks the format by it leaves it alone.
    Created with mode 0666 less the umask, the permissions a plain ``open(path, "w")`` gives.
    Errors name ``shown``, the path the caller gave."""
    limit = name_max(path.parent)
    for _ in range(100):
        token = secrets.token_hex(4)
        names = (f".{path.name}.{token}{path.suffix}", f".lrcam.{token}{path.suffix}",
                 f".lrcam.{token}")
        name = next((n for n in names if len(os.fsencode(n)) <= limit), names[-1])
        tmp = path.with_name(name)
        try:
            os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
        except FileExistsError:
            continue
        except OSError as err:  # e.g. a folder we may not write to: say which file we wanted
            raise _about_target(err, shown) from None
        return tmp
    raise FileExistsError(errno.EEXIST, "no free temporary name beside it", str(shown))


def _about_target(err: OSError, path: Path) -> OSError:
    """``err``, an error about the temporary file, as the same error about ``path`` (a failed
    rename ``tmp -> path`` becomes one about ``path`` alone), with the original's traceback."""
    return type(err)(err.errno, err.strerror, str(path)).with_traceback(err.__traceback__)


def real_target(path: str | Path) -> Path:
    """The file a write to ``path`` must replace: ``path`` with every symbolic link resolved
    (so a link stays a link and its target gets the new content). An OSError naming ``path``
    where that is no regular file to replace: a folder, a device, a FIFO, a socket, a link
    loop, or a name longer than the filesystem allows."""
    given = Path(path)
    real = Path(os.path.realpath(given))
    if len(os.fsencode(real.name)) > name_max(real.parent):
        raise OSError(errno.ENAMETOOLONG, "File name too long", str(given))
    try:
        mode = os.stat(real).st_mode
    except (FileNotFoundError, NotADirectoryError):
        return real  # a new file (a missing folder on the way is made, or refused, later)
    except OSError as err:  # e.g. a link loop
        raise _about_target(err, given) from None
    if stat.S_ISDIR(mode):
        raise IsADirectoryError(errno.EISDIR, "Is a directory", str(given))
    if not stat.S_ISREG(mode):
        raise OSError(errno.EINVAL, "not a regular file (a device, FIFO or socket); lrcam "
                      "writes regular files only", str(given))
    return real


def atomic_write(path: str | Path, write: Callable[[str], None]) -> None:
    """Call ``write(tmp)`` on a new empty file beside ``path``, then rename it to ``path``.

    A reader sees the old file or the whole new one, never half of it. The new file has the
    permissions a plain ``open(path, "w")`` would give it (0666 less the umask). On any failure,
    an interrupt included, the temporary file is removed and ``path`` is left as it was; an
    ``OSError`` names ``path``, never the temporary file. A ``path`` that is a symbolic link is
    written through (its target is replaced, the link stays); one that exists but is no regular
    file (a folder, a device such as /dev/null, a FIFO) is refused before ``write`` is called
    (:func:`real_target`).
    """
    shown = Path(path)
    real = real_target(shown)
    real.parent.mkdir(parents=True, exist_ok=True)
    tmp = _create_beside(real, shown)
    try:
        write(str(tmp))
        os.replace(tmp, real)
    except BaseException as err:
        tmp.unlink(missing_ok=True)
        # An error about the temporary file, or one of a write that names no file at all (a
        # full disk: "No space left on device"), is one about the target.
        if isinstance(err, OSError) and (str(tmp) in (err.filename, err.filename2)
                                         or err.filename is None):
            raise _about_target(err, shown) from None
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


class FolderInUse(ValueError):
    """Another process (or another block of this one) holds the folder's :func:`folder_lock`."""


LOCK_NAME = ".lock"


@contextmanager
def folder_lock(folder: str | Path, what: str = "run folder",
                user: str = "lrcam train") -> Iterator[Path]:
    """Hold an exclusive lock on ``folder`` (made if missing) for the block: ``flock`` on
    ``folder/.lock``, which holds the holder's pid and is removed on the way out. Whoever else
    asks for it meanwhile, in another process or this one, gets :class:`FolderInUse` at once:
    "run folder 'D' is in use by another lrcam train (pid N)". The system lets go of the lock
    when its holder dies, even by kill -9; a ``.lock`` file left then is taken over. A
    filesystem without locks is an OSError naming the lock file."""
    where = Path(folder)
    where.mkdir(parents=True, exist_ok=True)
    lock = where / LOCK_NAME
    fd = _take_lock(lock, f"{what} {str(where)!r} is in use by another {user}")
    try:
        yield lock
    finally:
        try:
            lock.unlink(missing_ok=True)  # before letting go: see _take_lock
        finally:
            os.close(fd)


def _take_lock(lock: Path, busy: str) -> int:
    """An open descriptor of ``lock`` holding its flock, our pid written in it."""
    while True:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = os.read(fd, 32).decode(errors="replace").strip()
                raise FolderInUse(f"{busy} (pid {holder})" if holder.isdigit() else busy
                                  ) from None
            except OSError as err:
                raise OSError(err.errno, f"cannot lock it: {err.strerror}", str(lock)) from None
            # A holder removes the file before it lets go, so the file locked here may be gone
            # from the path, another one in its place: then lock that one.
            try:
                ours = os.path.samestat(os.fstat(fd), os.stat(lock))
            except FileNotFoundError:
                ours = False
            if ours:
                os.ftruncate(fd, 0)
                os.write(fd, f"{os.getpid()}\n".encode())
                return fd
        except BaseException:
            os.close(fd)
            raise
        os.close(fd)


@contextmanager
def waiting_lock(path: str | Path) -> Iterator[bool]:
    """Hold an exclusive ``flock`` on ``path`` (made if missing) for the block, waiting for
    another holder to let go: whether it is held. Where the lock file cannot be made (a cache
    folder that cannot be written) the block runs without it (False): a lock that cannot be
    had must not stop the work it guards."""
    try:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    except OSError:
        yield False
        return
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
        except OSError:  # a filesystem without locks
            yield False
            return
        yield True
    finally:
        os.close(fd)  # lets go of the lock


def read_toml(path: str | Path, what: str) -> dict[str, Any]:
    """A TOML file as a dict; a missing, undecodable or invalid file is a one-line ValueError
    naming it (``what`` says which kind of file, e.g. "config file")."""
    p = Path(path)
    if p.exists() and not p.is_file():  # a FIFO blocked the read until Ctrl-C
        raise ValueError(f"{what} {str(p)!r} is not a regular file")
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
