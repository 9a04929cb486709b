"""PolicyController: checkpoint and TorchScript give the same physical actions, the protocol runs
through it, NaN and out-of-range outputs are made safe and counted, mismatches are refused."""


import numpy as np
import pytest
import torch

from wlm.learning.checkpoint import CheckpointMismatchError, export_policy, save_checkpoint
from wlm.learning.config import to_dict
from wlm.learning.action_scaling import ActionScaling
from wlm.learning.networks import ActorCritic, NetworkConfig
from wlm.learning.policy import PolicyController, default_checkpoint, is_torchscript
from wlm.robot_description import DEFAULT_SPEC
from wlm.sim.layout import OBS_DIM, OBS_SLICES
from support import Holder

NET = NetworkConfig(actor_hidden=(32, 16), critic_hidden=(8,), init_std=0.1)




@pytest.fixture()
def files(tmp_path):
    torch.manual_seed(0)
    model = ActorCritic(OBS_DIM, 12, 3, NET)
    with torch.no_grad():
        model.normalizer.update(torch.randn(64, OBS_DIM) * 2 + 1)
    scaling = ActionScaling(torque_scale=5.0)
    ck = save_checkpoint(tmp_path / "p.pt", Holder(model),
                         configs={"network": to_dict(NET), "action": to_dict(scaling)})
    ts = export_policy(model, tmp_path / "p.ts", meta_extra={"action_scaling": to_dict(scaling)})
    return model, scaling, ck, ts


def test_checkpoint_and_torchscript_agree_in_physical_units(files):
    model, scaling, ck, ts = files
    assert not is_torchscript(ck) and is_torchscript(ts)
    a, b = PolicyController.load(ck), PolicyController.load(ts)
    obs = np.random.default_rng(1).normal(size=(6, OBS_DIM)).astype(np.float32)
    obs[:, OBS_SLICES["arm_q"]] = [DEFAULT_SPEC.nominal[n] for n in DEFAULT_SPEC.arm_joints]
    with torch.no_grad():
        ref = scaling.to_physical(model.act_inference(torch.from_numpy(obs)).double().numpy(),
                                  obs.astype(np.float64))
    np.testing.assert_allclose(a.act(obs), ref, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(b.act(obs), ref, rtol=1e-5, atol=1e-6)
    assert a.scaling == b.scaling == scaling


def test_nan_and_large_outputs_are_made_safe(files):
    model, _, ck, _ = files
    ctrl = PolicyController.load(ck)
    obs = np.zeros((3, OBS_DIM), np.float32)
    obs[:, 20:26] = 0.1
    obs[1, 4] = np.nan  # a broken observation row
    out = ctrl.act(obs)
    assert np.isfinite(out).all()
    np.testing.assert_array_equal(out[1, :6], 0.0)  # zero torque
    np.testing.assert_allclose(out[1, 6:], 0.1)  # arm held where it is
    ctrl.policy = lambda x: torch.full((len(x), 12), 1e3)  # a wild network
    out = ctrl.act(np.zeros((2, OBS_DIM), np.float32))
    assert np.abs(out[:, :6]).max() <= 35.0 + 1e-9
    s = ctrl.stats()
    assert s["nonfinite_actions"] == 1 and s["torque_clipped"] == 2 and s["steps"] == 5


def test_through_the_protocol(files):
    from wlm.sim import SimConfig, make_world
    from wlm.sim.protocol import ProtocolConfig, run_protocol

    _, _, _, ts = files
    cfg = ProtocolConfig(repetitions=1, steps=5)
    with make_world(SimConfig(n_envs=cfg.n_envs, n_threads=1)) as world:
        trace = run_protocol(world, PolicyController.load(ts), cfg)
    assert trace.action.shape == (5, 3, 12) and np.isfinite(trace.action).all()
    assert trace.controller_stats["steps"] == 15


def test_mismatches_are_refused(files, tmp_path):
    model, _, _, _ = files
    bad = save_checkpoint(tmp_path / "bad.pt", Holder(model), spec_hash="f" * 16)
    with pytest.raises(CheckpointMismatchError, match="spec hash f+ \\(checkpoint\\)"):
        PolicyController.load(bad)
    ts = export_policy(model, tmp_path / "bad.ts", spec_hash="f" * 16)
    with pytest.raises(CheckpointMismatchError, match="spec_hash f+ \\(policy\\)"):
        PolicyController.load(ts)
    with pytest.raises(FileNotFoundError, match="no policy file"):
        PolicyController.load(tmp_path / "missing.pt")


def test_default_checkpoint_is_shipped_and_loads():
    path = default_checkpoint()
    if not path.is_file():
        pytest.skip("no shipped policy yet")
    ctrl = PolicyController.load(path)
    out = ctrl.act(np.zeros((1, OBS_DIM), np.float32))
    assert out.shape == (1, 12) and np.isfinite(out).all()
    ts = PolicyController.load(path.with_suffix(".ts"))
    obs = np.random.default_rng(0).normal(size=(4, OBS_DIM)).astype(np.float32) * 0.1
    np.testing.assert_allclose(ctrl.act(obs), ts.act(obs), rtol=1e-5, atol=1e-5)
    assert path.stat().st_size < 5e6
