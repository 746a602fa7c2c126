"""The checkout's own facerig_train first on sys.path: .venv-train may be shared by several
checkouts (scripts/train-env.sh), and its editable install points at the last one set up."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
