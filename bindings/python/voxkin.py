"""voxkin from Python through the C ABI (ctypes, no other dependency).

The shared library is found from ``VOXKIN_LIB`` (a path to
``libvoxkin.so``), else next to this file, else in ``target/release`` of
the repository. Every call that fails raises :class:`VoxkinError` with the
library's message and status. Handles are freed when their Python object
is collected, or explicitly with ``close()`` / a ``with`` block.

    solver = Solver()
    seq = Sequence(fps=30.0)
    for path in plys:
        with Volume.read_ply(path) as vol:
            try:
                frame = solver.solve(vol)
            except VoxkinError:
                frame = None  # pushed as unsolved: interpolated and flagged
            seq.push(frame)
    seq.write_bvh("motion.bvh", mm_per_unit=10.0)
"""

import ctypes
import os
from pathlib import Path

# voxkin_status in voxkin.h.
OK, NULL_POINTER, INVALID_ARGUMENT, IO, SOLVE, BUFFER_TOO_SMALL, PANIC = range(7)
_STATUS = {
    OK: "ok",
    NULL_POINTER: "null pointer",
    INVALID_ARGUMENT: "invalid argument",
    IO: "i/o",
    SOLVE: "solve",
    BUFFER_TOO_SMALL: "buffer too small",
    PANIC: "internal error",
}


class VoxkinError(RuntimeError):
    """A failed voxkin call: ``status`` (int) and the library's message."""

    def __init__(self, status, message):
        super().__init__(f"{message} (status {status}: {_STATUS.get(status, '?')})")
        self.status = status
        self.message = message


def _find_library():
    env = os.environ.get("VOXKIN_LIB")
    here = Path(__file__).resolve().parent
    candidates = ([Path(env)] if env else []) + [
        here / "libvoxkin.so",
        here.parent.parent / "target" / "release" / "libvoxkin.so",
    ]
    for c in candidates:
        if c.is_file():
            return str(c)
    raise OSError(
        "libvoxkin.so not found: set VOXKIN_LIB or run `cargo build --release` "
        f"(looked in {', '.join(str(c) for c in candidates)})"
    )


_lib = ctypes.CDLL(_find_library())
_p = ctypes.c_void_p
_pp = ctypes.POINTER(ctypes.c_void_p)
_c = ctypes.c_char_p
_sz = ctypes.c_size_t
_d = ctypes.c_double

for name, args, res in [
    ("voxkin_last_error", [ctypes.c_char_p, _sz], _sz),
    ("voxkin_version", [], _c),
    ("voxkin_volume_from_points", [ctypes.POINTER(_d), _sz, _sz, _d, _pp], ctypes.c_int),
    ("voxkin_volume_read_ply", [_c, _d, _pp], ctypes.c_int),
    ("voxkin_volume_len", [_p], _sz),
    ("voxkin_volume_free", [_p], None),
    ("voxkin_solver_new", [_pp], ctypes.c_int),
    ("voxkin_solver_set_option", [_p, _c, _c], ctypes.c_int),
    ("voxkin_solver_solve", [_p, _p, _pp], ctypes.c_int),
    ("voxkin_solver_free", [_p], None),
    ("voxkin_frame_leaf_count", [_p], _sz),
    ("voxkin_frame_node_count", [_p], _sz),
    (
        "voxkin_frame_nodes",
        [_p, ctypes.POINTER(_d), ctypes.POINTER(ctypes.c_int64), _sz],
        ctypes.c_int,
    ),
    ("voxkin_frame_free", [_p], None),
    ("voxkin_sequence_new", [_d, _d, _pp], ctypes.c_int),
    ("voxkin_sequence_set_option", [_p, _c, _c], ctypes.c_int),
    ("voxkin_sequence_push", [_p, _p], ctypes.c_int),
    ("voxkin_sequence_frame_count", [_p], _sz),
    ("voxkin_sequence_write_bvh", [_p, _c, _d], ctypes.c_int),
    ("voxkin_sequence_free", [_p], None),
]:
    f = getattr(_lib, name)
    f.argtypes = args
    f.restype = res


def _check(status):
    if status != 0:
        n = _lib.voxkin_last_error(None, 0)
        buf = ctypes.create_string_buffer(n + 1)
        _lib.voxkin_last_error(buf, n + 1)
        raise VoxkinError(status, buf.value.decode("utf-8", "replace"))


