"""The dynamic texture files as OpenImageIO (what DCCs and renderers use) reads them:
channels, pixel types and colour spaces, and the values `textures blend` writes."""
import json
import subprocess

import numpy as np
import OpenImageIO as oiio
import pytest

from conftest import run


def spec(path):
    i = oiio.ImageInput.open(str(path))
    assert i, oiio.geterror()
    s = i.spec()
    pixels = i.read_image(oiio.FLOAT)
    i.close()
    return s, pixels


EXPECTED = {
    # kind: (channels, pixel type of the compress/stretch files, colour space OIIO reports)
    "albedo": (["R", "G", "B"], "uint16", "sRGB"),
    "specular": (["Y"], "half", None),  # EXR: linear by definition, no tag needed
    "displacement": (["Y"], "half", None),
}


def test_maps_and_influence_read_with_the_right_channels_and_colour_spaces(generated_dynamic_rig):
    tex = generated_dynamic_rig.parent / "textures"
    manifest = json.loads((tex / "dynamic.json").read_text())
    res = manifest["resolution"]
    for kind, files in manifest["maps"].items():
        channels, fmt, space = EXPECTED[kind]
        for variant in ("compress", "stretch", "neutral"):
            s, px = spec(tex / files[variant])
            assert (s.width, s.height) == (res, res)
            assert list(s.channelnames) == channels, (kind, variant, list(s.channelnames))
            assert s.getattribute("oiio:ColorSpace") == space, (kind, variant, s.getattribute("oiio:ColorSpace"))
            if variant != "neutral":  # the neutral albedo is the input PNG, 8-bit
                assert str(s.format) == fmt, (kind, variant, s.format)
            assert np.isfinite(px).all()
    assert manifest["blendshapes"], "the rig has packed influence maps"
    for packed in manifest["blendshapes"]:
        s, px = spec(tex / packed["file"])
        assert list(s.channelnames) == ["R", "G", "B", "A"] and str(s.format) == "uint16"
        # Linear data (gAMA 1.0), never sRGB: a renderer must not linearize it.
        assert s.getattribute("oiio:ColorSpace") in ("lin_srgb", "lin_rec709", "linear"), s.getattribute("oiio:ColorSpace")
        assert px.min() >= 0.0 and px.max() <= 1.0
        if packed["shapes"][1] is None:
            assert not px[..., 2:].any(), "an empty slot is zero"


def srgb_to_linear(c):
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def test_blend_at_zero_is_the_neutral_and_a_smile_changes_the_mouth(binary, generated_dynamic_rig, tmp_path):
    rig = generated_dynamic_rig.parent
    (tmp_path / "zero.json").write_text("{}")
    run(binary, "textures", "blend", "--rig", rig, "--weights", tmp_path / "zero.json", "--out", tmp_path / "zero")
    for name in ("albedo.1001.png", "specular.1001.exr", "displacement.1001.exr"):
        _, a = spec(tmp_path / "zero" / name)
        _, b = spec(rig / "textures" / name)
        if name.endswith(".png"):  # compare reflectance: 16-bit sRGB output vs the 8-bit sRGB neutral
            a, b = srgb_to_linear(a), srgb_to_linear(b)
        assert np.abs(a - b).max() < 1e-4, name
    (tmp_path / "smile.json").write_text('{"mouthSmile_L": 1.0, "mouthSmile_R": 1.0}')
    run(binary, "textures", "blend", "--rig", rig, "--weights", tmp_path / "smile.json", "--out", tmp_path / "smile")
    _, a = spec(tmp_path / "smile" / "displacement.1001.exr")
    _, b = spec(rig / "textures" / "displacement.1001.exr")
    assert np.abs(a - b).max() > 1e-3, "a smile changes the displacement"
    # Bad weights: non-zero exit naming the file, nothing written.
    (tmp_path / "bad.json").write_text('{"mouthSmile_L": "wide"}')
    p = subprocess.run([str(binary), "textures", "blend", "--rig", str(rig), "--weights", str(tmp_path / "bad.json"),
                        "--out", str(tmp_path / "bad")], capture_output=True, text=True)
    assert p.returncode != 0 and "bad.json" in p.stderr and "mouthSmile_L" in p.stderr, p.stderr
    assert not (tmp_path / "bad").exists()
