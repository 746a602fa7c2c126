#!/usr/bin/env bash
# Creates (idempotently) the landmark environment .venv-landmarks at the repo root
# (requirements-landmarks.txt: mediapipe 0.10.14 with its bundled face models, numpy
# 1.26.4, OpenCV), which `facerig-usd register` runs to find face landmarks on a scan
# without --landmarks (docs/registration.md, "Automatic landmarks"). Skips everything when
# the environment is up to date and imports; reinstalls when the requirements changed or it
# does not import. PYTHON picks the interpreter (default python3; the wheel is for 3.11).
set -euo pipefail
cd "$(dirname "$0")/.."
# shellcheck source=scripts/venv-lib.sh
source scripts/venv-lib.sh

env_dir=.venv-landmarks
imports() {
  "$env_dir/bin/python" - <<'PY' 2>/dev/null
import os, sys
import mediapipe as mp
assert mp.__version__ == "0.10.14", mp.__version__
root = os.path.dirname(mp.__file__)
for m in ("face_landmark/face_landmark_with_attention.tflite", "face_detection/face_detection_short_range.tflite"):
    assert os.path.isfile(os.path.join(root, "modules", m)), m
mp.solutions.face_mesh.FaceMesh(static_image_mode=True, max_num_faces=1, refine_landmarks=True).close()
import dlib, face_recognition_models
dlib.shape_predictor(face_recognition_models.pose_predictor_model_location())
PY
}

# Installed once per user and shared by every checkout (scripts/venv-lib.sh shared_env):
# a fresh clone (CI) then takes seconds instead of a ~40 s install.
shared="${FACERIG_LANDMARKS_VENV:-${XDG_CACHE_HOME:-$HOME/.cache}/facerig-usd/venv-landmarks}"
shared_env "$env_dir" requirements-landmarks.txt "$shared"
if ! imports; then
  echo "landmarks-env: $env_dir does not import mediapipe; reinstalling" >&2
  holder="$env_dir"
  [[ -f "$env_dir/.facerig-shared" ]] && holder="$shared"
  rm -f "$holder/.requirements.sha256"
  shared_env "$env_dir" requirements-landmarks.txt "$shared"
  imports || { echo "landmarks-env: $env_dir: mediapipe 0.10.14 still does not import" >&2; exit 1; }
fi
