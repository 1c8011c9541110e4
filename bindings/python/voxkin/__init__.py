"""voxkin from Python: the C ABI (``voxkin.h``) through ctypes, with numpy
arrays in and out.

The shared library ships inside the package (``pip install
./bindings/python`` builds it); ``VOXKIN_LIB`` (a path to
``libvoxkin.so``) overrides it, and a checkout's ``target/release`` is the
fallback. Every failed call raises :class:`VoxkinError` with the library's
status and message. Handles are freed when their Python object is
collected, or at once with ``close()`` or a ``with`` block.

Arrays are passed without per-element copies: points are ``(N, 3)``
``float64`` (any row stride), masks 2-D ``uint8`` with any row stride (an
OpenCV grey image as it is), and results come back as numpy arrays.

    rig = voxkin.Rig.load("calib.toml")
    carver = voxkin.Carver(rig, bounds=(-1000, -1000, 0, 1000, 1000, 2000), voxel_size=20)
    solver = voxkin.Solver()
    seq = voxkin.Sequence(fps=60.0, up="z")
    for masks in frames:                     # one 2-D uint8 array per camera, rig order
        with carver.carve(masks) as vol:
            try:
                frame = solver.solve(vol)
            except voxkin.VoxkinError:
                frame = None                 # unsolved: interpolated and flagged
            seq.push(frame)
    seq.finish()
    xyz, wxyz = seq.poses()                  # (frames, joints, 3), (frames, joints, 4)
    seq.write_bvh("motion.bvh", mm_per_unit=1000.0)
"""

from __future__ import annotations

import ctypes
import enum
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, List, Optional, Sequence as _Seq, Tuple, Union

import numpy as np

__all__ = [
    "Status",
    "VoxkinError",
    "version",
    "set_memory_limit",
    "Volume",
    "Frame",
    "Solver",
    "Sequence",
    "Camera",
    "Rig",
    "Carver",
    "Tracker",
    "TrackQuality",
    "OptionInfo",
    "options",
]

PathLike = Union[str, "os.PathLike[str]"]


class Status(enum.IntEnum):
    """``voxkin_status`` of voxkin.h."""

    OK = 0
    NULL_POINTER = 1
    INVALID_ARGUMENT = 2
    IO = 3
    SOLVE = 4
    BUFFER_TOO_SMALL = 5
    PANIC = 6
    CANCELLED = 7


class VoxkinError(RuntimeError):
    """A failed voxkin call: ``status`` (:class:`Status`) and ``message``,
    the library's own text."""

    def __init__(self, status: int, message: str):
        try:
            status = Status(status)
            label = status.name.lower().replace("_", " ")
        except ValueError:
            label = "unknown status"
        super().__init__(f"{message} (status {int(status)}: {label})")
        self.status = status
        self.message = message


def _find_library() -> str:
    env = os.environ.get("VOXKIN_LIB")
    here = Path(__file__).resolve().parent
    candidates = ([Path(env)] if env else []) + [
        here / "libvoxkin.so",
        here.parents[2] / "target" / "release" / "libvoxkin.so",
    ]
    for c in candidates:
        if c.is_file():
            return str(c)
    raise OSError(
        "libvoxkin.so not found: install the package (pip install ./bindings/python), "
        "set VOXKIN_LIB or run `cargo build --release` "
        f"(looked in {', '.join(str(c) for c in candidates)})"
    )


_lib = ctypes.CDLL(_find_library())
_p = ctypes.c_void_p
_pp = ctypes.POINTER(ctypes.c_void_p)
_c = ctypes.c_char_p
_sz = ctypes.c_size_t
_psz = ctypes.POINTER(ctypes.c_size_t)
_d = ctypes.c_double
_pd = ctypes.POINTER(ctypes.c_double)
_pi64 = ctypes.POINTER(ctypes.c_int64)
_i = ctypes.c_int


class _Mask(ctypes.Structure):
    _fields_ = [
        ("data", ctypes.POINTER(ctypes.c_uint8)),
        ("width", _sz),
        ("height", _sz),
        ("stride", _sz),
    ]


class _Camera(ctypes.Structure):
    _fields_ = [
        ("name", _c),
        ("width", ctypes.c_uint32),
        ("height", ctypes.c_uint32),
        ("k", _d * 9),
        ("dist", _d * 5),
        ("r", _d * 9),
        ("rvec", _d * 3),
        ("use_rvec", ctypes.c_int32),
        ("t", _d * 3),
        ("mm_per_unit", _d),
    ]


