#!/usr/bin/env bash
# Fetches the real scans that are not vendored (tests/data/real/README.md), for the
# registration benchmark and docs/real-scans.md. Idempotent.
#  - MeshMonk's demoFace (PyPI sdist meshmonk==0.3.0, Apache-2.0; a 107,843-triangle
#    stereo bust in mm with 5 landmarks): too large to vendor (26 MB).
#  - flame-fitting's scan (github.com/Rubikplayer/flame-fitting, data/scan.obj and its
#    51 annotated landmarks data/scan_lmks.npy; an untextured 94,445-triangle head in
#    metres): the repository has no licence file and its README binds use to the FLAME
#    model licence, so it is fetched at use, never vendored. Pinned to a commit and
#    checked by SHA-256. FLAME_FITTING_REPO=PATH copies it from a local clone or bare git
#    directory of that repository instead of downloading.
#
#   bash scripts/fetch-real-scans.sh [DIR]      (default: out/real-scans-data)
set -euo pipefail
cd "$(dirname "$0")/.."
dir="${1:-out/real-scans-data}"
mkdir -p "$dir"
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT

flame_commit=ca806ce13a8964231136bd226bf3255fc2e476de
flame_files=(
  "data/scan.obj 00553d76ae1f7ad18266f2beec0a14f13aef03ec3da16a1c5e51aa33ca178cdc"
  "data/scan_lmks.npy 2fbe001cf1860e70c94f64b03daf3a43cfa74e0baf22dce7db8969e0b77804f7"
)
fetch_flame() {
  local out="$dir/flame-fitting" entry path sum
  mkdir -p "$out"
  for entry in "${flame_files[@]}"; do
    read -r path sum <<<"$entry"
    local dest="$out/$(basename "$path")"
    if [[ -f "$dest" ]] && echo "$sum  $dest" | sha256sum --check --status; then
      continue
    fi
    if [[ -n "${FLAME_FITTING_REPO:-}" ]]; then
      git --git-dir="$(git -C "$FLAME_FITTING_REPO" rev-parse --absolute-git-dir)" show "$flame_commit:$path" >"$tmp/part"
    else
      curl -fsSL "https://raw.githubusercontent.com/Rubikplayer/flame-fitting/$flame_commit/$path" -o "$tmp/part"
    fi
    if ! echo "$sum  $tmp/part" | sha256sum --check --status; then
      echo "error: flame-fitting $path at $flame_commit: SHA-256 mismatch (expected $sum)" >&2
      exit 1
    fi
    mv "$tmp/part" "$dest"
  done
  echo "$out/scan.obj"
}
fetch_flame

if [[ -f "$dir/meshmonk/demo/demoFace.obj" ]]; then
  echo "$dir/meshmonk/demo/demoFace.obj"
  exit 0
fi
# --no-binary meshmonk (not :all:): the sdist holds the demo data, the wheel does not.
python3 -m pip download --quiet --no-deps --no-binary meshmonk meshmonk==0.3.0 -d "$tmp"
mkdir -p "$dir/meshmonk"
tar -xzf "$tmp"/meshmonk-0.3.0.tar.gz -C "$tmp"
cp -r "$tmp"/meshmonk-0.3.0/demo "$dir/meshmonk/"
cp "$tmp"/meshmonk-0.3.0/LICENSE "$dir/meshmonk/"
# The OBJ names a material file the sdist lacks; the mesh reader does not need it.
sed -i '/^mtllib/d' "$dir/meshmonk/demo/demoFace.obj"
echo "$dir/meshmonk/demo/demoFace.obj"
