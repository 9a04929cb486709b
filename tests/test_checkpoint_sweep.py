"""experiments.checkpoint_sweep: which checkpoints it scores, and its plots read back."""

import pytest

from wlm.experiments.checkpoint_sweep import FIGURES, checkpoints, plot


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


def test_sweep_scores_the_chosen_checkpoints_under_each_case(tmp_path):
    """A real two-iteration run; its checkpoints are scored on the protocol under two cases."""
    from wlm.learning.env import EnvConfig
    from wlm.learning.networks import NetworkConfig
    from wlm.learning.ppo import PPOConfig
    from wlm.learning.train_config import RunConfig, TrainConfig
    from wlm.learning.trainer import Trainer

    import wlm.experiments.checkpoint_sweep as cs

    cfg = TrainConfig(run=RunConfig(iterations=3, checkpoint_every=1),
                      env=EnvConfig.from_dict({"n_envs": 4, "n_threads": 1}),
                      network=NetworkConfig(actor_hidden=(16,), critic_hidden=(16,)),
                      ppo=PPOConfig(num_steps_per_env=4, num_mini_batches=1,
                                    num_learning_epochs=1))
    tr = Trainer(cfg, tmp_path / "run", progress=False, echo=lambda line: None)
    try:
        tr.run()
    finally:
        tr.close()
    rows = cs.sweep(tmp_path / "run", 1, 2, 0, start=1, cases=("nominal", "push_10Ns"))
    assert [(r["iteration"], r["case"]) for r in rows] == [
        (it, c) for it in (1, 3) for c in ("nominal", "push_10Ns")]
    assert rows[0]["env_steps"] == 16
    assert all(0 <= r["falls_pct"] <= 100 for r in rows)
