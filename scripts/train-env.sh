#!/usr/bin/env bash
# Creates (idempotently) the training environment .venv-train at the repo root
# (requirements-train.txt: torch, numpy, safetensors, tqdm, matplotlib, pytest) and installs
# scripts/facerig_train into it (editable). Reinstalls only when the requirements changed.
# PYTHON picks the interpreter (default python3). The PyPI torch wheel is ~5 GB with its
# CUDA libraries; it runs on CPU as well as on a GPU.
set -euo pipefail
cd "$(dirname "$0")/.."
# shellcheck source=scripts/venv-lib.sh
source scripts/venv-lib.sh

make_env .venv-train requirements-train.txt .requirements.sha256 scripts
