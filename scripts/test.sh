#!/usr/bin/env bash
# Runs every test of the project: the Rust workspace (unit, integration, CLI) and the
# Python suites in tests/ (USD validity with usd-core, Blender import with bpy).
# Works on a fresh clone: it builds and installs what it needs first.
#
#   bash scripts/test.sh
set -euo pipefail
cd "$(dirname "$0")/.."

echo "==> cargo test (release)" >&2
cargo test --release --locked --ignore-rust-version --workspace

if compgen -G "tests/test_*.py" >/dev/null; then
  echo "==> Python tests" >&2
  bash scripts/python-env.sh
  cargo build --release --locked --ignore-rust-version --workspace
  .venv/bin/python -m pytest tests -q
fi
