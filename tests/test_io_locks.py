"""A run folder's lock (one ``lrcam train`` at a time in a folder, let go when its holder dies,
even by kill -9) and the edges of atomic writes: names near the filesystem's limit, symbolic
links (written through) and targets that are no regular file (refused before any work)."""

from __future__ import annotations

import errno
import json
import os
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

from lrcam import io
from lrcam.cli import main
from lrcam.training.config import TrainConfig
from lrcam.training.train import config_toml, train

HOLD = """
import sys, time
from lrcam.io import folder_lock
with folder_lock(sys.argv[1]):
    print("locked", flush=True)
    time.sleep(120)
"""


def _hold(folder: Path) -> subprocess.Popen:
    """Another process holding ``folder``'s lock, once it has said so."""
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(folder)], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True)
    line = holder.stdout.readline() if holder.stdout else ""
    if line.strip() != "locked":
        holder.kill()
        pytest.fail(f"the holder did not take the lock: {line!r} {holder.communicate()[1]}")
    return holder


def test_a_second_train_in_a_run_folder_fails_at_once_until_the_holder_dies(tmp_path, capsys):
    run = tmp_path / "run"
    holder = _hold(run)
    busy = f"run folder {str(run)!r} is in use by another lrcam train (pid {holder.pid})"
    try:
        # A real train() in this process: refused before any work, nothing written.
        t0 = time.perf_counter()
        with pytest.raises(io.FolderInUse) as err:
            train(TrainConfig(iterations=1), run, progress=False)
        assert str(err.value) == busy and time.perf_counter() - t0 < 5
        # `lrcam train --resume` of the run (its config.toml written) and a new `lrcam train`
        # in another process: one line, exit code 2, no traceback.
        (run / "config.toml").write_text(config_toml(TrainConfig(iterations=1)))
        assert main(["train", "--resume", "--out", str(run), "--quiet"]) == 2
        assert capsys.readouterr().err == f"lrcam: error: {busy}\n"
        (run / "config.toml").unlink()
        cli = subprocess.run([sys.executable, "-m", "lrcam", "train", "--out", str(run),
                              "--quiet"], capture_output=True, text=True, timeout=60)
        assert (cli.returncode, cli.stdout, cli.stderr) == (2, "", f"lrcam: error: {busy}\n")
        assert sorted(p.name for p in run.iterdir()) == [".lock"]
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    # The system let go of the lock of the killed holder; its .lock file is taken over.
    assert (run / ".lock").exists()
    with io.folder_lock(run) as lock:
        assert lock.read_text() == f"{os.getpid()}\n"
    assert list(run.iterdir()) == []


def test_the_lock_is_let_go_on_any_exit_and_refuses_a_second_taker_in_this_process(tmp_path):
    with io.folder_lock(tmp_path / "a" / "b") as lock:
        assert lock == tmp_path / "a" / "b" / ".lock"
        with pytest.raises(io.FolderInUse, match=f"pid {os.getpid()}\\)$"):
            with io.folder_lock(tmp_path / "a" / "b"):
                pass  # pragma: no cover
        assert lock.exists()  # the refused taker did not remove the holder's file
    for error in (KeyboardInterrupt(), RuntimeError("crash")):
        with pytest.raises(type(error)):
            with io.folder_lock(tmp_path):
                raise error
        assert not (tmp_path / ".lock").exists()
    with io.folder_lock(tmp_path):  # the message is in the words of the one refused
        with pytest.raises(io.FolderInUse, match="^cache folder .* by another lrcam hj compute"):
            with io.folder_lock(tmp_path, "cache folder", "lrcam hj compute"):
                pass  # pragma: no cover


def _temporary_names(target: Path, text: str) -> list[str]:
    """Write ``text`` to ``target`` atomically; the temporary files' names."""
    seen: list[str] = []

    def write(tmp: str) -> None:
        seen.append(Path(tmp).name)
        Path(tmp).write_text(text)

    io.atomic_write(target, write)
    return seen


