#!/usr/bin/env bash
# Creates (idempotently) the training environment .venv-train at the repo root
# (requirements-train.txt: torch, numpy, safetensors, tqdm, matplotlib, pytest) and installs
# scripts/facerig_train into it (editable). Reinstalls only when the requirements changed.
# PYTHON picks the interpreter (default python3). The PyPI torch wheel is ~5 GB with its
# CUDA libraries (5.8 GB installed, 3.4 min to install on a fresh 2-core machine); it runs
# on CPU as well as on a GPU.
#
# Unless .venv-train is already a folder of this checkout, the environment is kept once
# per user, under ${FACERIG_TRAIN_VENV:-~/.cache/facerig-usd/venv-train}, and
# .venv-train links to it: CI clones the repository afresh for every run (scripts/test.sh
# runs scripts/tests in it), and a second checkout on the same machine then only
# re-points the editable facerig_train at itself (seconds) instead of installing torch.
set -euo pipefail
cd "$(dirname "$0")/.."
# shellcheck source=scripts/venv-lib.sh
source scripts/venv-lib.sh

if [[ -d .venv-train && ! -L .venv-train ]]; then
  make_env .venv-train requirements-train.txt .requirements.sha256 scripts
else
  shared="${FACERIG_TRAIN_VENV:-${XDG_CACHE_HOME:-$HOME/.cache}/facerig-usd/venv-train}"
  mkdir -p "$(dirname "$shared")"
  make_env "$shared" requirements-train.txt .requirements.sha256 scripts
  ln -sfn "$shared" .venv-train
fi
