"""Files replaced whole or not at all: a writer that fails leaves the old file and no litter."""

import os
import stat

import pytest

from wlm.learning.atomic_files import atomic_path, atomic_write_text


def test_a_failed_write_keeps_the_old_file_and_leaves_no_temp(tmp_path):
    target = tmp_path / "sub" / "f.txt"
    atomic_write_text(target, "old")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("killed mid-write")
    assert target.read_text() == "old"
    assert sorted(p.name for p in target.parent.iterdir()) == ["f.txt"]
    with atomic_path(target) as tmp:
        assert tmp.parent == target.parent and tmp != target
        tmp.write_text("new")
    assert target.read_text() == "new"
    assert sorted(p.name for p in target.parent.iterdir()) == ["f.txt"]


def test_a_write_clears_what_a_killed_writer_left_and_spares_a_running_one(tmp_path):
    import os
    import signal
    import subprocess
    import sys

    target = tmp_path / "f.txt"
    code = ("import sys, time; from wlm.learning.atomic_files import atomic_path\n"
            "with atomic_path(sys.argv[1]) as tmp:\n"
            "    tmp.write_text('half'); print(tmp, flush=True); time.sleep(60)\n")
    writers = [subprocess.Popen([sys.executable, "-c", code, str(target)], stdout=subprocess.PIPE,
                                text=True) for _ in range(2)]
    temps = [w.stdout.readline().strip() for w in writers]
    killed, running = writers
    killed.send_signal(signal.SIGKILL)  # dies mid-write: its temporary file stays behind
    killed.wait()
    try:
        assert all(os.path.exists(t) for t in temps)
        atomic_write_text(target, "whole")
        assert target.read_text() == "whole"
        assert not os.path.exists(temps[0])  # the killed writer's litter is gone
        assert os.path.exists(temps[1])  # the running writer's file is its own
    finally:
        running.kill()
        running.wait()
        killed.stdout.close()
        running.stdout.close()


def test_a_folder_appears_whole_or_not_at_all(tmp_path):
    import os

    from wlm.learning.atomic_files import atomic_dir

    target = tmp_path / "ns" / "dataset-v0"
    with pytest.raises(RuntimeError):
        with atomic_dir(target) as tmp:
            (tmp / "data").mkdir()
            (tmp / "data" / "half.h5").write_text("x")
            raise RuntimeError("killed mid-write")
    assert not target.exists() and list(target.parent.iterdir()) == []
    # what a killed writer (a pid no longer running) left goes with the next write
    orphan = target.parent / f".{target.name}.999999999.dead.tmp"
    (orphan / "data").mkdir(parents=True)
    with atomic_dir(target) as tmp:
        (tmp / "data").mkdir()
        (tmp / "data" / "main.h5").write_text("done")
    assert (target / "data" / "main.h5").read_text() == "done"
    assert sorted(p.name for p in target.parent.iterdir()) == ["dataset-v0"]
    assert oct(target.stat().st_mode & 0o777) == oct(0o777 & ~_umask())  # not mkdtemp's 0700
    with pytest.raises(OSError):  # a finished folder is never replaced
        with atomic_dir(target) as tmp:
            (tmp / "other").write_text("y")
    assert sorted(os.listdir(target)) == ["data"]


def _umask() -> int:
    import os

    mask = os.umask(0)
    os.umask(mask)
    return mask


def test_files_written_atomically_honour_the_umask(tmp_path):
    old = os.umask(0o022)
    try:
        atomic_write_text(tmp_path / "a.txt", "x")
        with atomic_path(tmp_path / "b.h5") as tmp:
            tmp.write_bytes(b"y")
        os.umask(0o077)
        atomic_write_text(tmp_path / "c.txt", "z")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "a.txt").stat().st_mode) == 0o644
    assert stat.S_IMODE((tmp_path / "b.h5").stat().st_mode) == 0o644
    assert stat.S_IMODE((tmp_path / "c.txt").stat().st_mode) == 0o600