@pytest.mark.parametrize("size", [250, 255])
def test_a_file_name_up_to_the_filesystems_limit_is_written(tmp_path, size):
    assert os.pathconf(tmp_path, "PC_NAME_MAX") >= size
    target = tmp_path / ("a" * (size - 5) + ".json")
    (tmp,) = _temporary_names(target, "{}")
    assert len(os.fsencode(tmp)) <= 255 and tmp.startswith(".") and tmp.endswith(".json")
    io.atomic_write_text(target, "new")
    assert target.read_text() == "new" and [p.name for p in tmp_path.iterdir()] == [target.name]
    assert io.name_max(tmp_path) == io.name_max(tmp_path / "not" / "made") == 255


def test_a_file_name_beyond_the_limit_is_refused_before_the_work(tmp_path, capsys):
    target = tmp_path / ("a" * 251 + ".json")
    with pytest.raises(OSError) as err:
        _temporary_names(target, "{}")
    assert (err.value.errno, err.value.filename) == (errno.ENAMETOOLONG, str(target))
    assert list(tmp_path.iterdir()) == []
    assert main(["evaluate", "--policy", "none", "--json", str(target), "--quiet"]) == 2
    out, err = capsys.readouterr()
    assert out == "" and len(err.splitlines()) == 1 and err.startswith(
        f"lrcam: error: --json {str(target)[:40]!r}"[:-1])
    assert err.endswith(": its file name is 256 bytes, more than the 255 its folder allows\n")


def test_evaluate_writes_a_json_of_250_bytes_of_name(tmp_path, capsys):
    target = tmp_path / ("r" * 245 + ".json")
    assert main(["evaluate", "--policy", "none", "--scenario", "crossing", "--trials", "2",
                 "--repeats", "1", "--quiet", "--json", str(target)]) == 0
    assert json.loads(target.read_text())["policy"] == "none"
    assert [p.name for p in tmp_path.iterdir()] == [target.name]


def test_a_symbolic_link_is_written_through_and_stays_a_link(tmp_path):
    (tmp_path / "real").mkdir()
    (tmp_path / "links").mkdir()
    real = tmp_path / "real" / "r.json"
    real.write_text("old")
    link = tmp_path / "links" / "link.json"
    link.symlink_to(Path("..") / "real" / "r.json")  # relative, into another folder
    chain = tmp_path / "chain.json"
    chain.symlink_to(link)
    io.atomic_write_text(link, "new")
    assert link.is_symlink() and os.readlink(link) == str(Path("..") / "real" / "r.json")
    assert real.read_text() == "new" and not real.is_symlink()
    io.atomic_write_text(chain, "newer")
    assert chain.is_symlink() and link.is_symlink() and real.read_text() == "newer"
    dangling = tmp_path / "dangling.json"
    dangling.symlink_to(tmp_path / "real" / "new.json")
    io.atomic_write_json(dangling, [1])
    assert dangling.is_symlink() and json.loads((tmp_path / "real" / "new.json").read_text()) == [1]
    # No temporary file left anywhere.
    assert sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*")) == [
        "chain.json", "dangling.json", "links", "links/link.json", "real", "real/new.json",
        "real/r.json"]


def test_a_target_that_is_no_regular_file_is_refused_before_the_work(tmp_path):
    fifo = tmp_path / "f.json"
    os.mkfifo(fifo)
    loop = tmp_path / "loop.json"
    loop.symlink_to(loop)
    called: list[str] = []
    with pytest.raises(OSError, match="not a regular file") as err:
        io.atomic_write(fifo, called.append)
    assert err.value.filename == str(fifo)
    with pytest.raises(OSError) as err:
        io.atomic_write(loop, called.append)
    assert (err.value.errno, err.value.filename) == (errno.ELOOP, str(loop))
    assert called == [] and stat.S_ISFIFO(fifo.lstat().st_mode) and loop.is_symlink()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.json", "loop.json"]


