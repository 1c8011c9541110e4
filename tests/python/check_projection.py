"""Checks voxkin's camera projection against OpenCV's cv2.projectPoints.

Usage: check_projection.py VOXKIN_BINARY SHARED_DATA_DIR

For every real calibration file in shared/data/calib, points in front of
every camera are projected by OpenCV (from the file, read with tomllib or
cv2.FileStorage) and by `voxkin calib show --project --json`; pixel
coordinates must agree within 1e-6 px. Prints one 'N passed, N failed' line.
"""
import json
import subprocess
import sys
import tomllib
from pathlib import Path

import cv2
import numpy as np

voxkin, data = sys.argv[1], Path(sys.argv[2])
passed, failed = 0, 0


def cameras_toml(path):
    doc = tomllib.loads(path.read_text())
    for key, cam in doc.items():
        if key == "metadata" or "matrix" not in cam:
            continue
        yield (cam.get("name", key), np.array(cam["matrix"], float), np.array(cam["distortions"], float),
               np.array(cam["rotation"], float), np.array(cam["translation"], float))


def cameras_easymocap(folder):
    intri = cv2.FileStorage(str(folder / "intri.yml"), cv2.FILE_STORAGE_READ)
    extri = cv2.FileStorage(str(folder / "extri.yml"), cv2.FILE_STORAGE_READ)
    names_node = intri.getNode("names")
    names = [names_node.at(i).string() for i in range(names_node.size())]
    for n in names:
        yield (n, intri.getNode(f"K_{n}").mat(), intri.getNode(f"dist_{n}").mat().ravel(),
               extri.getNode(f"R_{n}").mat().ravel(), extri.getNode(f"T_{n}").mat().ravel())


files = [
    ("anipose/calibration.toml", cameras_toml, 1.0),
    ("pose2sim/Calib_scene.toml", cameras_toml, 1000.0),
    ("freemocap/freemocap_test_data_camera_calibration.toml", cameras_toml, 1.0),
    ("easymocap/intri.yml", None, 1000.0),
]
for rel, reader, mm in files:
    path = data / "calib" / rel
    cams = list(cameras_easymocap(path.parent) if reader is None else reader(path))
    centres = [(-cv2.Rodrigues(r)[0].T @ t) for (_, _, _, r, t) in cams]
    middle = np.mean(centres, axis=0)
    pts = []
    for (name, K, d, r, t), c in zip(cams, centres):
        R = cv2.Rodrigues(r)[0]
        view = R[2]
        depth = max(np.linalg.norm(middle - c), 1.0) * 0.7
        for dx, dy, s in [(0, 0, 1.0), (0.2, -0.1, 0.8), (-0.25, 0.15, 1.2), (0.1, 0.3, 1.0)]:
            pts.append(c + depth * s * (view + dx * R[0] + dy * R[1]))
    pts = np.array(pts)
    args = [voxkin, "calib", "show", str(path), "--json"] + [f"--project={float(p[0]*mm)!r},{float(p[1]*mm)!r},{float(p[2]*mm)!r}" for p in pts]
    out = json.loads(subprocess.run(args, check=True, capture_output=True, text=True).stdout)
    worst, compared = 0.0, 0
    for (name, K, d, r, t), vc in zip(cams, out["cameras"]):
        cv_uv, _ = cv2.projectPoints(pts.reshape(-1, 1, 3), r, t, K, d)
        cam_z = (cv2.Rodrigues(r)[0] @ pts.T).T[:, 2] + t[2]
        for k, uv in enumerate(vc["projections"]):
            if cam_z[k] <= 0:
                ok = uv is None
                passed, failed = passed + ok, failed + (not ok)
                continue
            if uv is None:
                failed += 1
                print(f"FAIL {rel} {name}: point {k} not projected")
                continue
            e = float(np.abs(np.array(uv) - cv_uv[k, 0]).max())
            worst, compared = max(worst, e), compared + 1
    ok = worst < 1e-6 and compared >= 4 * len(cams)
    passed, failed = passed + ok, failed + (not ok)
    print(f"{rel}: {len(cams)} cameras, {compared} projections, worst |voxkin - OpenCV| = {worst:.2e} px")
print(f"projection vs OpenCV: {passed} passed, {failed} failed")
sys.exit(1 if failed else 0)
