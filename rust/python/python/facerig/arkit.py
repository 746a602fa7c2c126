"""Apple ARKit's 52 blendshape names and the ICT-FaceKit template's 55 shapes (docs/arkit.md).

Pure Python (no native module), so the Blender add-on uses it inside Blender's Python. The
table is ``arkit.json`` beside this file, the same as ``rust/core/src/arkit.rs`` (a Rust test
checks the two are equal).

    >>> from facerig import arkit
    >>> arkit.ict_weights({"browInnerUp": 0.5, "eyeBlinkLeft": 1.0}, ["browInnerUp_L", "browInnerUp_R", "eyeBlink_L"])
    {'browInnerUp_L': 0.5, 'browInnerUp_R': 0.5, 'eyeBlink_L': 1.0}
"""

import json
from pathlib import Path

_DOC = json.loads((Path(__file__).with_name("arkit.json")).read_text())

#: ARKit's 52 names, in Apple's documentation order.
ARKIT_NAMES = tuple(_DOC["arkit"])
#: ICT shape -> ("one-to-one" | "merged" | "left-out", ARKit name or None), the template's order.
TABLE = {row[0]: (row[1], row[2]) for row in _DOC["ict"]}


def arkit_name(ict):
    """The name an ICT shape has in an ARKit-named rig (its own for the pupils)."""
    kind, name = TABLE.get(ict, ("left-out", None))
    return name if name is not None else ict


def ict_shapes(arkit):
    """The ICT shapes an ARKit name drives (two for browInnerUp and cheekPuff, none for
    tongueOut); None if it is not an ARKit name."""
    if arkit not in ARKIT_NAMES:
        return None
    return [ict for ict, (_, name) in TABLE.items() if name == arkit]


def ict_weights(weights, names):
    """{shape: weight} over the rig's shape `names` from a {name: weight} by the rig's own
    names, ICT names or ARKit names: an ARKit name sets each ICT shape it drives; on an
    ARKit-named rig an ICT name sets its ARKit shape. Unknown names and two names that set
    the same shape are errors (ValueError), as in `facerig-usd rig evaluate`."""
    names = list(names)
    known = set(names)
    out, set_by = {}, {}
    for name, w in weights.items():
        if name in known:
            targets = [name]
        elif ict_shapes(name) is not None:
            targets = [s for s in ict_shapes(name) if s in known]
        elif name in TABLE and arkit_name(name) in known:
            targets = [arkit_name(name)]
        else:
            raise ValueError(f"no blendshape {name} (neither one of the rig's shapes nor an ARKit name)")
        for t in targets:
            if t in set_by:
                raise ValueError(f"{name} and {set_by[t]} both set {t}")
            set_by[t] = name
            out[t] = float(w)
    return out
