"""facerig: face rigs from a single neutral scan, from Python.

The Rust core of facerig-usd as a package: load the ICT-FaceKit template, read or sample
a neutral, generate the personalized blendshapes and the rest of the rig, evaluate it,
write it as OpenUSD, and run the reconstruction benchmark. Arrays are NumPy (float32
points of shape (N, 3)); long calls release the GIL.

    import facerig
    template = facerig.Template.load()
    rig = facerig.generate(facerig.read_mesh("neutral.obj"), out="out/rig")
    points = rig.evaluate({"jawOpen": 1.0})       # (N, 3) float32

``generate`` runs the CLI's own code (``facerig-usd generate``): the same inputs give the
same rig file, byte for byte. See docs/python-api.md.
"""

from ._errors import FacerigError, FileError, InputError

_NATIVE = ("BLENDSHAPE_METHODS", "Mesh", "Rig", "Template", "__version__", "eval", "generate", "read_mesh")


def __getattr__(name):
    # The native module is imported on first use, so that `facerig.blender` (the Blender
    # add-on, pure Python: it runs inside Blender's own Python, which need not have the
    # wheel's extension) and `facerig.arkit` import without it.
    if name in _NATIVE:
        from . import _facerig

        value = getattr(_facerig, name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'facerig' has no attribute {name!r}")


__all__ = [
    "BLENDSHAPE_METHODS",
    "FacerigError",
    "FileError",
    "InputError",
    "Mesh",
    "Rig",
    "Template",
    "__version__",
    "eval",
    "generate",
    "read_mesh",
]
