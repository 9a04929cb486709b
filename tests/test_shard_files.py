"""Shard files hold plain data only (no pickle: a folder from elsewhere cannot run code when it
is read), round-trip the results they carry, and a resume folder of another run or with a
truncated shard is refused with one clear line before any work."""

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from wlm.experiments.cli import app
from wlm.experiments.shards import Backend, ShardStore, ShardStoreError, run_shards
from wlm.sim.metrics import Scores

runner = CliRunner()


def _scores() -> Scores:
    rng = np.random.default_rng(0)
    return Scores(valid=np.ones((3, 2), bool), fallen=np.zeros((3, 2), bool),
                  vx_err=rng.normal(size=(3, 2)), wz_err=rng.normal(size=(3, 2)),
                  pos_err=rng.random((3, 2)), rot_err=rng.random((3, 2)),
                  limit_exceed=np.zeros((3, 2, 6)), converge_time=np.array([0.2, np.nan]),
                  control_ms=np.full(3, 1.5), episodes={"vx_rmse": np.array([0.1, np.nan])},
                  controller_stats={"qp_failed": np.int64(2), "trips": {"tilt": 1}},
                  extra={})


def test_results_round_trip_with_their_types(tmp_path):
    result = ([{"row": 1, "t": float("nan"), (1, "k"): None}], _scores(), Path("a/b"),
              np.float32(0.5), "text", True)
    store = ShardStore(tmp_path / "p", {"job": 1})
    store.write(0, result)
    back = ShardStore(tmp_path / "p", {"job": 1}).read(0)
    assert back[0][0]["row"] == 1 and np.isnan(back[0][0]["t"]) and back[0][0][(1, "k")] is None
    assert isinstance(back[1], Scores)
    np.testing.assert_array_equal(back[1].vx_err, result[1].vx_err)
    assert back[1].controller_stats == {"qp_failed": 2, "trips": {"tilt": 1}}
    assert type(back[1].controller_stats["qp_failed"]) is np.int64
    assert back[2:] == result[2:] and type(back[3]) is np.float32


class _Payload:
    """Unpickling this writes a file: what a hostile shard would do."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (Path.write_text, (Path(self.marker), "ran"))


def test_a_shard_with_pickled_objects_is_refused_and_runs_nothing(tmp_path):
    store = ShardStore(tmp_path / "p", {"job": 1})
    marker = tmp_path / "pwned"
    hostile = np.empty(1, dtype=object)
    hostile[0] = _Payload(str(marker))
    np.savez(store.path(0), __tree__=np.frombuffer(b'{"__array__": "a0"}', np.uint8), a0=hostile)
    with pytest.raises(ShardStoreError, match="corrupt"):
        store.read(0)
    assert not marker.exists()
    (tmp_path / "p" / "00001.pkl").write_bytes(b"\x80\x04N.")  # an older version's shard
    with pytest.raises(ShardStoreError, match="pickled"):
        ShardStore(tmp_path / "p", {"job": 1})


def test_a_truncated_shard_stops_the_run_before_any_work(tmp_path):
    store = ShardStore(tmp_path / "p", {"job": 1})
    store.write(0, 0)
    data = store.path(0).read_bytes()
    store.path(0).write_bytes(data[: len(data) // 2])
    ran = []

    def fn(x):
        ran.append(x)
        return x * x

    with pytest.raises(ShardStoreError, match="00000.npz is truncated or corrupt"):
        run_shards(fn, [(0, (0,)), (1, (1,))], store, Backend(workers=1), progress=False)
    assert ran == []
    store.path(0).unlink()
    assert run_shards(fn, [(0, (3,)), (1, (4,))], store, Backend(workers=1),
                      progress=False) == [9, 16]


def _eval(out: Path, seed: int):
    return runner.invoke(app, ["eval", "-n", "3", "--steps", "3", "--episodes-per-shard", "1",
                               "--workers", "1", "--seed", str(seed), "-o", str(out), "--json"])


def _only_line(r) -> str:
    assert r.exit_code == 2, r.output
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), r.output
    return lines[0]


def test_eval_refuses_a_resume_folder_of_another_seed_or_with_a_truncated_shard(tmp_path):
    from wlm.experiments.evaluate import ShardingConfig, evaluate

    out = tmp_path / "e.csv"
    parts = tmp_path / "e.csv.parts"
    # a run interrupted after its first shards: what a rerun with another seed finds
    evaluate("wbc", 3, 3, 1, progress=False,
             sharding=ShardingConfig(1, Backend(workers=1)), parts=parts)
    assert len(list(parts.glob("*.npz"))) == 3
    line = _only_line(_eval(out, seed=0))
    assert "another job" in line and "protocol" in line and str(parts) in line
    assert not out.exists()
    shard = sorted(parts.glob("*.npz"))[1]
    shard.write_bytes(shard.read_bytes()[:100])
    line = _only_line(_eval(out, seed=1))
    assert "truncated or corrupt" in line and shard.name in line
    shard.unlink()  # as the message says: the rest resumes
    r = _eval(out, seed=1)
    assert r.exit_code == 0, r.output
    assert out.is_file() and not parts.exists()


def test_generate_refuses_a_truncated_shard_before_any_rollout(tmp_path, monkeypatch):
    import wlm.experiments.generate as gen
    from wlm.experiments.generate import GenerateConfig, _attrs, rollout_shard
    from wlm.learning.dataset import write_shard

    out = tmp_path / "expert.h5"
    cfg = GenerateConfig(episodes=4, steps=2, envs_per_shard=2, seed=1)
    write_shard(out, 0, 0, rollout_shard(cfg, 0), _attrs(cfg))  # a run killed after shard 0
    shard = next((tmp_path / "expert.h5.parts").glob("shard_*.h5"))
    shard.write_bytes(shard.read_bytes()[:3000])
    ran = []
    monkeypatch.setattr(gen, "rollout_shard", lambda *a: ran.append(a) or rollout_shard(*a))
    line = _only_line(runner.invoke(app, ["generate", "-n", "4", "--steps", "2", "--seed", "1",
                                          "--envs-per-shard", "2", "--workers", "1",
                                          "-o", str(out)]))
    assert shard.name in line and "delete it" in line and ran == []