class _TrackQuality(ctypes.Structure):
    _fields_ = [("cost", _d), ("coverage", _d), ("restarted", ctypes.c_int32), ("predicted", ctypes.c_int32)]


# voxkin_progress_fn: (user_data, stage, done, total) -> non-zero to cancel.
_PROGRESS = ctypes.CFUNCTYPE(ctypes.c_int32, _p, _c, _sz, _sz)

# Every entry point of voxkin.h: (name, argument types, result type).
_SIGNATURES = [
    ("voxkin_set_memory_limit", [ctypes.c_uint64], _i),
    ("voxkin_last_error", [_c, _sz], _sz),
    ("voxkin_version", [], _c),
    ("voxkin_volume_from_points", [_pd, _sz, _sz, _d, _pp], _i),
    ("voxkin_volume_read_ply", [_c, _d, _pp], _i),
    ("voxkin_volume_set_viewpoints", [_p, _pd, _sz], _i),
    ("voxkin_volume_viewpoint_count", [_p], _sz),
    ("voxkin_volume_len", [_p], _sz),
    ("voxkin_volume_centres", [_p, _pd, _sz, _psz], _i),
    ("voxkin_volume_free", [_p], None),
    ("voxkin_solver_new", [_pp], _i),
    ("voxkin_solver_set_option", [_p, _c, _c], _i),
    ("voxkin_solver_get_option", [_p, _c, _c, _sz, _psz], _i),
    ("voxkin_solver_solve", [_p, _p, _pp], _i),
    ("voxkin_solver_free", [_p], None),
    ("voxkin_frame_leaf_count", [_p], _sz),
    ("voxkin_frame_node_count", [_p], _sz),
    ("voxkin_frame_nodes", [_p, _pd, _pi64, _sz], _i),
    ("voxkin_frame_serialize", [_p, _c, _sz, _psz], _i),
    ("voxkin_frame_deserialize", [_c, _sz, _pp], _i),
    ("voxkin_frame_free", [_p], None),
    ("voxkin_sequence_new", [_d, _d, _pp], _i),
    ("voxkin_sequence_set_option", [_p, _c, _c], _i),
    ("voxkin_sequence_get_option", [_p, _c, _c, _sz, _psz], _i),
    ("voxkin_sequence_push", [_p, _p], _i),
    ("voxkin_sequence_frame_count", [_p], _sz),
    ("voxkin_sequence_write_bvh", [_p, _c, _d], _i),
    ("voxkin_sequence_write_model", [_p, _c], _i),
    ("voxkin_sequence_finish", [_p], _i),
    ("voxkin_sequence_bvh", [_p, _d, _c, _sz, _psz], _i),
    ("voxkin_sequence_joint_count", [_p], _sz),
    ("voxkin_sequence_joint_name", [_p, _sz, _c, _sz, _psz], _i),
    ("voxkin_sequence_joint_parents", [_p, _pi64, _sz], _i),
    ("voxkin_sequence_pose", [_p, _sz, _pd, _pd, _sz], _i),
    ("voxkin_sequence_sidecar", [_p, _d, _c, _sz, _psz], _i),
    ("voxkin_sequence_write_sidecar", [_p, _c, _d], _i),
    ("voxkin_sequence_set_progress", [_p, _PROGRESS, _p], _i),
    ("voxkin_sequence_free", [_p], None),
    ("voxkin_rig_load", [_c, _d, _pp], _i),
    ("voxkin_rig_new", [ctypes.POINTER(_Camera), _sz, _pp], _i),
    ("voxkin_rig_camera_name", [_p, _sz, _c, _sz, _psz], _i),
    ("voxkin_rig_camera_count", [_p], _sz),
    ("voxkin_rig_camera_size", [_p, _sz, ctypes.POINTER(ctypes.c_uint32), ctypes.POINTER(ctypes.c_uint32)], _i),
    ("voxkin_rig_free", [_p], None),
    ("voxkin_carver_new", [_p, _pd, _d, ctypes.c_uint32, ctypes.c_uint8, _pp], _i),
    ("voxkin_carver_carve", [_p, ctypes.POINTER(_Mask), _sz, _pp], _i),
    ("voxkin_carver_set_option", [_p, _c, _c], _i),
    ("voxkin_carver_get_option", [_p, _c, _c, _sz, _psz], _i),
    ("voxkin_carver_free", [_p], None),
    ("voxkin_tracker_new", [_c, _pp], _i),
    ("voxkin_tracker_set_option", [_p, _c, _c], _i),
    ("voxkin_tracker_get_option", [_p, _c, _c, _sz, _psz], _i),
    ("voxkin_options_describe", [_c, _c, _sz, _psz], _i),
    ("voxkin_tracker_track", [_p, _p, _pd, _pd, _sz, ctypes.POINTER(_TrackQuality)], _i),
    ("voxkin_tracker_track_masks", [_p, _p, ctypes.POINTER(_Mask), _sz, _pd, _pd, _sz, ctypes.POINTER(_TrackQuality)], _i),
    ("voxkin_tracker_reset", [_p], _i),
    ("voxkin_tracker_joint_count", [_p], _sz),
    ("voxkin_tracker_joint_name", [_p, _sz, _c, _sz, _psz], _i),
    ("voxkin_tracker_joint_parents", [_p, _pi64, _sz], _i),
    ("voxkin_tracker_free", [_p], None),
]

