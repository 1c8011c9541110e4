"""CI check of the installed Python package (bindings/python) on CLI-made frames.

usage: check_binding.py OUT.bvh FRAME.ply...

Solves the frames through the binding, writes the BVH, reads it back and
checks the frame count and the error paths (a missing file, a bad option
value, an unknown option name, a closed handle).
"""
import sys
from pathlib import Path

import voxkin  # the installed package (pip install ./bindings/python)


def main():
    out, plys = sys.argv[1], sys.argv[2:]
    assert voxkin.version().count(".") == 2, voxkin.version()
    solver = voxkin.Solver(landmarks="auto")
    seq = voxkin.Sequence(fps=30.0, cutoff_hz=6.0, min_support=0.3)
    leaves = []
    for path in plys:
        with voxkin.Volume.read_ply(path) as vol:
            assert len(vol) > 0
            frame = solver.solve(vol)
            leaves.append(frame.leaf_count)
            xyz, parents = frame.nodes()
            assert xyz.shape == (len(parents), 3)
            assert parents[0] == -1 and all(0 <= p < len(parents) for p in parents[1:])
            seq.push(frame)
            frame.close()
    seq.push(None)  # an unsolved frame: interpolated
    assert len(seq) == len(plys) + 1
    seq.write_bvh(out, mm_per_unit=10.0)
    text = Path(out).read_text()
    frames = int(text.split("Frames:")[1].split()[0])
    assert frames == len(plys) + 1, frames

    # Error paths: each raises VoxkinError with the library's message.
    for call, status, words in [
        (lambda: voxkin.Volume.read_ply("/nonexistent/f.ply"), voxkin.Status.IO, "nonexistent"),
        (lambda: solver.set_option("shells", "1"), voxkin.Status.INVALID_ARGUMENT, "shells"),
        (lambda: seq.set_option("wobble", "1"), voxkin.Status.INVALID_ARGUMENT, "unknown option"),
        (lambda: voxkin.Volume.from_points([(0, 0, 0)], -1.0), voxkin.Status.INVALID_ARGUMENT, "voxel_size"),
        (
            lambda: solver.solve(voxkin.Volume.from_points([(0, 0, 0)], 20.0)),
            voxkin.Status.SOLVE,
            "voxels",
        ),
    ]:
        try:
            call()
        except voxkin.VoxkinError as e:
            assert e.status == status, (e.status, status, e)
            assert words in e.message, e.message
        else:
            raise AssertionError(f"expected a VoxkinError with {words!r}")
    solver.close()
    try:
        solver.solve(None)
    except ValueError:
        pass
    else:
        raise AssertionError("a closed solver must raise ValueError")
    print(f"python binding: {len(plys)} frames, leaves {leaves}, BVH with {frames} frames: ok")


if __name__ == "__main__":
    main()
