"""pytest for ``examples/python/archive_dask.py``: an archive of synthetic
takes re-processed on a two-worker Dask ``LocalCluster`` gives, take by
take, the BVH the serial ``voxkin solve`` writes, byte for byte.

Needs ``dask[distributed]`` and the ``voxkin`` tool (``VOXKIN_BIN``, else
``target/release/voxkin``); skipped without them unless
``VOXKIN_REQUIRE_DASK=1`` (CI), where their absence fails.
"""
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
SCRIPT = REPO / "examples" / "python" / "archive_dask.py"
BIN = Path(os.environ.get("VOXKIN_BIN", REPO / "target" / "release" / "voxkin"))
REQUIRED = os.environ.get("VOXKIN_REQUIRE_DASK") == "1"


def _need(ok: bool, why: str):
    if not ok:
        if REQUIRED:
            pytest.fail(why + " (VOXKIN_REQUIRE_DASK=1)")
        pytest.skip(why)


def _tool(*args):
    r = subprocess.run([str(BIN), *map(str, args)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return r


@pytest.fixture(scope="module")
def archive(tmp_path_factory):
    try:
        import distributed  # noqa: F401
        import PIL  # noqa: F401
    except ImportError:
        _need(False, "dask.distributed or Pillow is not installed")
    _need(BIN.is_file(), f"no voxkin tool at {BIN}")
    root = tmp_path_factory.mktemp("archive")
    takes = root / "takes"
    for preset, frames in [("tripod_tail", 20), ("human_waving", 24), ("hexapod_walker", 16)]:
        _tool("synth", "--preset", preset, "--voxel-size", 20, "--frames", frames, "--out", takes / preset, "--quiet")
    # One take tuned by its take.json: structural names, no low-pass filter.
    (takes / "tripod_tail" / "take.json").write_text(
        json.dumps({"sequence": {"names": "structural", "cutoff_hz": "off"}})
    )
    write_masks_take(takes / "star_masks", 12)
    serial = root / "serial"
    serial.mkdir()
    _tool(
        "capture", "--calib", takes / "star_masks" / "rig.toml", "--masks", takes / "star_masks" / "masks",
        "--bounds=-700,0,-700,700,1200,700", "--voxel-size", 25, "--fps", 30, "--out", serial / "star_masks.bvh", "--quiet",
    )
    _tool("solve", takes / "tripod_tail", "--out", serial / "tripod_tail.bvh", "--names", "structural", "--no-filter", "--quiet")
    for t in ("human_waving", "hexapod_walker"):
        _tool("solve", takes / t, "--out", serial / f"{t}.bvh", "--quiet")
    return root


def _look_at(centre, target):
    """World-to-camera rotation of a camera at ``centre`` looking at
    ``target`` (x right, y down, z forward; the world is Y-up)."""
    f = target - centre
    f /= np.linalg.norm(f)
    r = np.cross(f, [0.0, 1.0, 0.0])
    r /= np.linalg.norm(r)
    return np.stack([r, np.cross(f, r), f])


def _rodrigues(R):
    """The rotation vector of ``R`` (robust near 180 degrees)."""
    c = np.clip((np.trace(R) - 1) / 2, -1, 1)
    a = np.arccos(c)
    if a < 1e-9:
        return np.zeros(3)
    if np.pi - a < 1e-3:
        k = np.argmax(np.diag(R))
        axis = (R + np.eye(3))[:, k]
        return a * axis / np.linalg.norm(axis)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return a * w / (2 * np.sin(a))


def write_masks_take(take, frames):
    """Four calibrated cameras (anipose TOML) and the silhouettes of a
    three-limbed star, rendered by splatting its voxels: a masks take."""
    from PIL import Image

    w, h, focal, vs = 320, 240, 420.0, 25.0
    toml = []
    cams = []
    for i in range(4):
        th = 2 * np.pi * (i + 0.3) / 4
        centre = np.array([2800 * np.cos(th), 900.0, 2800 * np.sin(th)])
        R = _look_at(centre, np.array([0.0, 600.0, 0.0]))
        t = -R @ centre
        cams.append((f"cam{i}", R, t))
        rv = [float(x) for x in _rodrigues(R)]
        tl = [float(x) for x in t]
        toml.append(
            f"[cam_{i}]\nname = \"cam{i}\"\nsize = [ {w}, {h},]\n"
            f"matrix = [ [ {focal}, 0.0, {w / 2}], [ 0.0, {focal}, {h / 2}], [ 0.0, 0.0, 1.0]]\n"
            f"distortions = [ 0.0, 0.0, 0.0, 0.0, 0.0]\n"
            f"rotation = [ {rv[0]!r}, {rv[1]!r}, {rv[2]!r}]\ntranslation = [ {tl[0]!r}, {tl[1]!r}, {tl[2]!r}]\n"
        )
    take.mkdir(parents=True)
    (take / "rig.toml").write_text("\n".join(toml) + "\n[metadata]\n")
    (take / "take.json").write_text(
        json.dumps({"calib": "rig.toml", "bounds": [-700, 0, -700, 700, 1200, 700], "voxel_size": vs, "fps": 30})
    )
    yy, xx = np.mgrid[0:h, 0:w]
    for t_ in range(frames):
        pts = star_points(t_) + [0.0, 600.0, 0.0]
        for name, R, t in cams:
            pc = pts @ R.T + t
            u = focal * pc[:, 0] / pc[:, 2] + w / 2
            v = focal * pc[:, 1] / pc[:, 2] + h / 2
            rad = 0.7 * focal * vs / pc[:, 2]
            m = np.zeros((h, w), dtype=bool)
            for ui, vi, ri in zip(u, v, rad):
                x0, x1 = int(max(ui - ri - 1, 0)), int(min(ui + ri + 2, w))
                y0, y1 = int(max(vi - ri - 1, 0)), int(min(vi + ri + 2, h))
                sub = (xx[y0:y1, x0:x1] - ui) ** 2 + (yy[y0:y1, x0:x1] - vi) ** 2 <= ri * ri
                m[y0:y1, x0:x1] |= sub
            d = take / "masks" / name
            d.mkdir(parents=True, exist_ok=True)
            Image.fromarray((m * 255).astype(np.uint8)).save(d / f"{t_:03d}.png")


def star_points(t, vs=25.0):
    """Lattice points of a hub with three limbs 400 mm long, the first swinging."""
    g = np.stack(np.meshgrid(*[np.arange(-480, 481, vs)] * 3, indexing="ij"), -1).reshape(-1, 3)
    keep = np.linalg.norm(g, axis=1) <= 90.0
    for k in range(3):
        ang = np.radians(120.0 * k + (30.0 * np.sin(t / 2.0) if k == 0 else 0.0))
        b = np.array([400.0 * np.cos(ang), 400.0 * np.sin(ang), 0.0])
        s = np.clip((g @ b) / (b @ b), 0, 1)
        keep |= np.linalg.norm(g - s[:, None] * b, axis=1) <= 45.0
    return g[keep]


def _run(args):
    return subprocess.run([sys.executable, str(SCRIPT), *map(str, args)], capture_output=True, text=True, timeout=600)


def test_two_workers_write_the_serial_tools_bvh_for_every_take(archive):
    out = archive / "out"
    r = _run([archive / "takes", "--out", out, "--workers", 2, "--chunk", 6])
    assert r.returncode == 0, r.stderr
    assert "4 takes, 72 frames" in r.stderr, r.stderr
    for bvh in sorted((archive / "serial").glob("*.bvh")):
        mine = out / bvh.name
        assert mine.read_bytes() == bvh.read_bytes(), f"{bvh.name} differs from the serial voxkin solve"
        side = json.loads(mine.with_suffix(".json").read_text())
        assert len(side["frames"]) == int(bvh.read_text().split("Frames:")[1].split()[0])
    assert not list(out.glob(".*partial")), "no temporary file left"
    assert "ROOT root" in (out / "tripod_tail.bvh").read_text(), "take.json's options applied"


def test_bad_archives_are_refused_with_the_reason(archive, tmp_path):
    r = _run([archive / "takes", "--out", archive / "out", "--workers", 1])
    assert r.returncode != 0 and "not empty" in r.stderr, r.stderr
    bad = tmp_path / "bad"
    (bad / "take1").mkdir(parents=True)
    shutil.copytree(archive / "takes" / "human_waving", bad / "take2")
    r = _run([bad, "--out", tmp_path / "o", "--workers", 1])
    assert r.returncode == 1 and "take1: neither PLY frames nor a masks/ folder" in r.stderr, r.stderr
    assert not (tmp_path / "o" / "take2.bvh").exists(), "every take is checked before any work"
