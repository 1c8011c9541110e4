"""Real-capture report (issue 10): `voxkin capture` on the Pose2Sim demo.

The four synchronised videos of `../shared/data/multiview/pose2sim_demo_singleperson`
are segmented by an independent person segmenter (MediaPipe's legacy pose
solution with `enable_segmentation`; a test dependency only, never one of
the library), the masks carved and solved with the default options, and the
BVH compared with the keypoints MediaPipe finds in the same views,
triangulated (DLT on undistorted points, views with visibility >= 0.5; of
those, the most views, at least three, that agree within 30 px: one view
tracking something else would otherwise drag the point off):

- leaves: the BVH's End Site count (a person has 5);
- end effectors: per frame, the distance from each triangulated finger tip
  and toe (and, for reference, wrist and ankle) to the nearest End Site, in
  voxels; the median and mean over frames; and the tips matched one to one
  to distinct End Sites (extra End Sites cannot stand in for a missed limb);
- bones inside the silhouettes: the share of the BVH's bone length (sampled
  every 10 mm) that projects inside the mask in every camera.

Needs `pip install mediapipe==0.10.14` (brings OpenCV) and a release build
(`cargo build --release`). Usage:

    python3 tests/python/pose2sim_capture_report.py [WORKDIR] [--voxel MM] [--frames N]
        [--reuse-masks] [--bounds X0,Y0,Z0,X1,Y1,Z1] [-- CAPTURE OPTIONS]

The capture volume is the keypoints' bounding box with 0.5 m to spare (the
floor at z = 0); the world is the calibration's (Z up, so `--up z`).
"""

import argparse
import itertools
import json
import math
import os
import subprocess
import sys
import tomllib

import cv2
import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(os.path.dirname(HERE))
DATA = os.path.join(REPO, "..", "shared", "data", "multiview", "pose2sim_demo_singleperson")
# MediaPipe pose landmarks: wrists, index fingers, ankles and toes (foot
# index), left and right. A limb's End Site sits at the end of its voxels:
# the hand's and the foot's tips, so the fingers and toes are the ones to
# compare; wrists and ankles are printed too.
KEYPOINTS = {"l_wrist": 15, "r_wrist": 16, "l_index": 19, "r_index": 20,
             "l_ankle": 27, "r_ankle": 28, "l_toe": 31, "r_toe": 32}
ENDS = ("l_index", "r_index", "l_toe", "r_toe")


def load_cameras(path):
    with open(path, "rb") as f:
        doc = tomllib.load(f)
    cams = []
    for key, c in doc.items():
        if key == "metadata":
            continue
        k = np.array(c["matrix"], float)
        dist = np.array(c["distortions"], float)
        r, _ = cv2.Rodrigues(np.array(c["rotation"], float))
        t = np.array(c["translation"], float) * 1000.0
        w, h = (int(round(x)) for x in c["size"])
        cams.append({"name": c["name"], "K": k, "dist": dist, "R": r, "t": t, "size": (w, h)})
    return cams


def segment(cams, workdir, frames):
    """Masks (DIR/<camera>/<frame>.png, padded to the calibrated size) and
    2-D keypoints (pixels, visibility) per camera and frame."""
    import mediapipe as mp

    masks_dir = os.path.join(workdir, "masks")
    keypoints = []
    for ci, cam in enumerate(cams):
        video = os.path.join(DATA, "videos", "cam%02d.mp4" % (ci + 1))
        cap = cv2.VideoCapture(video)
        out = os.path.join(masks_dir, cam["name"])
        os.makedirs(out, exist_ok=True)
        per_frame = []
        with mp.solutions.pose.Pose(
            static_image_mode=False, model_complexity=1, enable_segmentation=True
        ) as pose:
            for t in range(frames):
                ok, img = cap.read()
                if not ok:
                    raise SystemExit(f"{video}: only {t} frames")
                h, w = img.shape[:2]
                res = pose.process(cv2.cvtColor(img, cv2.COLOR_BGR2RGB))
                mask = np.zeros((cam["size"][1], cam["size"][0]), np.uint8)
                if res.segmentation_mask is not None:
                    mask[:h, :w] = (res.segmentation_mask > 0.5).astype(np.uint8) * 255
                cv2.imwrite(os.path.join(out, "%04d.png" % t), mask)
                kp = {}
                if res.pose_landmarks is not None:
                    for name, i in KEYPOINTS.items():
                        lm = res.pose_landmarks.landmark[i]
                        kp[name] = (lm.x * w, lm.y * h, lm.visibility)
                per_frame.append(kp)
        keypoints.append(per_frame)
    return masks_dir, keypoints


