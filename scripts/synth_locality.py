"""Per-vertex locality of a synthetic database's personalized shapes (docs/synth.md,
"Population version 2"): for each named shape, the largest deviation of a subject's true
shape from the per-vertex median over the subjects (which stands for the template shape:
the personalization is zero-mean), over all subjects and as the median of the
per-subject largest deviation on vertices that move more than 3 mm.

    .venv-train/bin/python scripts/synth_locality.py data/synth [SUBJECTS] [SHAPE,...]
"""
import glob
import sys

import numpy as np
from safetensors.numpy import load_file

DEFAULT_SHAPES = "jawOpen,mouthClose,mouthRollLower,mouthShrugLower,mouthUpperUp_L,cheekSquint_R"


def main(root: str, count: int, shapes: list[str]):
    subjects = sorted(glob.glob(f"{root}/truth/S*"))[:count]
    if not subjects:
        sys.exit(f"{root}/truth: no subjects")
    deltas = {name: [] for name in shapes}
    for s in subjects:
        d = load_file(f"{s}/blendshapes.safetensors")
        for name in shapes:
            deltas[name].append(d[f"{name}.deltas"])
    print(f"{len(subjects)} subjects of {root}; deviation from the per-vertex median, cm")
    print(f"{'shape':18} {'largest':>8} {'at its vertex, median motion':>30} {'per-subject largest (median)':>30}")
    for name in shapes:
        a = np.stack(deltas[name])  # subjects × support × 3 (one support per shape)
        median = np.median(a, axis=0)
        dev = np.linalg.norm(a - median, axis=2)
        motion = np.linalg.norm(median, axis=1)
        worst = dev.max(axis=0)
        k = int(np.argmax(worst))
        moving = motion > 0.3
        per_subject = dev[:, moving].max(axis=1)
        print(f"{name:18} {worst.max():8.2f} {motion[k]:30.2f} {np.median(per_subject):30.2f}")


if __name__ == "__main__":
    args = sys.argv[1:]
    if not args:
        sys.exit(__doc__)
    main(args[0], int(args[1]) if len(args) > 1 else 40, (args[2] if len(args) > 2 else DEFAULT_SHAPES).split(","))
