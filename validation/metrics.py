"""Image metrics on display (sRGB) renders, inside the union of the two images' masks (the
background would otherwise dominate every figure): PSNR, SSIM (scikit-image), FLIP
(NVIDIA's flip-evaluator, LDR), and an error heatmap (FLIP's per-pixel error, magma)."""

from __future__ import annotations

import numpy as np

_EPS = 1e-12


def psnr(ref, test, mask):
    mse = float(np.mean((ref[mask] - test[mask]) ** 2))
    return float("inf") if mse <= _EPS else 10.0 * np.log10(1.0 / mse)


def ssim(ref, test, mask):
    from skimage.metrics import structural_similarity

    _, full = structural_similarity(ref, test, data_range=1.0, channel_axis=2, gaussian_weights=True,
                                    sigma=1.5, use_sample_covariance=False, full=True)
    return float(full.mean(axis=2)[mask].mean())


def flip(ref, test, mask):
    """Mean FLIP inside the mask, and the magma-coloured error map (H, W, 3) in [0, 1]."""
    import flip_evaluator

    err, _, _ = flip_evaluator.evaluate(np.ascontiguousarray(ref, np.float32), np.ascontiguousarray(test, np.float32),
                                        "LDR", inputsRGB=True, applyMagma=False, computeMeanError=False)
    err = np.asarray(err, np.float32)
    if err.ndim == 3:
        err = err[..., 0]
    return float(err[mask].mean()), err


# Matplotlib's magma at 11 evenly spaced stops, interpolated linearly: the colours of FLIP's
# own error maps (flip-evaluator applies the map only inside evaluate(), so the metric is
# computed once, uncoloured, and coloured here).
_MAGMA = np.array([
    [0.001462, 0.000466, 0.013866], [0.078815, 0.054184, 0.211667], [0.232077, 0.059889, 0.437695],
    [0.390384, 0.100379, 0.501864], [0.550287, 0.161158, 0.505719], [0.716387, 0.214982, 0.475290],
    [0.868793, 0.287728, 0.409303], [0.967671, 0.439703, 0.359810], [0.994738, 0.624350, 0.427397],
    [0.995131, 0.812880, 0.572706], [0.987053, 0.991438, 0.749504]], np.float32)


def magma(err):
    """Per-pixel error in [0, 1] → RGB (H, W, 3) in [0, 1]."""
    x = np.clip(np.asarray(err, np.float32), 0.0, 1.0) * (len(_MAGMA) - 1)
    i = np.minimum(x.astype(np.int64), len(_MAGMA) - 2)
    f = (x - i)[..., None]
    return _MAGMA[i] * (1 - f) + _MAGMA[i + 1] * f


def compare(ref_srgb, ref_alpha, test_srgb, test_alpha):
    """All metrics of one test image against its reference; the mask is where either shows
    the subject (alpha > 0.5), so a shape that moves out of the reference's silhouette
    counts."""
    mask = (ref_alpha > 0.5) | (test_alpha > 0.5)
    f, err = flip(ref_srgb, test_srgb, mask)
    return {
        "psnr": psnr(ref_srgb, test_srgb, mask),
        "ssim": ssim(ref_srgb, test_srgb, mask),
        "flip": f,
        "pixels": int(mask.sum()),
    }, err
