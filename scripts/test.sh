#!/usr/bin/env bash
# Runs every test of the project: the Rust workspace (unit, integration, CLI), the
# Python suites in tests/ (USD validity with usd-core, Blender import with bpy), the render
# validation, and the training package's tests (scripts/tests, PyTorch). Under CI=true a
# test whose environment is missing fails instead of skipping.
# Works on a fresh clone: it builds and installs what it needs first.
#
#   bash scripts/test.sh
set -euo pipefail
cd "$(dirname "$0")/.."

# The automatic-landmark tests (rust/register/tests/detect.rs) run MediaPipe from
# .venv-landmarks, and fail under CI=true without it: made before the cargo tests.
echo "==> landmark environment (mediapipe)" >&2
bash scripts/landmarks-env.sh

echo "==> cargo test (release)" >&2
cargo test --release --locked --ignore-rust-version --workspace

if compgen -G "tests/test_*.py" >/dev/null; then
  echo "==> Python tests" >&2
  bash scripts/python-env.sh
  cargo build --release --locked --ignore-rust-version --workspace
  bash scripts/python-api.sh  # the facerig package for tests/test_python_api.py
  .venv/bin/python -m pytest tests -q
  # Render validation (docs/validation.md): its tests, then the reduced run (2 subjects,
  # 3 expressions, 256², 16 spp; thresholds in validation/configs/reduced.toml).
  echo "==> Render validation" >&2
  bash scripts/validation-setup.sh
  FACERIG_SKIP_CARGO_BUILD=1 .venv/bin/python -m pytest validation/tests -q
  .venv/bin/python -m validation run --config reduced --out out/validation-ci
fi

# The training package (scripts/facerig_train: blendshape and texture networks in PyTorch).
# torch is ~6 GB, installed once per user (scripts/train-env.sh): 3.4 min on a fresh
# machine, ~10 s for .venv-train in a later clone; the 15 tests took 48 s at load 7 and
# 161 s at load 10 on the 2 cores.
echo "==> Training package tests (torch)" >&2
bash scripts/train-env.sh
.venv-train/bin/python -m pytest scripts/tests -q