for _name, _args, _res in _SIGNATURES:
    _f = getattr(_lib, _name)
    _f.argtypes = _args
    _f.restype = _res


def _check(status: int) -> None:
    if status != 0:
        n = _lib.voxkin_last_error(None, 0)
        buf = ctypes.create_string_buffer(n + 1)
        _lib.voxkin_last_error(buf, n + 1)
        raise VoxkinError(status, buf.value.decode("utf-8", "replace"))


def _copy_out(fn, *args) -> str:
    """Text by the C ABI's copy-out rule: ask for the length, then copy."""
    needed = _sz(0)
    _check(fn(*args, None, 0, ctypes.byref(needed)))
    buf = ctypes.create_string_buffer(needed.value + 1)
    _check(fn(*args, buf, needed.value + 1, ctypes.byref(needed)))
    return buf.value.decode("utf-8")


@dataclass(frozen=True)
class OptionInfo:
    """One option of a handle's table (``voxkin_options_describe``)."""

    key: str
    values: str
    default: str
    help: str


def options(table: str) -> List[OptionInfo]:
    """The options of one table ("solver", "sequence", "carver" or
    "tracker"): the keys :meth:`set_option` and the keyword arguments of
    :class:`Solver`, :class:`Sequence`, :class:`Carver` and
    :class:`Tracker` take, the same table the C ABI and the command line's
    flags are made from."""
    text = _copy_out(_lib.voxkin_options_describe, str(table).encode())
    return [OptionInfo(**row) for row in json.loads(text)]


def _ptr(a: np.ndarray, ctype):
    return a.ctypes.data_as(ctypes.POINTER(ctype))


def version() -> str:
    """The library version, e.g. ``"0.1.0"``."""
    return _lib.voxkin_version().decode()


def set_memory_limit(nbytes: int) -> None:
    """Process-wide limit of one call's estimated allocation (bytes > 0)."""
    if not isinstance(nbytes, int) or nbytes <= 0 or nbytes >= 1 << 64:
        raise ValueError(f"the memory limit must be a positive byte count, got {nbytes!r}")
    _check(_lib.voxkin_set_memory_limit(nbytes))


def _points(points, what: str = "points") -> np.ndarray:
    """``(N, 3)`` float64 with a row stride in whole doubles and unit
    column stride, not copied when it already is one."""
    a = np.asarray(points)
    if a.ndim != 2 or a.shape[1] != 3:
        hint = " (transposed? pass points.T)" if a.ndim == 2 and a.shape[0] == 3 else ""
        raise ValueError(f"{what} must be an (N, 3) array, got shape {a.shape}{hint}")
    if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
        raise ValueError(f"{what} must be numbers, got dtype {a.dtype}")
    if a.dtype != np.float64:
        a = a.astype(np.float64)
    if a.strides[1] != 8 or a.strides[0] % 8 != 0 or a.strides[0] < 24:
        a = np.ascontiguousarray(a)
    return a


