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
import mediapipe as mp  # noqa: E402

try:  # optional: the iBUG-convention points (brows) where dlib and its model are there
    import dlib  # noqa: E402
    import face_recognition_models  # noqa: E402
except ImportError:
    dlib = None


def face_oval():
    """MediaPipe's own list of the face-contour points (its drawing connections)."""
    edges = mp.solutions.face_mesh_connections.FACEMESH_FACE_OVAL
    return sorted({i for e in edges for i in e})


class Detector:
    def __init__(self):
        self.mesh = mp.solutions.face_mesh.FaceMesh(
            static_image_mode=True, max_num_faces=1, refine_landmarks=True, min_detection_confidence=0.3
        )
        self.faces = mp.solutions.face_detection.FaceDetection(model_selection=0, min_detection_confidence=0.3)
        self.ibug = None
        if dlib is not None:
            self.ibug = (dlib.get_frontal_face_detector(), dlib.shape_predictor(face_recognition_models.pose_predictor_model_location()))

    def ibug68(self, rgb):
        if self.ibug is None:
            return None
        boxes = self.ibug[0](rgb, 1)
        if len(boxes) == 0:
            return None
        box = max(boxes, key=lambda b: b.area())
        shape = self.ibug[1](rgb, box)
        # dlib's part coordinates are integer pixel indices: + 0.5 is the pixel's centre.
        return [[p.x + 0.5, p.y + 0.5] for p in shape.parts()]

    def detect(self, path, ibug68):
        bgr = cv2.imread(path, cv2.IMREAD_COLOR)
        if bgr is None:
            raise RuntimeError(f"{path}: not an image OpenCV can read")
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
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


def main(argv):
    header = {"mediapipe": mp.__version__, "face_oval": face_oval(), "dlib": dlib.__version__ if dlib is not None else None}
    detector = Detector()
    if argv:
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
