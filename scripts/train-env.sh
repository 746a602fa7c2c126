#!/usr/bin/env bash
# Creates (idempotently) the training environment .venv-train at the repo root
# (requirements-train.txt: torch, numpy, safetensors, tqdm, matplotlib, pytest) with
# scripts/facerig_train importable. Reinstalls only when the requirements changed.
# PYTHON picks the interpreter (default python3). The PyPI torch wheel is ~5 GB with its
# CUDA libraries (5.8 GB installed, 3.4 min to install on a fresh 2-core machine); it runs
# on CPU as well as on a GPU.
#
# The packages are installed once per user, under
# ${FACERIG_TRAIN_VENV:-~/.cache/facerig-usd/venv-train}; .venv-train is a small
# environment of this checkout (no pip) whose .pth files add those packages and this
# checkout's scripts/. CI clones the repository afresh for every run (scripts/test.sh runs
# scripts/tests), and a new checkout on the same machine then takes seconds, not a torch
# install. A .venv-train that is a full environment of its own (made by an earlier version
# of this script) is kept and updated as it is.
set -euo pipefail
cd "$(dirname "$0")/.."
# shellcheck source=scripts/venv-lib.sh
source scripts/venv-lib.sh

shared_env .venv-train requirements-train.txt \
  "${FACERIG_TRAIN_VENV:-${XDG_CACHE_HOME:-$HOME/.cache}/facerig-usd/venv-train}" scripts
.venv-train/bin/python -c 'import torch, safetensors, pytest, facerig_train' ||
  { echo "train-env: .venv-train does not import torch/facerig_train" >&2; exit 1; }