def _mask(m, index: int) -> _Mask:
    a = np.asarray(m)
    if a.ndim != 2:
        raise ValueError(
            f"mask {index} must be a 2-D uint8 array (height, width), got shape {a.shape}"
        )
    if a.dtype != np.uint8:
        raise ValueError(f"mask {index} must be uint8, got dtype {a.dtype}")
    if a.strides[1] != 1 or a.strides[0] < a.shape[1]:
        a = np.ascontiguousarray(a)
    mask = _Mask(_ptr(a, ctypes.c_uint8), a.shape[1], a.shape[0], a.strides[0])
    mask._keep = a  # the array outlives the struct
    return mask


class _Handle:
    _free = None
    _ptr = None  # also when a constructor failed before owning a handle

    def __init__(self, ptr: ctypes.c_void_p):
        self._ptr = ptr

    def close(self) -> None:
        """Frees the handle now (later calls on it raise ValueError)."""
        if self._ptr:
            type(self)._free(self._ptr)
            self._ptr = None

    def _live(self) -> ctypes.c_void_p:
        if not self._ptr:
            raise ValueError(f"{type(self).__name__} is closed")
        return self._ptr

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        self.close()


class _Configurable(_Handle):
    """A handle with a ``voxkin_*_set_option`` function."""

    _set = None
    _get = None
    _table = ""

    def _configure(self, ptr, options) -> None:
        super().__init__(ptr)
        for k, v in options.items():
            self.set_option(k, v)

    def get_option(self, key: str) -> str:
        """An option's current value, as text :meth:`set_option` accepts."""
        return _copy_out(type(self)._get, self._live(), str(key).encode())

    @classmethod
    def options(cls) -> List[OptionInfo]:
        """This handle's option table (keys, values, defaults, help)."""
        return options(cls._table)

    def set_option(self, key: str, value) -> None:
        """Sets one option by name (see the ``_set_option`` function in
        voxkin.h); an invalid one raises and changes nothing. Booleans
        become "on"/"off"."""
        if isinstance(value, bool):
            value = "on" if value else "off"
        _check(type(self)._set(self._live(), str(key).encode(), str(value).encode()))


class Volume(_Handle):
    """The occupied voxels of one frame."""

    _free = _lib.voxkin_volume_free

    @classmethod
    def from_points(cls, points, voxel_size: float) -> "Volume":
        """From ``(N, 3)`` world points in mm, snapped to a lattice of
        ``voxel_size`` mm (read in place when float64)."""
        a = _points(points)
        out = _p()
        _check(
            _lib.voxkin_volume_from_points(
                _ptr(a, _d), a.shape[0], a.strides[0] // 8, float(voxel_size), ctypes.byref(out)
            )
        )
        return cls(out)

    @classmethod
    def read_ply(cls, path: PathLike, voxel_size: float = 0.0) -> "Volume":
        """From a PLY file; ``voxel_size`` 0 takes it from the file."""
        out = _p()
        _check(_lib.voxkin_volume_read_ply(os.fsencode(path), float(voxel_size), ctypes.byref(out)))
        return cls(out)

    def __len__(self) -> int:
        return _lib.voxkin_volume_len(self._live())

    def centres(self) -> np.ndarray:
        """The voxel centres, ``(N, 3)`` float64 in mm."""
        n = len(self)
        a = np.empty((n, 3), dtype=np.float64)
        written = _sz(0)
        _check(_lib.voxkin_volume_centres(self._ptr, _ptr(a, _d), n, ctypes.byref(written)))
        return a[: written.value]

    def set_viewpoints(self, centres) -> None:
        """Records the optical centres (``(K, 3)`` mm) of the cameras that
        carved the volume, so that the tracker fits the frame to their rays
        (a :class:`Carver`'s volumes carry them already); an empty array
        clears them."""
        a = np.ascontiguousarray(np.asarray(centres, dtype=np.float64).reshape(-1, 3))
        _check(_lib.voxkin_volume_set_viewpoints(self._live(), _ptr(a, _d), a.shape[0]))

    @property
    def viewpoint_count(self) -> int:
        """Number of camera centres recorded on the volume."""
        return _lib.voxkin_volume_viewpoint_count(self._live())


