#!/usr/bin/env bash
# Creates (idempotently) the training environment .venv-train at the repo root
# (requirements-train.txt: torch, numpy, safetensors, tqdm, matplotlib, pytest) and installs
# scripts/facerig_train into it (editable). Reinstalls only when the requirements changed.
# PYTHON picks the interpreter (default python3). The PyPI torch wheel is ~5 GB with its
# CUDA libraries; it runs on CPU as well as on a GPU.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON="${PYTHON:-python3}"
dir=.venv-train req=requirements-train.txt stamp=.venv-train/.requirements.sha256
want="$(cat "$req" scripts/pyproject.toml | sha256sum | cut -d' ' -f1)"
if [[ -x "$dir/bin/python" && -f "$stamp" && "$(cat "$stamp")" == "$want" ]]; then
  exit 0
fi
[[ -x "$dir/bin/python" ]] || "$PYTHON" -m venv "$dir"
"$dir/bin/python" -m pip install --quiet --disable-pip-version-check --upgrade pip >/dev/null
"$dir/bin/python" -m pip install --quiet --disable-pip-version-check -r "$req"
"$dir/bin/python" -m pip install --quiet --disable-pip-version-check --no-deps -e scripts
echo "$want" >"$stamp"
echo "train-env: $dir ready ($req)"