# A keypoint's views must agree within this (pixels, on 1088 x 1920 images)
# to be triangulated: MediaPipe's video-mode tracker sometimes follows
# something else in one view for dozens of frames (cam02, frames 41-73 of
# the demo: keypoints 270 px median from the other views' point), which a
# plain least-squares DLT through every view turns into a point half a
# metre off. On frames where the four views agree, the worst view of a
# point is 12 px off (median; 21 px at the 90th percentile).
AGREE_PX = 30.0


def dlt(cams, views):
    """Linear (DLT) triangulation of (camera index, (u, v, ...)) views."""
    rows = []
    for ci, (u, v, *_) in views:
        cam = cams[ci]
        n = cv2.undistortPoints(np.array([[[u, v]]], float), cam["K"], cam["dist"])[0, 0]
        p = np.hstack([cam["R"], cam["t"][:, None]])
        rows.append(n[0] * p[2] - p[0])
        rows.append(n[1] * p[2] - p[1])
    _, _, vt = np.linalg.svd(np.array(rows))
    x = vt[-1]
    return x[:3] / x[3]


def reprojection(cams, ci, x, uv):
    cam = cams[ci]
    p, _ = cv2.projectPoints(x[None], cv2.Rodrigues(cam["R"])[0], cam["t"], cam["K"], cam["dist"])
    return float(np.linalg.norm(p[0, 0] - np.array(uv[:2])))


def triangulate(cams, views):
    """The point seen by the most views (at least three, visibility 0.5 or
    more) that agree: every one of them within AGREE_PX of its projection
    (of equally many, the one with the smallest worst error); None when no
    three views agree."""
    good = [(ci, kp) for ci, kp in views if kp[2] >= 0.5]
    for k in range(len(good), 2, -1):
        best = None
        for sub in itertools.combinations(good, k):
            x = dlt(cams, sub)
            worst = max(reprojection(cams, ci, x, kp) for ci, kp in sub)
            if worst <= AGREE_PX and (best is None or worst < best[0]):
                best = (worst, x)
        if best is not None:
            return best[1]
    return None


def read_bvh(path):
    """Joints (name, parent, offset, channels, end offset) and frames."""
    tokens = open(path).read().split()
    joints, stack, i = [], [], 0
    while tokens[i] != "MOTION":
        tok = tokens[i]
        if tok in ("ROOT", "JOINT"):
            joints.append({"name": tokens[i + 1], "parent": stack[-1] if stack else None,
                           "end": None, "channels": []})
            i += 2
        elif tok == "End":
            i += 2
            assert tokens[i] == "{" and tokens[i + 1] == "OFFSET"
            joints[stack[-1]]["end"] = np.array([float(x) for x in tokens[i + 2:i + 5]])
            i += 6
        elif tok == "{":
            stack.append(len(joints) - 1)
            i += 1
        elif tok == "}":
            stack.pop()
            i += 1
        elif tok == "OFFSET":
            joints[stack[-1]]["offset"] = np.array([float(x) for x in tokens[i + 1:i + 4]])
            i += 4
        elif tok == "CHANNELS":
            n = int(tokens[i + 1])
            joints[stack[-1]]["channels"] = tokens[i + 2:i + 2 + n]
            i += 2 + n
        else:
            i += 1
    n_frames = int(tokens[i + 2])
    values = np.array([float(x) for x in tokens[i + 6:]]).reshape(n_frames, -1)
    return joints, values


