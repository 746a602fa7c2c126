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
PYTHON="${PYTHON:-python3}"

make_env() { # DIR REQUIREMENTS [STAMP: a second requirements file in the same DIR]
  local dir="$1" req="$2" stamp="$1/${3:-.requirements.sha256}"
  local want
  want="$(sha256sum "$req" | cut -d' ' -f1)"
  if [[ -x "$dir/bin/python" && -f "$stamp" && "$(cat "$stamp")" == "$want" ]]; then
    return 0
  fi
  [[ -x "$dir/bin/python" ]] || "$PYTHON" -m venv "$dir"
  "$dir/bin/python" -m pip install --quiet --disable-pip-version-check --upgrade pip >/dev/null
  "$dir/bin/python" -m pip install --quiet --disable-pip-version-check -r "$req"
  echo "$want" >"$stamp"
  echo "python-env: $dir ready ($req)"
}

make_env .venv requirements.txt
make_env .venv requirements-validation.txt .requirements-validation.sha256
make_env .venv requirements-python-api.txt .requirements-python-api.sha256
make_env .venv-blender requirements-blender.txt