class Frame(_Handle):
    """One solved frame: skeleton curve and frame model. Picklable (through
    :meth:`to_bytes`), so pass 1 can run in worker processes or on other
    machines and the frames be pushed into one :class:`Sequence`."""

    _free = _lib.voxkin_frame_free

    def to_bytes(self) -> bytes:
        """The frame as JSON text ("voxkin-frame" version 1): everything
        the sequence passes read of it, numbers exactly."""
        return _copy_out(_lib.voxkin_frame_serialize, self._live()).encode()

    @classmethod
    def from_bytes(cls, data: bytes) -> "Frame":
        """A frame from :meth:`to_bytes` (checked; a text that is not one
        raises :class:`VoxkinError` saying what is wrong)."""
        data = bytes(data)
        out = _p()
        _check(_lib.voxkin_frame_deserialize(data, len(data), ctypes.byref(out)))
        return cls(out)

    def __reduce__(self):
        return (Frame.from_bytes, (self.to_bytes(),))

    @property
    def leaf_count(self) -> int:
        return _lib.voxkin_frame_leaf_count(self._live())

    @property
    def node_count(self) -> int:
        return _lib.voxkin_frame_node_count(self._live())

    def nodes(self) -> Tuple[np.ndarray, np.ndarray]:
        """The skeleton curve: node positions ``(N, 3)`` (mm) and parent
        indices ``(N,)`` int64, -1 at the root."""
        n = self.node_count
        xyz = np.empty((n, 3), dtype=np.float64)
        parents = np.empty(n, dtype=np.int64)
        _check(_lib.voxkin_frame_nodes(self._ptr, _ptr(xyz, _d), _ptr(parents, ctypes.c_int64), n))
        return xyz, parents


class Solver(_Configurable):
    """The per-frame NSS solver (shareable across threads). Options as
    ``voxkin_solver_set_option``: ``Solver(landmarks="auto", shells=25)``."""

    _free = _lib.voxkin_solver_free
    _set = _lib.voxkin_solver_set_option
    _get = _lib.voxkin_solver_get_option
    _table = "solver"

    def __init__(self, **options):
        out = _p()
        _check(_lib.voxkin_solver_new(ctypes.byref(out)))
        self._configure(out, options)

    def solve(self, volume: Volume) -> Frame:
        out = _p()
        _check(_lib.voxkin_solver_solve(self._live(), volume._live(), ctypes.byref(out)))
        return Frame(out)


