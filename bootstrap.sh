#!/usr/bin/env bash
# Set up (or refresh) the project's virtual environment in .venv with the known-good package set.
# Idempotent: a second run only checks that everything is installed.
set -euo pipefail
cd "$(dirname "$0")"
# the gripper camera (wlm task baton) renders offscreen through EGL (MUJOCO_GL=egl) with Mesa's
# software renderer: no GPU or display needed, only Debian's Mesa EGL packages
if ! ldconfig -p | grep -q libEGL_mesa; then
  if command -v apt-get >/dev/null && [ "$(id -u)" = 0 ]; then
    apt-get update -qq && apt-get install -y -qq libegl1 libegl-mesa0 libgl1-mesa-dri >/dev/null
  else
    echo "bootstrap: Mesa's EGL is missing; install libegl1 libegl-mesa0 libgl1-mesa-dri" \
         "(or libosmesa6 and set MUJOCO_GL=osmesa) for the gripper camera" >&2
  fi
fi
PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null || PY=python3
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
  .venv/bin/python -m pip install -q --upgrade pip
fi
# constraints.txt pins the working set: placo 0.10.2 needs pin 3.8.0 exactly, and torch 2.13.0 is
# the CPU build that lies on local disk (a looser spec pulls a multi-GB CUDA build).
# the optional extras are installed too, so that the tests of the ONNX export, the rsl_rl
# adapter, the Ray backend (a local two-worker Ray), the Minari writer and the docs site build
# run with the real packages
.venv/bin/python -m pip install -q -c constraints.txt -e ".[test,onnx,rsl_rl,cluster,minari,docs]"
# robomimic, to test that it reads our expert HDF5: its dataset code needs only h5py, numpy,
# torch, tqdm and termcolor (its config package six), while its declared dependencies would pull
# torchvision (and with it a CUDA torch), so it goes in without them. Its file_utils imports
# robomimic.models, which imports torchvision: the only torchvision on PyPI for this torch is a
# CUDA build that cannot load beside the CPU torch, so file_utils stays unimportable here
.venv/bin/python -m pip install -q -c constraints.txt termcolor six
.venv/bin/python -m pip install -q -c constraints.txt --no-deps robomimic
