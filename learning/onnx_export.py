"""ONNX export of the deterministic actor, with what a deployment needs to use it in its metadata.

The graph maps raw observations `obs` [B, OBS_DIM] (float32, sim.layout order and SI units) to the
normalised action `action` [B, 12]; the observation normaliser is folded in (the module is a
`learning.checkpoint.DeployedPolicy` or its TorchScript). The model's `metadata_props` hold, as
strings (JSON where structured):

- `spec_hash`: the robot spec's hash the policy was trained for;
- `obs_dim`, `action_dim`;
- `observation_layout`: one entry per field of `sim.layout.OBS_FIELDS` (name, start, stop, unit,
  doc), slices over the input's last axis;
- `action_names`: the 12 action entries in order (6 wheel-leg torques, then 6 arm targets);
- `action_scaling`: `learning.action_scaling.ActionScaling` as a dict, and its expansion
  `action_offset`, `action_scale` (12 numbers each) and `action_offset_obs_index` (12 integers):
  physical[j] = offset[j] + scale[j] * action[j] + (obs[index[j]] if index[j] >= 0), torques
  [Nm] and arm joint targets [rad] (by default relative to the observed arm angles);
  `action_units` says the output is "normalised".

The onnx and onnxruntime packages are the optional extra `onnx` (`pip install -c constraints.txt
'.[onnx]'`); nothing else in the toolkit imports them.
"""

from __future__ import annotations

import json
import os
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from wlm.robot_description import DEFAULT_SPEC
from wlm.sim.layout import ACTION_DIM, ACTION_NAMES, OBS_DIM, OBS_FIELDS, OBS_SLICES

from .action_scaling import ActionScaling
from .atomic_files import atomic_path
from .config import to_dict

OPSET = 17  # old enough for every onnxruntime of the last years, new enough for the MLP ops
INPUT_NAME, OUTPUT_NAME = "obs", "action"


class OnnxUnavailableError(RuntimeError):
    """The optional onnx package is not installed."""


def _onnx():
    try:
        import onnx
    except ImportError as exc:
        raise OnnxUnavailableError("ONNX export needs the onnx package: "
                                   "pip install -c constraints.txt '.[onnx]'") from exc
    return onnx


def observation_layout() -> list[dict[str, Any]]:
    """sim.layout's observation fields as plain dicts with their [start, stop) slice."""
    return [{"name": f.name, "start": OBS_SLICES[f.name].start, "stop": OBS_SLICES[f.name].stop,
             "unit": f.unit, "doc": f.doc} for f in OBS_FIELDS]


def policy_metadata(scaling: ActionScaling, spec_hash: str | None = None) -> dict[str, str]:
    """The metadata_props of an exported policy (every value a string)."""
    return {
        "spec_hash": spec_hash if spec_hash is not None else DEFAULT_SPEC.hash(),
        "obs_dim": str(OBS_DIM), "action_dim": str(ACTION_DIM),
        "observation_layout": json.dumps(observation_layout()),
        "action_names": json.dumps(list(ACTION_NAMES)),
        "action_scaling": json.dumps(to_dict(scaling)),
        "action_offset": json.dumps(scaling.offset(np.zeros(OBS_DIM)).tolist()),
        "action_scale": json.dumps(scaling.scale().tolist()),
        "action_offset_obs_index": json.dumps(scaling.offset_obs_index()),
        "action_units": "normalised",
    }


def export_onnx(policy: nn.Module, path: str | os.PathLike, scaling: ActionScaling, *,
                spec_hash: str | None = None, opset: int = OPSET) -> Path:
    """Write `policy` (raw obs [B, OBS_DIM] -> normalised action [B, 12]) to `path` as ONNX.

    The batch axis is dynamic. The file is written beside `path` and renamed over it, so a
    failed export leaves no torn file.
    """
    onnx = _onnx()
    path = Path(path)
    policy = policy.cpu().eval()
    example = torch.zeros(1, OBS_DIM)
    with atomic_path(path) as tmp:
        with warnings.catch_warnings():  # the TorchScript-based exporter warns it is legacy
            warnings.simplefilter("ignore")
            torch.onnx.export(policy, (example,), str(tmp), dynamo=False, opset_version=opset,
                              input_names=[INPUT_NAME], output_names=[OUTPUT_NAME],
                              dynamic_axes={INPUT_NAME: {0: "batch"}, OUTPUT_NAME: {0: "batch"}})
        model = onnx.load(str(tmp))
        for key, value in policy_metadata(scaling, spec_hash).items():
            entry = model.metadata_props.add()
            entry.key, entry.value = key, value
        onnx.checker.check_model(model)
        onnx.save(model, str(tmp))
    return path


def read_metadata(path: str | os.PathLike) -> dict[str, Any]:
    """The metadata of an exported policy, JSON values decoded and dims as ints."""
    onnx = _onnx()
    props = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
    out: dict[str, Any] = dict(props)
    for key in ("observation_layout", "action_names", "action_scaling", "action_offset",
                "action_scale", "action_offset_obs_index"):
        if key in props:
            out[key] = json.loads(props[key])
    for key in ("obs_dim", "action_dim"):
        if key in props:
            out[key] = int(props[key])
    return out
