# Sourced by scripts/python-env.sh, train-env.sh and landmarks-env.sh: one way to make a virtual
# environment that is only (re)installed when what it is made from changed.
#
#   make_env DIR REQUIREMENTS [STAMP] [EDITABLE]
#
# DIR: the environment; REQUIREMENTS: a pip requirements file; STAMP: the file in DIR that
# records the digest of the last successful install (default .requirements.sha256; a
# second requirements file installed into the same DIR needs its own); EDITABLE: a folder
# with a pyproject.toml to install editable without dependencies (its pyproject.toml and
# its absolute path are part of the digest). PYTHON picks the interpreter (default python3).
make_env() {
  local dir="$1" req="$2" stamp="$1/${3:-.requirements.sha256}" editable="${4:-}"
  local want
  # The editable folder's absolute path is part of the digest: an environment shared by
  # two checkouts (scripts/train-env.sh) re-points the editable install at this one.
  want="$({ cat "$req" ${editable:+"$editable/pyproject.toml"}; [[ -z "$editable" ]] || (cd "$editable" && pwd -P); } | sha256sum | cut -d' ' -f1)"
  if [[ -x "$dir/bin/python" && -f "$stamp" && "$(cat "$stamp")" == "$want" ]]; then
    return 0
  fi
  [[ -x "$dir/bin/python" ]] || "${PYTHON:-python3}" -m venv "$dir"
  "$dir/bin/python" -m pip install --quiet --disable-pip-version-check --upgrade pip >/dev/null
  "$dir/bin/python" -m pip install --quiet --disable-pip-version-check -r "$req"
  if [[ -n "$editable" ]]; then
    "$dir/bin/python" -m pip install --quiet --disable-pip-version-check --no-deps -e "$editable"
  fi
  echo "$want" >"$stamp"
  echo "$(basename "$0" .sh): $dir ready ($req)"
}

# A checkout's environment whose packages are installed once per user and shared by every
# checkout on the machine (CI clones the repository afresh for every run):
#
#   shared_env LOCAL REQUIREMENTS SHARED [EXTRA_PATH]
#
# SHARED: a full environment made by make_env from REQUIREMENTS; LOCAL: a small environment
# of this checkout (no pip) whose .pth file adds SHARED's packages (and EXTRA_PATH, e.g.
# this checkout's own sources). A LOCAL that is a full environment of its own (made before
# sharing) is kept and updated as it is.
shared_env() {
  local local_dir="$1" req="$2" shared="$3" extra="${4:-}"
  if [[ -d "$local_dir" && ! -L "$local_dir" && ! -f "$local_dir/.facerig-shared" ]]; then
    make_env "$local_dir" "$req" .requirements.sha256 "$extra"
    return 0
  fi
  mkdir -p "$(dirname "$shared")"
  make_env "$shared" "$req"
  [[ -L "$local_dir" ]] && rm "$local_dir"
  [[ -x "$local_dir/bin/python" ]] || "${PYTHON:-python3}" -m venv --without-pip "$local_dir"
  local site name
  site="$(_purelib "$local_dir/bin/python")"
  name="$(basename "$local_dir" | sed 's/^\.venv-//')"
  [[ -z "$extra" ]] || printf '%s\n' "$(cd "$extra" && pwd -P)" >"$site/facerig-$name-scripts.pth"
  printf '%s\n' "$(_purelib "$shared/bin/python")" >"$site/facerig-$name-shared.pth"
  touch "$local_dir/.facerig-shared"
}

_purelib() { "$1" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])'; }