class Sequence(_Configurable):
    """The sequence normaliser, motion and tracking (one thread at a time).
    Options as ``voxkin_sequence_set_option``: ``Sequence(fps=60, up="z",
    track=True, names="humanoid")``; ``cutoff_hz=None`` (or "off", or <= 0) turns the low-pass
    filter off."""

    _free = _lib.voxkin_sequence_free
    _set = _lib.voxkin_sequence_set_option
    _get = _lib.voxkin_sequence_get_option
    _table = "sequence"
    _progress = None  # the ctypes callback, kept alive while registered
    _progress_error = None

    def __init__(self, fps: float = 30.0, cutoff_hz: Union[float, str, None] = 6.0, **options):
        out = _p()
        _check(_lib.voxkin_sequence_new(float(fps), 0.0, ctypes.byref(out)))
        # The cut-off through the option table, so "off" and None both work.
        off = cutoff_hz is None or (not isinstance(cutoff_hz, str) and float(cutoff_hz) <= 0.0)
        self._configure(out, {"cutoff_hz": "off" if off else cutoff_hz, **options})

    def push(self, frame: Optional[Frame]) -> None:
        """Appends a solved frame (copied), or ``None`` for an unsolved one."""
        _check(_lib.voxkin_sequence_push(self._live(), frame._live() if frame is not None else None))

    def __len__(self) -> int:
        return _lib.voxkin_sequence_frame_count(self._live())

    def set_progress(self, callback: Optional[Callable[[str, int, int], Optional[bool]]]) -> None:
        """Calls ``callback(stage, done, total)`` as :meth:`finish`,
        :meth:`write_bvh` and :meth:`write_model` advance (stages
        "normalise", "motion", then "acquire" once per sweep over the
        frames sampled for acquiring the model, on sequences longer than
        that sample, and "track" once per sweep over every frame),
        possibly from a worker thread, never twice at once. Returning
        ``False`` cancels: the call raises :class:`VoxkinError` with
        ``Status.CANCELLED`` and keeps nothing. An exception in the
        callback cancels too and is raised again by the call. ``None``
        removes the callback."""
        if callback is None:
            _check(_lib.voxkin_sequence_set_progress(self._live(), _PROGRESS(), None))
            self._progress = None
            return

        def trampoline(_user, stage, done, total):
            try:
                keep = callback(stage.decode(), done, total)
                return 0 if keep is None or keep else 1
            except BaseException as e:  # noqa: BLE001 - raised again by the call
                self._progress_error = e
                return 1

        fn = _PROGRESS(trampoline)
        _check(_lib.voxkin_sequence_set_progress(self._live(), fn, None))
        self._progress = fn

    def _passes(self, status: int) -> None:
        error, self._progress_error = self._progress_error, None
        if error is not None:
            raise error
        _check(status)

    def write_bvh(self, path: PathLike, mm_per_unit: float = 1000.0) -> None:
        """Runs passes 2–4 and writes the BVH atomically (``mm_per_unit``:
        1 mm, 10 cm, 1000 m)."""
        self._passes(
            _lib.voxkin_sequence_write_bvh(self._live(), os.fsencode(path), float(mm_per_unit))
        )

    def write_model(self, path: PathLike) -> None:
        """Writes the acquired body model (JSON) for the ``body_model``
        option of later takes."""
        self._passes(_lib.voxkin_sequence_write_model(self._live(), os.fsencode(path)))

    def finish(self) -> None:
        """Runs passes 2–4 on the frames pushed so far and keeps the result
        for :meth:`bvh`, :meth:`sidecar`, :attr:`joint_names`,
        :meth:`joint_parents`, :meth:`pose` and :meth:`poses`."""
        self._passes(_lib.voxkin_sequence_finish(self._live()))

    def sidecar(self, mm_per_unit: float = 1000.0) -> dict:
        """The finished sequence's sidecar (what ``voxkin solve`` writes
        beside the BVH), parsed."""
        return json.loads(_copy_out(_lib.voxkin_sequence_sidecar, self._live(), float(mm_per_unit)))

    def write_sidecar(self, path: PathLike, mm_per_unit: float = 1000.0) -> None:
        """Writes the finished sequence's sidecar JSON atomically."""
        _check(_lib.voxkin_sequence_write_sidecar(self._live(), os.fsencode(path), float(mm_per_unit)))

    def bvh(self, mm_per_unit: float = 1000.0) -> str:
        """The finished motion as BVH text."""
        return _copy_out(_lib.voxkin_sequence_bvh, self._live(), float(mm_per_unit))

    @property
    def joint_count(self) -> int:
        return _lib.voxkin_sequence_joint_count(self._live())

    @property
    def joint_names(self) -> List[str]:
        return [
            _copy_out(_lib.voxkin_sequence_joint_name, self._live(), j)
            for j in range(self.joint_count)
        ]

    def joint_parents(self) -> np.ndarray:
        """Parent of every joint, ``(J,)`` int64, -1 at the root."""
        n = self.joint_count
        a = np.empty(n, dtype=np.int64)
        _check(_lib.voxkin_sequence_joint_parents(self._live(), _ptr(a, ctypes.c_int64), n))
        return a

    def pose(self, frame: int) -> Tuple[np.ndarray, np.ndarray]:
        """World joint positions ``(J, 3)`` (mm, Y-up) and local rotations
        ``(J, 4)`` (unit quaternions ``w x y z``) of one finished frame."""
        n = self.joint_count
        xyz = np.empty((n, 3), dtype=np.float64)
        wxyz = np.empty((n, 4), dtype=np.float64)
        _check(_lib.voxkin_sequence_pose(self._live(), frame, _ptr(xyz, _d), _ptr(wxyz, _d), n))
        return xyz, wxyz

    def poses(self) -> Tuple[np.ndarray, np.ndarray]:
        """Every finished frame: ``(F, J, 3)`` positions and ``(F, J, 4)``
        rotations."""
        n, f = self.joint_count, len(self)
        xyz = np.empty((f, n, 3), dtype=np.float64)
        wxyz = np.empty((f, n, 4), dtype=np.float64)
        for t in range(f):
            _check(
                _lib.voxkin_sequence_pose(
                    self._ptr, t, _ptr(xyz[t], _d), _ptr(wxyz[t], _d), n
                )
            )
        return xyz, wxyz