def rot(axis, deg):
    a = math.radians(deg)
    c, s = math.cos(a), math.sin(a)
    return {"X": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
            "Y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
            "Z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])}[axis]


def forward(joints, row, unit_mm):
    """World positions (mm) of joints and End Sites for one frame."""
    pos, rots, ends, k = [], [], [], 0
    for j in joints:
        local_t = j["offset"].copy()
        r = np.eye(3)
        for ch in j["channels"]:
            v = row[k]
            k += 1
            if ch.endswith("position"):
                local_t["XYZ".index(ch[0])] = v
            else:
                r = r @ rot(ch[0], v)
        if j["parent"] is None:
            p, rw = local_t * unit_mm, r
        else:
            q = j["parent"]
            p = pos[q] + rots[q] @ (local_t * unit_mm)
            rw = rots[q] @ r
        pos.append(p)
        rots.append(rw)
        ends.append(None if j["end"] is None else p + rw @ (j["end"] * unit_mm))
    return pos, ends


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("workdir", nargs="?", default="/tmp/voxkin_pose2sim")
    ap.add_argument("--voxel", type=float, default=20.0)
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--bounds", help="capture volume x0,y0,z0,x1,y1,z1 (mm) instead of the keypoints' box")
    ap.add_argument("--reuse-masks", action="store_true",
                    help="reuse WORKDIR's masks and keypoints from an earlier run")
    argv = sys.argv[1:]
    extra = argv[argv.index("--") + 1:] if "--" in argv else []
    args = ap.parse_args(argv[:argv.index("--")] if "--" in argv else argv)
    args.capture_args = extra
    if not os.path.isdir(DATA):
        print(f"skipped: {DATA} not found")
        return 0
    os.makedirs(args.workdir, exist_ok=True)
    calib = os.path.join(DATA, "calibration", "Calib_scene.toml")
    cams = load_cameras(calib)
    kp_path = os.path.join(args.workdir, "keypoints.json")
    if args.reuse_masks and os.path.exists(kp_path):
        masks_dir = os.path.join(args.workdir, "masks")
        keypoints = json.load(open(kp_path))
    else:
        masks_dir, keypoints = segment(cams, args.workdir, args.frames)
        json.dump(keypoints, open(kp_path, "w"))
    truth = []  # per frame: name -> world point (mm, Z up)
    for t in range(args.frames):
        pts = {}
        for name in KEYPOINTS:
            views = [(ci, keypoints[ci][t][name]) for ci in range(len(cams)) if name in keypoints[ci][t]]
            x = triangulate(cams, views)
            if x is not None:
                pts[name] = x
        truth.append(pts)
    # The keypoints' own check: reprojection error (px) of the views used.
    reproj = []
    for t in range(args.frames):
        for name, x in truth[t].items():
            for ci, cam in enumerate(cams):
                kp = keypoints[ci][t].get(name)
                if kp is None or kp[2] < 0.5:
                    continue
                uv, _ = cv2.projectPoints(x[None], cv2.Rodrigues(cam["R"])[0], cam["t"], cam["K"], cam["dist"])
                reproj.append(np.linalg.norm(uv[0, 0] - np.array(kp[:2])))
    print(f"keypoints: {sum(len(f) for f in truth)} triangulated, reprojection error median {np.median(reproj):.1f} px")
    allp = np.array([p for f in truth for p in f.values()])
    lo, hi = allp.min(0) - 500.0, allp.max(0) + 500.0
    lo[2] = 0.0
    hi[2] = max(hi[2], 2000.0)
    bounds = args.bounds or ",".join("%.0f" % v for v in list(lo) + list(hi))
    exe = os.path.join(REPO, "target", "release", "voxkin")
    bvh = os.path.join(args.workdir, "capture.bvh")
    cmd = [exe, "capture", "--calib", calib, "--masks", masks_dir, "--bounds", bounds,
           "--voxel-size", str(args.voxel), "--fps", "60", "--up", "z", "--out", bvh, "--quiet"] + args.capture_args
    print(" ".join(cmd))
    subprocess.run(cmd, check=True)
    joints, values = read_bvh(bvh)
    # This script's forward kinematics against voxkin's own (the sidecar).
    sidecar = json.load(open(os.path.splitext(bvh)[0] + ".json"))
    worst = max(
        np.linalg.norm(forward(joints, values[t], 1000.0)[0][i] - np.array(f["joint_positions_mm"][j["name"]]))
        for t, f in enumerate(sidecar["frames"]) for i, j in enumerate(joints))
    if worst > 1.0:
        raise SystemExit(f"forward kinematics disagree with the sidecar by {worst:.1f} mm")
    leaves = sum(1 for j in joints if j["end"] is not None)
    # BVH world is Y-up in metres: back to the calibration's Z-up mm.
    def to_z_up(p):
        return np.array([p[0], -p[2], p[1]])
    errors = {name: [] for name in KEYPOINTS}
    # The same with each tip matched to an End Site of its own (the
    # assignment of the four tips to distinct End Sites with the least
    # summed distance): extra End Sites cannot stand in for a missed limb.
    matched = []
    inside, total = 0, 0
    masks = {}
    for t in range(min(args.frames, len(values))):
        pos, ends = forward(joints, values[t], 1000.0)
        pos = [to_z_up(p) for p in pos]
        ends = [to_z_up(e) for e in ends if e is not None]
        for name, x in truth[t].items():
            errors[name].append(min(np.linalg.norm(e - x) for e in ends) / args.voxel)
        tips = [truth[t][n] for n in ENDS if n in truth[t]]
        if tips and len(ends) >= len(tips):
            best = min(
                (sum(np.linalg.norm(ends[k] - x) for k, x in zip(perm, tips)), perm)
                for perm in itertools.permutations(range(len(ends)), len(tips)))
            matched.extend(np.linalg.norm(ends[k] - x) / args.voxel for k, x in zip(best[1], tips))
        # Bones: joint to child joint, and joint to End Site.
        segs = [(pos[j["parent"]], pos[i]) for i, j in enumerate(joints) if j["parent"] is not None]
        k = 0
        for i, j in enumerate(joints):
            if j["end"] is not None:
                segs.append((pos[i], ends[k]))
                k += 1
        for ci, cam in enumerate(cams):
            masks[ci] = cv2.imread(os.path.join(masks_dir, cam["name"], "%04d.png" % t), 0)
        for a, b in segs:
            n = max(1, int(np.linalg.norm(b - a) / 10.0))
            for s in range(n):
                x = a + (b - a) * (s + 0.5) / n
                total += 1
                ok = True
                for ci, cam in enumerate(cams):
                    uv, _ = cv2.projectPoints(x[None], cv2.Rodrigues(cam["R"])[0], cam["t"], cam["K"], cam["dist"])
                    u, v = uv[0, 0]
                    m = masks[ci]
                    if not (0 <= int(v) < m.shape[0] and 0 <= int(u) < m.shape[1] and m[int(v), int(u)] > 127):
                        ok = False
                        break
                inside += ok
    print(f"frames {len(values)}, joints {len(joints)}, leaves {leaves} (a person has 5)")
    for name, e in errors.items():
        if e:
            print(f"  {name}: median {np.median(e):.2f} voxels, mean {np.mean(e):.2f} ({len(e)} frames)")
    allerr = [x for n in ENDS for x in errors[n]]
    print(f"  hands and feet (finger and toe tips): median {np.median(allerr):.2f} voxels, mean {np.mean(allerr):.2f}")
    if matched:
        print(f"  the same, one End Site per tip: median {np.median(matched):.2f} voxels, mean {np.mean(matched):.2f}")
    print(f"  bone length inside every silhouette: {100.0 * inside / max(total, 1):.1f}%")
    return 0


if __name__ == "__main__":
    sys.exit(main())
