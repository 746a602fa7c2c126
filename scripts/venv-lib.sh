# Sourced by scripts/python-env.sh and scripts/train-env.sh: one way to make a virtual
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
