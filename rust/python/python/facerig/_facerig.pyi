"""Type stubs of the native module (rust/python/src/lib.rs); see facerig/__init__.py."""

import os
from pathlib import Path
from typing import Any, Dict, List, Literal, Mapping, Optional, Sequence, Union, overload

import numpy as np
import numpy.typing as npt

__version__: str
#: The CLI's ``--blendshapes`` names: template, dt, learned, learned-estimation,
#: learned-compact (the default).
BLENDSHAPE_METHODS: List[str]

PathLike = Union[str, "os.PathLike[str]"]
Points = npt.NDArray[np.float32]
UsdFormat = Literal["usda", "usdc", "usdz"]

class Template:
    """The ICT-FaceKit template: neutral, parts, identity PCA, 55 blendshapes."""

    @staticmethod
    def load(path: Optional[PathLike] = None, cache: bool = True) -> "Template":
        """Loads the template (None: $FACERIG_TEMPLATE, then shared/ict-facekit; the default
        is loaded once per process). Raises FileError / InputError."""
    @property
    def id(self) -> str: ...
    @property
    def digest(self) -> str: ...
    @property
    def vertex_count(self) -> int: ...
    @property
    def identity_count(self) -> int: ...
    @property
    def blendshape_names(self) -> List[str]: ...
    @property
    def parts(self) -> List[str]: ...
    @property
    def neutral(self) -> "Mesh": ...
    def sample_identity(self, seed: int, sigma: float = 1.0) -> "Mesh":
        """A random identity (as ``facerig-usd sample --seed S --sigma σ``)."""

class Mesh:
    """A polygon mesh: (N, 3) float32 points, faces as counts and indices."""

    def __init__(
        self,
        positions: Points,
        face_counts: Optional[Sequence[int]] = None,
        face_indices: Optional[Sequence[int]] = None,
    ) -> None:
        """``positions`` must be float32 of shape (N, 3) (TypeError / InputError
        otherwise); it is kept as given, not copied."""
    @property
    def positions(self) -> Points:
        """The mesh's own array: editing it edits the mesh."""
    @property
    def vertex_count(self) -> int: ...
    @property
    def face_count(self) -> int: ...
    @property
    def face_counts(self) -> npt.NDArray[np.uint32]: ...
    @property
    def face_indices(self) -> npt.NDArray[np.uint32]: ...
    def triangles(self) -> npt.NDArray[np.uint32]:
        """The faces fan-triangulated, (T, 3)."""
    @property
    def source(self) -> Optional[str]:
        """The file or sampled identity the points came from; None once edited."""
    def write(self, path: PathLike) -> None:
        """OBJ, or binary little-endian PLY, by extension."""

class Rig:
    """A generated rig (see ``generate``)."""

    @property
    def neutral(self) -> Points:
        """(N, 3) float32, template vertex order; read-only."""
    @property
    def deltas(self) -> npt.NDArray[np.float32]:
        """(55, N, 3) float32 dense blendshape deltas; read-only."""
    @property
    def blendshape_names(self) -> List[str]: ...
    @property
    def method(self) -> str: ...
    @property
    def template_id(self) -> str: ...
    @property
    def inputs(self) -> Dict[str, str]:
        """The USD layer's customLayerData["inputs"] (sources and digests)."""
    @property
    def counts(self) -> Dict[str, int]: ...
    @property
    def assembly(self) -> Dict[str, Any]: ...
    @property
    def path(self) -> Optional[Path]:
        """The rig file ``generate(out=...)`` wrote, else None."""
    @overload
    def evaluate(self, weights: Mapping[str, float]) -> Points: ...
    @overload
    def evaluate(self, weights: npt.ArrayLike) -> npt.NDArray[np.float32]: ...
    def evaluate(self, weights: Any) -> npt.NDArray[np.float32]:
        """neutral + Σ w deltas: (55,) → (N, 3); (K, 55) → (K, N, 3); a dict by name."""
    def write_usd(self, path: PathLike, format: Optional[UsdFormat] = None) -> Path:
        """Writes the USD layer with generate's layer metadata (same bytes as the CLI's
        rig file of the same name)."""

def read_mesh(path: PathLike) -> Mesh:
    """Reads an OBJ, PLY or STL mesh (by extension)."""

def generate(
    neutral: Union[None, PathLike, Mesh, Points] = None,
    *,
    template: Optional[Template] = None,
    albedo: Optional[PathLike] = None,
    blendshapes: str = "learned-compact",
    out: Optional[PathLike] = None,
    format: UsdFormat = "usdc",
    force: bool = False,
    iris: str = "brown",
    models: Optional[PathLike] = None,
    seed: Optional[int] = None,
    sigma: Optional[float] = None,
    dynamic_textures: Optional[PathLike] = None,
    texture_networks: bool = False,
    texture_res: Optional[int] = None,
    landmarks: Optional[PathLike] = None,
    register: Literal["auto", "off"] = "auto",
    units: Optional[str] = None,
    scale: Optional[float] = None,
    up: Optional[str] = None,
    front: Optional[str] = None,
    detect_landmarks: Literal["auto", "off"] = "auto",
    accept_implausible: bool = False,
) -> Rig:
    """``facerig-usd generate``: the rig of a neutral (a scan path, a Mesh, or (N, 3)
    float32 points; None: a sampled identity, ``seed`` 7 and ``sigma`` 1 by default).
    With ``out``, writes the CLI's output folder (rig.<format>, textures/, report.json).
    ``dynamic_textures`` / ``texture_networks`` need ``out``; ``landmarks``, ``units``,
    ``scale``, ``up``, ``front``, ``detect_landmarks``, ``accept_implausible``: a raw
    scan's registration (as ``facerig-usd register``)."""

def _batch_read_manifest(manifest: PathLike) -> List[tuple]: ...
def _batch_run_entry(line: int, id: str, spec_json: str, out: PathLike) -> str: ...
def _batch_write_summary(
    out: PathLike, manifest: PathLike, rows: Sequence[str], runner: str, wall_seconds: float, jobs: Optional[int] = None
) -> str: ...

def eval(
    dataset: PathLike,
    methods: Optional[Sequence[str]] = None,
    *,
    splits: Optional[Sequence[str]] = None,
    subjects: Optional[int] = None,
    models: Optional[PathLike] = None,
    template: Optional[Template] = None,
) -> Dict[str, Dict[str, Dict[str, Any]]]:
    """``facerig-usd eval``'s table (eval.json): {split: {method: row}}; default methods
    template, dt, ebfr, truth; splits train and test."""
