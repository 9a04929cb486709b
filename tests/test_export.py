"""`wlm export`: the ONNX file gives the torch actor's actions (onnxruntime, 1e-5) and carries the
action scaling, observation layout and spec hash; TorchScript round-trips; bad input fails clearly."""

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from wlm.experiments.cli import app
from wlm.learning.checkpoint import DeployedPolicy, save_checkpoint
from wlm.learning.config import to_dict
from wlm.learning.action_scaling import ActionScaling
from wlm.learning.networks import ActorCritic, NetworkConfig
from wlm.learning.policy import PolicyController
from wlm.robot_description import DEFAULT_SPEC
from wlm.sim.layout import ACTION_NAMES, OBS_DIM, OBS_FIELDS

onnx = pytest.importorskip("onnx", reason="the optional extra 'onnx' is not installed")
ort = pytest.importorskip("onnxruntime", reason="the optional extra 'onnx' is not installed")

from wlm.learning.onnx_export import read_metadata  # noqa: E402
from support import Holder  # noqa: E402

NET = NetworkConfig(actor_hidden=(32, 16), critic_hidden=(8,), init_std=0.1)
runner = CliRunner()




@pytest.fixture()
def trained(tmp_path):
    torch.manual_seed(0)
    model = ActorCritic(OBS_DIM, 12, 3, NET)
    with torch.no_grad():  # non-trivial normaliser statistics, so folding them in is tested
        model.normalizer.update(torch.randn(256, OBS_DIM) * 3 + 2)
    scaling = ActionScaling(torque_scale=7.5, arm_scale=0.5)
    ck = save_checkpoint(tmp_path / "p.pt", Holder(model),
                         configs={"network": to_dict(NET), "action": to_dict(scaling)})
    return model, scaling, ck


def test_onnx_matches_the_torch_actor_and_carries_its_metadata(trained, tmp_path):
    model, scaling, ck = trained
    out = tmp_path / "deploy" / "policy.onnx"
    r = runner.invoke(app, ["export", "--format", "onnx", "--checkpoint", str(ck), "-o", str(out)])
    assert r.exit_code == 0, r.output
    session = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    obs = np.random.default_rng(1).normal(2.0, 4.0, size=(37, OBS_DIM)).astype(np.float32)
    got = session.run(["action"], {"obs": obs})[0]
    with torch.no_grad():
        want = DeployedPolicy(model).eval()(torch.from_numpy(obs)).numpy()
        assert np.allclose(want, model.act_inference(torch.from_numpy(obs)).numpy(), atol=1e-6)
    assert got.shape == (37, 12)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-5)

    meta = read_metadata(out)
    assert meta["spec_hash"] == DEFAULT_SPEC.hash()
    assert meta["obs_dim"] == OBS_DIM and meta["action_dim"] == 12
    assert meta["action_scaling"] == to_dict(scaling)
    np.testing.assert_allclose(meta["action_scale"], scaling.scale())
    index = np.asarray(meta["action_offset_obs_index"])
    assert (index[:6] == -1).all() and (index[6:] >= 0).all()  # arm targets from the arm angles
    assert meta["action_names"] == list(ACTION_NAMES) and meta["action_units"] == "normalised"
    layout = meta["observation_layout"]
    assert [f["name"] for f in layout] == [f.name for f in OBS_FIELDS]
    assert layout[0]["start"] == 0 and layout[-1]["stop"] == OBS_DIM
    assert all(a["stop"] == b["start"] for a, b in zip(layout, layout[1:]))
    # the metadata alone turns the graph's output into the controller's physical action
    from_obs = np.where(index >= 0, obs[:2][:, np.maximum(index, 0)], 0.0)
    physical = (np.asarray(meta["action_offset"]) + np.asarray(meta["action_scale"]) * got[:2]
                + from_obs)
    ctrl = PolicyController.load(ck)
    unclipped = scaling.to_physical(want[:2].astype(np.float64), obs[:2].astype(np.float64))
    np.testing.assert_allclose(physical, unclipped, atol=1e-4)
    assert ctrl.scaling == scaling


def test_torchscript_export_round_trips_through_the_policy_loader(trained, tmp_path):
    model, scaling, ck = trained
    out = tmp_path / "policy.ts"
    r = runner.invoke(app, ["export", "-f", "torchscript", "--checkpoint", str(ck), "-o", str(out)])
    assert r.exit_code == 0, r.output
    a, b = PolicyController.load(ck), PolicyController.load(out)
    obs = np.random.default_rng(2).normal(size=(5, OBS_DIM)).astype(np.float32)
    np.testing.assert_allclose(a.act(obs), b.act(obs), atol=1e-6)
    assert b.scaling == scaling
    # and ONNX from that TorchScript file gives the same actions as from the checkpoint
    onnx_out = tmp_path / "from_ts.onnx"
    r = runner.invoke(app, ["export", "-f", "onnx", "--checkpoint", str(out), "-o", str(onnx_out)])
    assert r.exit_code == 0, r.output
    got = ort.InferenceSession(str(onnx_out), providers=["CPUExecutionProvider"]).run(
        None, {"obs": obs})[0]
    with torch.no_grad():
        np.testing.assert_allclose(got, model.act_inference(torch.from_numpy(obs)).numpy(),
                                   atol=1e-5)


def test_bad_export_input_fails_with_one_line(trained, tmp_path):
    _, _, ck = trained
    r = runner.invoke(app, ["export", "-f", "onnx", "--checkpoint", str(tmp_path / "no.pt"),
                            "-o", str(tmp_path / "x.onnx")])
    assert r.exit_code == 2 and "no policy file" in r.output
    broken = tmp_path / "broken.pt"
    broken.write_bytes(ck.read_bytes()[:200])
    r = runner.invoke(app, ["export", "-f", "onnx", "--checkpoint", str(broken),
                            "-o", str(tmp_path / "x.onnx")])
    assert r.exit_code == 2 and "not a readable checkpoint" in r.output
    assert len(r.output.strip().splitlines()) == 1
    r = runner.invoke(app, ["export", "-f", "onnx", "--checkpoint", str(ck), "-o", str(tmp_path)])
    assert r.exit_code == 2 and "folder" in r.output
    r = runner.invoke(app, ["export", "-f", "tflite", "--checkpoint", str(ck), "-o", "x"])
    assert r.exit_code == 2
    assert not (tmp_path / "x.onnx").exists()
