#!/usr/bin/env bash
# Builds the `facerig` Python package (rust/python: pyo3 bindings, maturin) as a release
# wheel and installs it into .venv (scripts/python-env.sh makes .venv and installs the
# pinned maturin). maturin runs cargo on the workspace, so the crates `cargo build
# --release --workspace` built are reused from target/; only pyo3 (built for an extension
# module) and the bindings themselves are compiled again (docs/python-api.md has times).
#
#   bash scripts/python-api.sh
set -euo pipefail
cd "$(dirname "$0")/.."
if [[ ! -x .venv/bin/maturin ]]; then
  echo "python-api: .venv/bin/maturin missing: run bash scripts/python-env.sh first" >&2
  exit 1
fi
wheels=target/wheels/facerig
rm -rf "$wheels"
# --locked and --ignore-rust-version as every cargo command of the project (README).
.venv/bin/maturin build --release --locked --ignore-rust-version --quiet \
  -m rust/python/Cargo.toml -i .venv/bin/python --out "$wheels" >&2
.venv/bin/python -m pip install --quiet --disable-pip-version-check --no-deps --force-reinstall "$wheels"/facerig-*.whl
echo "python-api: facerig $(.venv/bin/python -c 'import facerig; print(facerig.__version__)') installed in .venv" >&2
