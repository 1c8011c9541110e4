"""Checks a voxkin BVH with two independent parsers (bvhio, pybvh).

Usage: check_bvh.py MOTION.bvh SIDECAR.json MM_PER_UNIT

Both parsers must read the file with the joint and frame counts of the
sidecar, and their world joint positions must match voxkin's own forward
kinematics (sidecar `joint_positions_mm`) within 0.1 mm in every frame.
Prints one 'N passed, N failed' line.
"""
import json
import sys

import numpy as np

path, sidecar_path, mm_per_unit = sys.argv[1], sys.argv[2], float(sys.argv[3])
sidecar = json.load(open(sidecar_path))
names = [j["name"] for j in sidecar["skeleton"]["joints"]]
frames = sidecar["frames"]
ref = np.array([[f["joint_positions_mm"][n] for n in names] for f in frames])  # (F, J, 3) mm
passed, failed = 0, 0


def check(label, ok, detail=""):
    global passed, failed
    if ok:
        passed += 1
    else:
        failed += 1
        print(f"FAIL {label}: {detail}")


# --- pybvh
import pybvh

b = pybvh.read_bvh_file(path, world_up="+y")
joint_nodes = [n for n in b.nodes if not n.is_end_site()]
check("pybvh joint count", len(joint_nodes) == len(names), f"{len(joint_nodes)} vs {len(names)}")
check("pybvh frame count", b.frame_count == len(frames), f"{b.frame_count} vs {len(frames)}")
pos = b.node_positions() * mm_per_unit  # (F, N, 3)
index = {n.name: i for i, n in enumerate(b.nodes)}
err = max(float(np.abs(pos[:, index[n], :] - ref[:, k, :]).max()) for k, n in enumerate(names))
check("pybvh world positions within 0.1 mm", err < 0.1, f"max error {err:.4f} mm")

# --- bvhio
import bvhio

root = bvhio.readAsHierarchy(path)
layout = root.layout()
by_name = {j.Name: j for (j, _, _) in layout}
check("bvhio joint count", all(n in by_name for n in names) and len(layout) >= len(names), f"{len(layout)} vs {len(names)}")
n_frames = len(root.Keyframes)
check("bvhio frame count", n_frames == len(frames), f"{n_frames} vs {len(frames)}")
worst = 0.0
for f in range(len(frames)):
    root.loadPose(f)
    for k, n in enumerate(names):
        p = np.array(list(by_name[n].PositionWorld)) * mm_per_unit
        worst = max(worst, float(np.abs(p - ref[f, k]).max()))
check("bvhio world positions within 0.1 mm", worst < 0.1, f"max error {worst:.4f} mm")

print(f"bvh parsers: {passed} passed, {failed} failed")
sys.exit(1 if failed else 0)