@dataclass
class Camera:
    """One camera in memory (OpenCV's model): ``K`` 3x3, ``dist`` (k1, k2,
    p1, p2, k3), the world-to-camera rotation as ``R`` (3x3) or ``rvec``
    (Rodrigues), ``t`` in units of ``mm_per_unit`` mm."""

    name: str
    width: int
    height: int
    K: _Seq
    t: _Seq
    R: Optional[_Seq] = None
    rvec: Optional[_Seq] = None
    dist: _Seq = field(default_factory=lambda: [0.0] * 5)
    mm_per_unit: float = 1.0

    def _struct(self) -> _Camera:
        def vec(x, shape, what):
            a = np.asarray(x, dtype=np.float64)
            if a.shape != shape:
                raise ValueError(f"camera {self.name!r}: {what} must have shape {shape}, got {a.shape}")
            return [float(v) for v in a.ravel()]

        if (self.R is None) == (self.rvec is None):
            raise ValueError(f"camera {self.name!r}: give exactly one of R and rvec")
        dist = list(np.asarray(self.dist, dtype=np.float64).ravel())
        if len(dist) > 5:
            raise ValueError(f"camera {self.name!r}: dist has {len(dist)} coefficients, at most 5")
        c = _Camera()
        c.name = self.name.encode()
        c.width, c.height = int(self.width), int(self.height)
        c.k[:] = vec(self.K, (3, 3), "K")
        c.dist[:] = dist + [0.0] * (5 - len(dist))
        if self.R is not None:
            c.r[:] = vec(self.R, (3, 3), "R")
        else:
            c.rvec[:] = vec(self.rvec, (3,), "rvec")
            c.use_rvec = 1
        c.t[:] = vec(self.t, (3,), "t")
        c.mm_per_unit = float(self.mm_per_unit)
        return c


class Rig(_Handle):
    """A calibrated rig (immutable; shareable across threads)."""

    _free = _lib.voxkin_rig_free

    @classmethod
    def load(cls, path: PathLike, mm_per_unit: float = 0.0) -> "Rig":
        """From a calibration file (anipose/FreeMoCap/Pose2Sim TOML,
        EasyMocap YAML, Middlebury par); ``mm_per_unit`` 0 uses the
        format's unit."""
        out = _p()
        _check(_lib.voxkin_rig_load(os.fsencode(path), float(mm_per_unit), ctypes.byref(out)))
        return cls(out)

    @classmethod
    def from_cameras(cls, cameras: Iterable[Camera]) -> "Rig":
        """From cameras in memory, checked like a calibration file."""
        structs = [c._struct() for c in cameras]
        arr = (_Camera * len(structs))(*structs)
        out = _p()
        _check(_lib.voxkin_rig_new(arr, len(structs), ctypes.byref(out)))
        return cls(out)

    def __len__(self) -> int:
        return _lib.voxkin_rig_camera_count(self._live())

    def camera_size(self, index: int) -> Tuple[int, int]:
        """Camera ``index``'s image size ``(width, height)``: the size of
        its masks (arrays of shape ``(height, width)``)."""
        w, h = ctypes.c_uint32(0), ctypes.c_uint32(0)
        _check(_lib.voxkin_rig_camera_size(self._live(), index, ctypes.byref(w), ctypes.byref(h)))
        return w.value, h.value

    @property
    def camera_names(self) -> List[str]:
        """Camera names in rig order (the order of the masks to carve)."""
        return [_copy_out(_lib.voxkin_rig_camera_name, self._live(), i) for i in range(len(self))]


class Carver(_Configurable):
    """The calibrated carver of one rig and grid. ``bounds`` is (x0, y0,
    z0, x1, y1, z1) in mm; a voxel needs ``min_views`` silhouette votes (0:
    every camera that sees it); mask values above ``threshold`` are
    foreground. Options as ``voxkin_carver_set_option``: ``min_seen``,
    ``exhaustive``. Carving is safe from several threads; options are
    not."""

    _free = _lib.voxkin_carver_free
    _set = _lib.voxkin_carver_set_option
    _get = _lib.voxkin_carver_get_option
    _table = "carver"

    def __init__(
        self,
        rig: Rig,
        bounds: _Seq,
        voxel_size: float,
        min_views: int = 0,
        threshold: int = 127,
        **options,
    ):
        b = np.ascontiguousarray(bounds, dtype=np.float64)
        if b.shape != (6,):
            raise ValueError(f"bounds must be (x0, y0, z0, x1, y1, z1), got shape {b.shape}")
        if not 0 <= int(threshold) <= 255:
            raise ValueError(f"threshold must be in 0..=255, got {threshold}")
        if int(min_views) < 0:
            raise ValueError(f"min_views must be >= 0, got {min_views}")
        self._rig = rig  # the carver's tables came from it; keep it alive
        out = _p()
        _check(
            _lib.voxkin_carver_new(
                rig._live(), _ptr(b, _d), float(voxel_size), int(min_views), int(threshold), ctypes.byref(out)
            )
        )
        self._configure(out, options)

    def carve(self, masks: _Seq) -> Volume:
        """One frame from one 2-D uint8 mask per camera, in rig order."""
        structs = [_mask(m, i) for i, m in enumerate(masks)]
        arr = (_Mask * len(structs))(*structs)
        out = _p()
        _check(_lib.voxkin_carver_carve(self._live(), arr, len(structs), ctypes.byref(out)))
        return Volume(out)


