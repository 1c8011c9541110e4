"""CI check of the installed Python package (bindings/python) on CLI-made frames.

usage: check_binding.py OUT.bvh FRAME.ply...

Solves the frames through the binding and writes the BVH in mm (CI
compares it byte for byte with the C, C++ and Rust CLI runs on the same
frames), checks that an unsolved frame is interpolated, and the error
paths (a missing file, a bad option value, an unknown option name, a
closed handle).
"""
import sys
from pathlib import Path

import voxkin  # the installed package (pip install ./bindings/python)


def main():
    out, plys = sys.argv[1], sys.argv[2:]
    assert voxkin.version().count(".") == 2, voxkin.version()
    solver = voxkin.Solver(landmarks="auto")
    seq = voxkin.Sequence(fps=30.0, cutoff_hz=6.0, min_support=0.3)
    gap = voxkin.Sequence(fps=30.0)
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
            gap.push(frame)
            frame.close()
    seq.write_bvh(out, mm_per_unit=1.0)
    text = Path(out).read_text()
    assert int(text.split("Frames:")[1].split()[0]) == len(plys)
    gap.push(None)  # an unsolved frame: interpolated
    gap.finish()
    assert len(gap) == len(plys) + 1
    assert int(gap.bvh(10.0).split("Frames:")[1].split()[0]) == len(plys) + 1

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
    print(f"python binding: {len(plys)} frames, leaves {leaves}, BVH with {len(plys)} frames: ok")


if __name__ == "__main__":
    main()
