#!/usr/bin/env bash
# Creates (idempotently) the two Python environments the tests use, at the repo root:
#   .venv          usd-core, numpy 2, pytest, pillow   (requirements.txt)
#                  + mitsuba, drjit, flip, scikit-image (requirements-validation.txt)
#                  + maturin, to build the facerig package (requirements-python-api.txt;
#                    scripts/python-api.sh builds and installs it)
#   .venv-blender  bpy 5.0.1, numpy 1.26.4             (requirements-blender.txt)
# An environment is only (re)installed when its requirements file changed since the last
# successful install. PYTHON picks the interpreter (default: python3; bpy 5.0.1 needs 3.11).
set -euo pipefail
cd "$(dirname "$0")/.."
# shellcheck source=scripts/venv-lib.sh
source scripts/venv-lib.sh

make_env .venv requirements.txt
make_env .venv requirements-validation.txt .requirements-validation.sha256
make_env .venv requirements-python-api.txt .requirements-python-api.sha256
# bpy (~1 GB installed) is the bulk of a fresh install and has nothing of this checkout in
# it: installed once per user and shared by every checkout (scripts/venv-lib.sh shared_env).
shared_env .venv-blender requirements-blender.txt \
  "${FACERIG_BLENDER_VENV:-${XDG_CACHE_HOME:-$HOME/.cache}/facerig-usd/venv-blender}"
