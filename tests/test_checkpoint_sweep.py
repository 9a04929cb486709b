"""experiments.checkpoint_sweep: which checkpoints it scores, and its plots read back."""

import pytest

from experiments.checkpoint_sweep import FIGURES, checkpoints, plot


def test_every_kth_checkpoint_and_the_last(tmp_path):
    (tmp_path / "checkpoints").mkdir()
    for it in (50, 100, 150, 200, 230):
        (tmp_path / "checkpoints" / f"it_{it:06d}.pt").write_bytes(b"")
    (tmp_path / "checkpoints" / "it_000100.pt.corrupt").write_bytes(b"")
    assert [i for i, _ in checkpoints(tmp_path, 100)] == [100, 200, 230]
    assert [i for i, _ in checkpoints(tmp_path, 100, start=50)] == [50, 150, 230]
    with pytest.raises(FileNotFoundError, match="no checkpoints"):
        checkpoints(tmp_path / "elsewhere", 100)


def test_plots_one_figure_per_measure(tmp_path):
    rows = [{"iteration": i, "minutes": 2.0 * i, **{k: 1.0 / i for k in FIGURES}} for i in (1, 2, 3)]
    paths = plot({"a": rows, "b": rows[:2]}, tmp_path)
    assert len(paths) == len(FIGURES)
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in paths)