@pytest.mark.parametrize(
    "argv", [["evaluate", "--json", "{fifo}.json"], ["evaluate", "--json", "/dev/null"],
             ["simulate", "--plot", "{fifo}.png"], ["evaluate", "--json", "{link}"]])
def test_a_device_or_fifo_output_is_one_line_with_exit_code_2(tmp_path, capsys, argv):
    """Before any work: no table printed, nothing written, the FIFO left a FIFO."""
    for suffix in (".json", ".png"):
        os.mkfifo(tmp_path / f"fifo{suffix}")
    (tmp_path / "link.json").symlink_to(tmp_path / "fifo.json")
    argv = [a.replace("{fifo}", str(tmp_path / "fifo")).replace("{link}",
                                                                 str(tmp_path / "link.json"))
            for a in argv]
    assert main([*argv, "--quiet"] if argv[0] == "evaluate" else argv) == 2
    out, err = capsys.readouterr()
    assert (out, err) == ("", f"lrcam: error: {argv[1]} {argv[2]!r} is not a regular file\n")
    assert all(stat.S_ISFIFO((tmp_path / f"fifo{s}").stat().st_mode) for s in (".json", ".png"))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fifo.json", "fifo.png", "link.json"]
    assert stat.S_ISCHR(os.stat("/dev/null").st_mode)


# ----------------------------------------------------------------------------------------------
# issue 39, 15: the weak spots counted as held


def test_a_write_error_that_names_no_file_names_the_target(tmp_path):
    """A full disk fails the write itself with "No space left on device" and no file name."""
    from lrcam.io import atomic_write

    def full(tmp):
        raise OSError(errno.ENOSPC, "No space left on device")

    target = tmp_path / "result.json"
    with pytest.raises(OSError, match="No space left on device") as err:
        atomic_write(target, full)
    assert err.value.filename == str(target) and list(tmp_path.iterdir()) == []


def test_a_fifo_as_the_scene_file_is_refused_at_once(tmp_path, capsys):
    """It blocked the read until Ctrl-C (a SIGALRM turns a hang into a failure)."""
    fifo = tmp_path / "scene.toml"
    os.mkfifo(fifo)
    signal.signal(signal.SIGALRM, lambda *_: pytest.fail("reading the FIFO hung"))
    signal.alarm(30)
    try:
        assert main(["simulate", "--scenario", "custom", "--scenario-file", str(fifo)]) == 2
    finally:
        signal.alarm(0)
    err = capsys.readouterr().err.strip()
    assert "is not a regular file" in err and len(err.splitlines()) == 1


def test_an_odometry_timeout_that_switches_the_stale_stop_off_is_refused():
    from lrcam.ros import settings as S

    with pytest.raises(ValueError, match=r"--odom-timeout: must be a number in \(0, 2\], "
                                         r"got 1000000000"):
        S.resolve(S.TEAM, {"odom_timeout": "1e9"})
    assert S.resolve(S.TEAM, {"odom_timeout": "2"})["odom_timeout"] == 2.0


def test_two_processes_solving_one_table_solve_it_once(tmp_path):
    """The second waits for the first and reads its table (both solved it all before)."""
    code = (
        "import lrcam.reachability.store as s\n"
        "from lrcam.config import PROFILES\n"
        "real = s.compute_table\n"
        "def counted(*a, **k):\n"
        "    print('SOLVED', flush=True)\n"
        "    return real(*a, **k)\n"
        "s.compute_table = counted\n"
        "t = s.load_table(PROFILES['burger'], 0.3, grid=21, progress=False)\n"
        "print('eps', t.meta.eps)\n")
    env = {**os.environ, "LRCAM_CACHE_DIR": str(tmp_path / "cache")}
    runs = [subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True,
                             env=env) for _ in range(2)]
    outs = [r.communicate(timeout=300)[0] for r in runs]
    assert all(r.returncode == 0 for r in runs), outs
    assert sum(o.count("SOLVED") for o in outs) == 1, outs
    assert len({o.splitlines()[-1] for o in outs}) == 1  # the same table
