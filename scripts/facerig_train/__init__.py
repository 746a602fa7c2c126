"""facerig_train: PyTorch training of facerig-usd's blendshape networks.

`python -m facerig_train blendshapes --dataset DATASET --out models/` trains the Estimation
and Tuning stages (and the single-branch ablation) on a capture database's training pack
(`facerig-usd train-data`) and exports safetensors that `facerig-nets` (candle) loads.
See docs/blendshape-nets.md.
"""
