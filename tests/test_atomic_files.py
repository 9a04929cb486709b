"""Files replaced whole or not at all: a writer that fails leaves the old file and no litter."""

import pytest

from learning.atomic_files import atomic_path, atomic_write_text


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
    code = ("import sys, time; from learning.atomic_files import atomic_path\n"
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
