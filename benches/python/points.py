#!/usr/bin/env python3
"""Benchmark: the Python binding's cost of passing points, against the C call alone.

usage: points.py [--points N] [--repeats R]

Times ``voxkin.Volume.from_points`` (numpy (N, 3) float64 in, a volume
handle out, then closed) against ``voxkin_volume_from_points`` called
directly through ctypes with the array's pointer already taken, on the same
216,000 lattice points (a 60^3 block at 20 mm), interleaved, and prints
the medians and their ratio; also for a strided (N, 3) view of a wider
array, which the binding passes through its row stride without a copy.
Issue 11's bar: the binding costs no more than twice the C call.
"""
import argparse
import ctypes
import statistics
import time

import numpy as np

import voxkin
from voxkin import _lib  # the loaded library (same one the package calls)


def c_alone(ptr, n, stride):
    out = ctypes.c_void_p()
    st = _lib.voxkin_volume_from_points(ptr, n, stride, 20.0, ctypes.byref(out))
    assert st == 0, st
    _lib.voxkin_volume_free(out)


def binding(a):
    voxkin.Volume.from_points(a, 20.0).close()


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--points", type=int, default=216_000)
    ap.add_argument("--repeats", type=int, default=21)
    a = ap.parse_args()
    side = round(a.points ** (1 / 3))
    g = np.stack(np.meshgrid(*[np.arange(side) * 20.0] * 3, indexing="ij"), -1).reshape(-1, 3)
    wide = np.zeros((len(g), 5))
    wide[:, :3] = g
    view = wide[:, :3]  # row stride 40 bytes
    for name, arr, stride in [("contiguous", np.ascontiguousarray(g), 3), ("strided view", view, 5)]:
        ptr = arr.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
        tc, tb = [], []
        c_alone(ptr, len(arr), stride)
        binding(arr)  # warm both
        for _ in range(a.repeats):
            t0 = time.perf_counter()
            c_alone(ptr, len(arr), stride)
            t1 = time.perf_counter()
            binding(arr)
            t2 = time.perf_counter()
            tc.append(t1 - t0)
            tb.append(t2 - t1)
        mc, mb = statistics.median(tc), statistics.median(tb)
        print(
            f"{name}: {len(arr)} points: C call {1e3 * mc:.2f} ms, binding {1e3 * mb:.2f} ms "
            f"(medians of {a.repeats}), ratio {mb / mc:.2f}"
        )


if __name__ == "__main__":
    main()
