#!/usr/bin/env python3
"""Re-process an archive of takes on a Dask cluster: one BVH and sidecar per take.

usage: archive_dask.py ARCHIVE --out DIR [--scheduler ADDRESS | --workers N]
                       [--chunk FRAMES] [--force] [--quiet]

ARCHIVE holds one folder per take, of either kind:

* **PLY frames** (what ``voxkin carve`` or ``voxkin synth`` write): ``*.ply``
  in natural file-name order; the frame rate from ``sequence.json`` or
  ``truth.json`` beside them, else 30.
* **Masks and a calibration**: ``take.json`` with ``calib`` (a path relative
  to the take), ``bounds`` ``[x0, y0, z0, x1, y1, z1]`` (mm) and
  ``voxel_size`` (mm), and masks ``masks/<camera name>/<frame>.png``
  (Pillow reads them).

A ``take.json`` may also set ``fps`` and any option of the ``sequence``,
``solver`` or ``carver`` tables (``voxkin options``) under those keys, e.g.
``{"sequence": {"up": "z"}}``.

Pass 1 (carve and solve every frame) is spread over the cluster in chunks of
``--chunk`` frames; each take's passes 2–4 run as one task that receives its
frames (``voxkin.Frame`` pickles through its checked text form) and writes
``OUT/<take>.bvh`` and ``OUT/<take>.json`` (metres, as ``voxkin solve``),
under temporary names renamed when complete. The BVH equals the serial
``voxkin solve TAKE --out OUT/<take>.bvh`` of the same take byte for byte.

Without ``--scheduler`` a ``LocalCluster`` of ``--workers`` processes (one
thread each) is started; in production pass the scheduler's address
(``tcp://host:8786``), with the ``voxkin`` package installed on every worker.
Each worker process runs the library on one core (``RAYON_NUM_THREADS=1``
unless set): the cluster, not the library, spreads the work.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import sys
import time
from pathlib import Path
from typing import Dict, List, Optional

import voxkin


def natural_key(name: str):
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", name)]


def take_spec(take: Path) -> Dict:
    """What one take folder holds: its kind, frames and options."""
    spec: Dict = {}
    if (take / "take.json").is_file():
        try:
            spec = json.loads((take / "take.json").read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"{take / 'take.json'}: not JSON: {e}") from None
    plys = sorted((p for p in take.glob("*.ply")), key=lambda p: natural_key(p.name))
    if plys:
        fps = spec.get("fps")
        for meta in ("sequence.json", "truth.json"):
            if fps is None and (take / meta).is_file():
                fps = json.loads((take / meta).read_text()).get("fps")
        return {"kind": "ply", "frames": [str(p) for p in plys], "fps": fps or 30.0, **_options(spec)}
    if (take / "masks").is_dir():
        for k in ("calib", "bounds", "voxel_size"):
            if k not in spec:
                raise ValueError(f"{take}: a masks take needs '{k}' in take.json")
        rig = voxkin.Rig.load(take / spec["calib"])
        per_cam = []
        for name in rig.camera_names:
            d = take / "masks" / name
            files = sorted((p for p in d.glob("*.png")), key=lambda p: natural_key(p.name)) if d.is_dir() else []
            if not files:
                raise ValueError(f"{d}: no .png masks for camera '{name}'")
            per_cam.append([str(p) for p in files])
        n = len(per_cam[0])
        if any(len(f) != n for f in per_cam):
            raise ValueError(f"{take}: cameras have different frame counts {[len(f) for f in per_cam]}")
        return {
            "kind": "masks",
            "calib": str(take / spec["calib"]),
            "bounds": list(map(float, spec["bounds"])),
            "voxel_size": float(spec["voxel_size"]),
            "frames": [list(f) for f in zip(*per_cam)],
            "fps": spec.get("fps", 30.0),
            **_options(spec),
        }
    raise ValueError(f"{take}: neither PLY frames nor a masks/ folder")


def _options(spec: Dict) -> Dict:
    return {t: dict(spec.get(t, {})) for t in ("sequence", "solver", "carver")}


def solve_chunk(spec: Dict, frames: List) -> List[Optional[bytes]]:
    """Pass 1 over some frames of one take; unsolvable frames are ``None``
    (interpolated and flagged later, as ``voxkin solve`` does)."""
    solver = voxkin.Solver(**spec["solver"])
    carver = None
    if spec["kind"] == "masks":
        from PIL import Image  # only mask takes need it
        import numpy as np

        rig = voxkin.Rig.load(spec["calib"])
        carver = voxkin.Carver(rig, spec["bounds"], spec["voxel_size"], **spec["carver"])
    out: List[Optional[bytes]] = []
    for f in frames:
        if carver is None:
            vol = voxkin.Volume.read_ply(f)
        else:
            vol = carver.carve([np.asarray(Image.open(p).convert("L")) for p in f])
        try:
            with vol, solver.solve(vol) as frame:
                out.append(frame.to_bytes())
        except voxkin.VoxkinError as e:
            if e.status != voxkin.Status.SOLVE:
                raise
            out.append(None)
    return out


def finish_take(name: str, spec: Dict, chunks: List[List[Optional[bytes]]], out_dir: str) -> Dict:
    """Passes 2–4 of one take; writes its BVH and sidecar, complete or not at all."""
    seq = voxkin.Sequence(fps=float(spec["fps"]), **spec["sequence"])
    for chunk in chunks:
        for data in chunk:
            seq.push(voxkin.Frame.from_bytes(data) if data is not None else None)
    seq.finish()
    bvh, side = Path(out_dir) / f"{name}.bvh", Path(out_dir) / f"{name}.json"
    tmp = Path(out_dir) / f".{name}.bvh.partial"
    tmp.write_text(seq.bvh(1000.0))
    seq.write_sidecar(side, 1000.0)
    os.replace(tmp, bvh)  # the BVH last: it exists only when both are whole
    return {"take": name, "frames": len(seq), "joints": seq.joint_count}


def run(archive: Path, out: Path, client, chunk: int = 16, quiet: bool = False) -> List[Dict]:
    """Submits every take of ``archive`` to ``client``; returns one summary per take."""
    takes = sorted((d for d in archive.iterdir() if d.is_dir()), key=lambda d: natural_key(d.name))
    if not takes:
        raise ValueError(f"{archive}: no take folders")
    specs = {t.name: take_spec(t) for t in takes}  # every take checked before any work
    out.mkdir(parents=True, exist_ok=True)
    done = []
    for name, spec in specs.items():
        frames = spec["frames"]
        parts = [
            client.submit(solve_chunk, spec, frames[i : i + chunk], key=f"pass1-{name}-{i}", pure=False)
            for i in range(0, len(frames), chunk)
        ]
        done.append(client.submit(finish_take, name, spec, parts, str(out), key=f"passes234-{name}", pure=False))
    results = []
    from distributed import as_completed

    for fut in as_completed(done):
        r = fut.result()
        results.append(r)
        if not quiet:
            print(f"{r['take']}: {r['frames']} frames, {r['joints']} joints", file=sys.stderr)
    return sorted(results, key=lambda r: natural_key(r["take"]))


def main(argv: Optional[List[str]] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("archive", type=Path)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--scheduler", help="a Dask scheduler's address (default: a LocalCluster)")
    ap.add_argument("--workers", type=int, default=2, help="LocalCluster worker processes (default 2)")
    ap.add_argument("--chunk", type=int, default=16, help="frames per pass-1 task (default 16)")
    ap.add_argument("--force", action="store_true", help="write into a non-empty --out")
    ap.add_argument("--quiet", action="store_true")
    a = ap.parse_args(argv)
    if a.workers < 1 or a.chunk < 1:
        ap.error("--workers and --chunk must be >= 1")
    if not a.archive.is_dir():
        ap.error(f"{a.archive}: not a folder")
    if a.out.exists() and any(a.out.iterdir()) and not a.force:
        ap.error(f"{a.out} is not empty (--force writes into it)")
    os.environ.setdefault("RAYON_NUM_THREADS", "1")  # inherited by the workers
    from distributed import Client, LocalCluster

    t0 = time.perf_counter()
    if a.scheduler:
        client = Client(a.scheduler)
        cluster = None
    else:
        cluster = LocalCluster(n_workers=a.workers, threads_per_worker=1, processes=True, dashboard_address=None)
        client = Client(cluster)
    t_up = time.perf_counter()
    try:
        results = run(a.archive, a.out, client, a.chunk, a.quiet)
    except (ValueError, voxkin.VoxkinError) as e:
        print(f"archive_dask: error: {e}", file=sys.stderr)
        return 1
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    if not a.quiet:
        n = sum(r["frames"] for r in results)
        t = time.perf_counter()
        print(
            f"{len(results)} takes, {n} frames in {t - t0:.1f} s ({t - t_up:.1f} s after the cluster was up)",
            file=sys.stderr,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
