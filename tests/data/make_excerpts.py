#!/usr/bin/env python3
"""Rebuilds the excerpts in tests/data from ../shared/data (see README.md).

A motion excerpt is the file's bytes up to and including its first N frame
rows, with only the `Frames:` count changed; calibrations are copied as is.
"""
import pathlib, re, shutil, sys

here = pathlib.Path(__file__).resolve().parent
shared = here.parent.parent.parent / "shared" / "data"
if not shared.is_dir():
    sys.exit(f"{shared} not found")
MOTIONS = {"cmu_02_01_walk.bvh": 241, "cmu_131_03_hop.bvh": 30, "cmu_13_26_wave.bvh": 30, "cmu_16_36_run.bvh": 30}
for name, n in MOTIONS.items():
    data = (shared / "motions" / name).read_bytes()
    lines = data.splitlines(keepends=True)
    out, rows, in_motion = [], 0, False
    for line in lines:
        if in_motion:
            if not line.strip():
                continue
            if rows == n:
                break
            rows += 1
        elif re.match(rb"\s*Frames:", line):
            ending = line[len(line.rstrip(b"\r\n")):]
            line = b"Frames: %d" % n + ending
        elif re.match(rb"\s*Frame Time:", line):
            in_motion = True
        out.append(line)
    (here / "motions" / name).write_bytes(b"".join(out))
for rel in ["calib/pose2sim/Calib_scene.toml", "calib/easymocap/intri.yml", "calib/easymocap/extri.yml"]:
    shutil.copyfile(shared / rel, here / rel)
print("excerpts written")