def version():
    """The library version, e.g. ``"0.1.0"``."""
    return _lib.voxkin_version().decode()


class _Handle:
    _free = None
    _ptr = None  # also when a constructor failed before owning a handle

    def __init__(self, ptr):
        self._ptr = ptr

    def close(self):
        """Frees the handle now (later calls on it raise ValueError)."""
        if self._ptr:
            type(self)._free(self._ptr)
            self._ptr = None

    def _live(self):
        if not self._ptr:
            raise ValueError(f"{type(self).__name__} is closed")
        return self._ptr

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        self.close()


class Volume(_Handle):
    """The occupied voxels of one frame."""

    _free = _lib.voxkin_volume_free

    @classmethod
    def from_points(cls, points, voxel_size):
        """From a sequence of (x, y, z) voxel centres in mm."""
        flat = [float(c) for p in points for c in p[:3]]
        if len(flat) != 3 * len(points):
            raise ValueError("every point needs x, y and z")
        arr = (_d * len(flat))(*flat)
        out = _p()
        _check(_lib.voxkin_volume_from_points(arr, len(points), 3, voxel_size, ctypes.byref(out)))
        return cls(out)

    @classmethod
    def read_ply(cls, path, voxel_size=0.0):
        """From a PLY file; ``voxel_size`` 0 takes it from the file's header."""
        out = _p()
        _check(_lib.voxkin_volume_read_ply(os.fsencode(path), voxel_size, ctypes.byref(out)))
        return cls(out)

    def __len__(self):
        return _lib.voxkin_volume_len(self._live())


class Frame(_Handle):
    """One solved frame: skeleton curve and frame model."""

    _free = _lib.voxkin_frame_free

    @property
    def leaf_count(self):
        return _lib.voxkin_frame_leaf_count(self._live())

    def nodes(self):
        """The skeleton curve: a list of ((x, y, z), parent) with parent
        ``None`` for the root."""
        n = _lib.voxkin_frame_node_count(self._live())
        xyz = (_d * (3 * n))()
        parents = (ctypes.c_int64 * n)()
        _check(_lib.voxkin_frame_nodes(self._ptr, xyz, parents, n))
        return [
            ((xyz[3 * i], xyz[3 * i + 1], xyz[3 * i + 2]), None if parents[i] < 0 else parents[i])
            for i in range(n)
        ]


class _Configurable(_Handle):
    """A handle with a ``voxkin_*_set_option`` function."""

    _set = None

    def _configure(self, ptr, options):
        super().__init__(ptr)
        for k, v in options.items():
            self.set_option(k, v)

    def set_option(self, key, value):
        """Sets one option by name (see the ``_set_option`` function in
        voxkin.h); an invalid one raises and changes nothing."""
        _check(type(self)._set(self._live(), str(key).encode(), str(value).encode()))


class Solver(_Configurable):
    """The per-frame NSS solver (shareable across threads)."""

    _free = _lib.voxkin_solver_free
    _set = _lib.voxkin_solver_set_option

    def __init__(self, **options):
        out = _p()
        _check(_lib.voxkin_solver_new(ctypes.byref(out)))
        self._configure(out, options)

    def solve(self, volume):
        out = _p()
        _check(_lib.voxkin_solver_solve(self._live(), volume._live(), ctypes.byref(out)))
        return Frame(out)


class Sequence(_Configurable):
    """The sequence normaliser and motion (one thread at a time)."""

    _free = _lib.voxkin_sequence_free
    _set = _lib.voxkin_sequence_set_option

    def __init__(self, fps=30.0, cutoff_hz=6.0, **options):
        out = _p()
        _check(_lib.voxkin_sequence_new(fps, cutoff_hz or 0.0, ctypes.byref(out)))
        self._configure(out, options)

    def push(self, frame):
        """Appends a solved frame, or ``None`` for an unsolved one."""
        _check(_lib.voxkin_sequence_push(self._live(), frame._live() if frame else None))

    def __len__(self):
        return _lib.voxkin_sequence_frame_count(self._live())

    def write_bvh(self, path, mm_per_unit=1.0):
        """Runs passes 2 and 3 and writes the BVH atomically."""
        _check(_lib.voxkin_sequence_write_bvh(self._live(), os.fsencode(path), mm_per_unit))
