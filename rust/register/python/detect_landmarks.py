"""MediaPipe face landmarks on rendered views of a scan (facerig-register's `detect`).

Embedded into the Rust crate (include_str!) and written to a temporary file at run time,
so an installed binary needs no repository. Runs only what the mediapipe 0.10.14 wheel
ships (the legacy "solutions" models under mediapipe/modules/): it never downloads.

Two ways to call it:

  python detect_landmarks.py IMAGE...        or   python detect_landmarks.py LIST.json
      prints one JSON object: {"mediapipe": VERSION, "face_oval": [...], "results": [...]}

  python detect_landmarks.py                 (no arguments: the server mode the Rust side uses)
      prints {"ready": true, "mediapipe": VERSION, "face_oval": [...]} on one line, then for
      every line of stdin holding a JSON list of image paths (or {"paths": [...], "ibug68":
      true} to run dlib too) one line {"results": [...]}; exits at the end of stdin.

  python detect_landmarks.py --ibug68-server (dlib alone, in a second process beside the first)
      imports no MediaPipe; prints {"ready": true, "dlib": VERSION or null} once dlib's model
      is loaded, then for every line of stdin holding a JSON list of image paths one line
      {"results": [...]} of dlib's 68 points per image (null: no face, or no dlib). The Rust
      side starts it with the MediaPipe server so that its imports and model load (about a
      second, holding the GIL) and its detections run on the other core.

Each result is null (no face) or {"score": S, "points": [[x_px, y_px], ... 478], "ibug68":
[[x_px, y_px], ... 68] or null}: S is the face detector's confidence (0 when the mesh found a
face the detector did not), the points are MediaPipe's canonical face-mesh landmarks with
irises, in pixels (x right, y down, the image's top-left corner at 0, 0; a pixel's centre at
+0.5). "ibug68": dlib's 68-point shape predictor (`shape_predictor_68_face_landmarks.dat`
from the face-recognition-models package, trained on iBUG 300-W: the iBUG annotation
convention itself) on the face dlib's HOG detector finds, null where it finds none or dlib
is not installed or not asked for (the command-line mode asks). Images are any format OpenCV reads (the Rust side writes binary PPM).
"""

import json
import os
import sys

os.environ.setdefault("GLOG_minloglevel", "2")
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")

import cv2  # noqa: E402  (installed with mediapipe: opencv-contrib-python)

# MediaPipe and dlib are imported where they are first needed (`Detector`, `Ibug`): the
# dlib server never imports MediaPipe, and the MediaPipe server loads dlib only when a
# request asks it for the iBUG points.


def read_rgb(path):
    bgr = cv2.imread(path, cv2.IMREAD_COLOR)
    if bgr is None:
        raise RuntimeError(f"{path}: not an image OpenCV can read")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def face_solutions():
    """MediaPipe's face mesh and face detector modules (and the mesh's connections), imported
    without running the `mediapipe` and `mediapipe.python.solutions` package files: those
    import every other solution, the tasks API and the drawing utilities, which import
    matplotlib (together about three quarters of the detector's start), and nothing here
    uses them. The modules, their graphs and models are the same ones."""
    import importlib.util
    import types

    for name in ("mediapipe", "mediapipe.python.solutions"):
        if name not in sys.modules:
            spec = importlib.util.find_spec(name)  # imports the parent package (mediapipe.python)
            package = types.ModuleType(name)
            package.__path__ = list(spec.submodule_search_locations)
            package.__spec__ = spec
            sys.modules[name] = package
            parent, _, child = name.rpartition(".")
            if parent:
                setattr(sys.modules[parent], child, package)
    from mediapipe.python.solutions import face_detection, face_mesh, face_mesh_connections

    return face_mesh, face_detection, face_mesh_connections


class Ibug:
    """dlib's HOG face detector and 68-point shape predictor; `available` is False where
    dlib or its model package is not installed (optional: the iBUG-convention brows)."""

    def __init__(self):
        import importlib.util

        # The model's path inside the face-recognition-models package, found without
        # importing it (its __init__ imports pkg_resources for the same path).
        models = importlib.util.find_spec("face_recognition_models")
        try:
            import dlib
        except ImportError:
            dlib = None
        if dlib is None or models is None:
            self.version, self.available = None, False
            return
        model = os.path.join(models.submodule_search_locations[0], "models", "shape_predictor_68_face_landmarks.dat")
        self.version, self.available = dlib.__version__, True
        self.detector = dlib.get_frontal_face_detector()
        self.predictor = dlib.shape_predictor(model)

    def points(self, rgb):
        if not self.available:
            return None
        boxes = self.detector(rgb, 1)
        if len(boxes) == 0:
            return None
        box = max(boxes, key=lambda b: b.area())
        shape = self.predictor(rgb, box)
        # dlib's part coordinates are integer pixel indices: + 0.5 is the pixel's centre.
        return [[p.x + 0.5, p.y + 0.5] for p in shape.parts()]


class Detector:
    def __init__(self):
        from importlib.metadata import version

        face_mesh, face_detection, connections = face_solutions()
        self.version = version("mediapipe")
        # MediaPipe's own list of the face-contour points (its drawing connections).
        self.face_oval = sorted({i for e in connections.FACEMESH_FACE_OVAL for i in e})
        self.mesh = face_mesh.FaceMesh(static_image_mode=True, max_num_faces=1, refine_landmarks=True, min_detection_confidence=0.3)
        self.faces = face_detection.FaceDetection(model_selection=0, min_detection_confidence=0.3)
        self._ibug = None

    @property
    def ibug(self):
        if self._ibug is None:
            self._ibug = Ibug()
        return self._ibug

    def ibug68(self, rgb):
        return self.ibug.points(rgb)

    def detect(self, path, ibug68):
        rgb = read_rgb(path)
        h, w = rgb.shape[:2]
        found = self.mesh.process(rgb)
        if not found.multi_face_landmarks:
            return None
        lm = found.multi_face_landmarks[0].landmark
        points = [[round(p.x * w, 3), round(p.y * h, 3)] for p in lm]
        detections = self.faces.process(rgb).detections or []
        score = max((d.score[0] for d in detections), default=0.0)
        return {"score": round(float(score), 4), "points": points, "ibug68": self.ibug68(rgb) if ibug68 else None}

    def run(self, request):
        """`request`: a list of paths (MediaPipe only) or {"paths": [...], "ibug68": true}."""
        if isinstance(request, dict):
            return [self.detect(p, request.get("ibug68", False)) for p in request["paths"]]
        return [self.detect(p, False) for p in request]


def ibug68_server():
    ibug = Ibug()
    print(json.dumps({"ready": True, "dlib": ibug.version}), flush=True)
    for line in sys.stdin:
        line = line.strip()
        if not line:
            continue
        print(json.dumps({"results": [ibug.points(read_rgb(p)) for p in json.loads(line)]}), flush=True)
    return 0


def main(argv):
    if argv == ["--ibug68-server"]:
        return ibug68_server()
    detector = Detector()
    header = {"mediapipe": detector.version, "face_oval": detector.face_oval}
    if argv:
        header["dlib"] = detector.ibug.version
        paths = argv
        if len(argv) == 1 and argv[0].endswith(".json"):
            with open(argv[0]) as f:
                paths = json.load(f)
        print(json.dumps({**header, "results": detector.run({"paths": paths, "ibug68": True})}))
        return 0
    print(json.dumps({"ready": True, **header}), flush=True)
    for line in sys.stdin:
        line = line.strip()
        if not line:
            continue
        print(json.dumps({"results": detector.run(json.loads(line))}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