@dataclass
class TrackQuality:
    """Fit quality of one tracked frame."""

    cost: float
    coverage: float
    restarted: bool
    predicted: bool


class Tracker(_Configurable):
    """Live tracking of an acquired body model (from
    :meth:`Sequence.write_model` or ``voxkin solve --model-out``), one
    volume per call; one thread at a time. Options: ``up`` ("y" or "z")."""

    _free = _lib.voxkin_tracker_free
    _set = _lib.voxkin_tracker_set_option
    _get = _lib.voxkin_tracker_get_option
    _table = "tracker"

    def __init__(self, model_path: PathLike, **options):
        out = _p()
        _check(_lib.voxkin_tracker_new(os.fsencode(model_path), ctypes.byref(out)))
        self._configure(out, options)

    @property
    def joint_count(self) -> int:
        return _lib.voxkin_tracker_joint_count(self._live())

    @property
    def joint_names(self) -> List[str]:
        return [
            _copy_out(_lib.voxkin_tracker_joint_name, self._live(), j) for j in range(self.joint_count)
        ]

    def joint_parents(self) -> np.ndarray:
        n = self.joint_count
        a = np.empty(n, dtype=np.int64)
        _check(_lib.voxkin_tracker_joint_parents(self._live(), _ptr(a, ctypes.c_int64), n))
        return a

    def track(self, volume: Volume) -> Tuple[np.ndarray, np.ndarray, TrackQuality]:
        """The next frame's pose: world joint positions ``(J, 3)`` (mm,
        Y-up), local rotations ``(J, 4)`` (``w x y z``) and the fit's
        quality. An empty volume gets the prediction (``predicted``)."""
        n = self.joint_count
        xyz = np.empty((n, 3), dtype=np.float64)
        wxyz = np.empty((n, 4), dtype=np.float64)
        q = _TrackQuality()
        _check(
            _lib.voxkin_tracker_track(
                self._live(), volume._live(), _ptr(xyz, _d), _ptr(wxyz, _d), n, ctypes.byref(q)
            )
        )
        return xyz, wxyz, TrackQuality(q.cost, q.coverage, bool(q.restarted), bool(q.predicted))

    def track_masks(self, carver: "Carver", masks: _Seq) -> Tuple[np.ndarray, np.ndarray, TrackQuality]:
        """As :meth:`track`, from one 2-D uint8 mask per camera (rig order)
        carved by ``carver`` in the same call."""
        structs = [_mask(m, i) for i, m in enumerate(masks)]
        arr = (_Mask * len(structs))(*structs)
        n = self.joint_count
        xyz = np.empty((n, 3), dtype=np.float64)
        wxyz = np.empty((n, 4), dtype=np.float64)
        q = _TrackQuality()
        _check(
            _lib.voxkin_tracker_track_masks(
                self._live(), carver._live(), arr, len(structs), _ptr(xyz, _d), _ptr(wxyz, _d), n, ctypes.byref(q)
            )
        )
        return xyz, wxyz, TrackQuality(q.cost, q.coverage, bool(q.restarted), bool(q.predicted))

    def reset(self) -> None:
        """Forgets the previous frames: the next is acquired afresh."""
        _check(_lib.voxkin_tracker_reset(self._live()))


def _document_options() -> None:
    """Appends each handle's option table to its docstring (what
    ``help(voxkin.Solver)`` shows), from the library itself."""
    for cls in (Solver, Sequence, Carver, Tracker):
        rows = "\n".join(
            f"    {o.key} = {o.default} ({o.values}): {o.help}" for o in options(cls._table)
        )
        cls.__doc__ = f"{cls.__doc__}\n\nOptions:\n{rows}\n"


_document_options()
