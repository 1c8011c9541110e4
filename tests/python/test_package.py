"""pytest for the installed Python package (``pip install ./bindings/python``).

Known answers: a synthetic three-limbed star whose limbs swing (three
leaves, one End Site per limb), voxel counts of carved boxes, points and
masks read through their strides, and the library's own error messages.
"""
from pathlib import Path

import numpy as np
import pytest

import voxkin

REPO = Path(__file__).resolve().parents[2]
VS = 20.0


def capsule_points(a, b, r, vs=VS):
    """Lattice points (mm) within ``r`` of the segment ``a``–``b``."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    lo = np.floor((np.minimum(a, b) - r) / vs)
    hi = np.ceil((np.maximum(a, b) + r) / vs)
    axes = [np.arange(l, h + 1) * vs for l, h in zip(lo, hi)]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    ab = b - a
    s = np.clip(((g - a) @ ab) / max(ab @ ab, 1e-12), 0.0, 1.0)
    d = np.linalg.norm(g - (a + s[:, None] * ab), axis=1)
    return g[d <= r]


def star(t):
    """A hub with three limbs 400 mm long, 120° apart, the first swinging."""
    pts = [capsule_points([0, 0, 0], [0, 0, 0], 70.0)]
    for k in range(3):
        ang = np.radians(120.0 * k + (25.0 * np.sin(t / 3.0) if k == 0 else 0.0))
        end = [400.0 * np.cos(ang), 400.0 * np.sin(ang), 0.0]
        pts.append(capsule_points([0, 0, 0], end, 35.0))
    return np.unique(np.concatenate(pts), axis=0)


def test_version_and_status():
    assert voxkin.version().count(".") == 2
    assert voxkin.Status(2) is voxkin.Status.INVALID_ARGUMENT


def test_points_are_read_through_their_stride_and_wrong_shapes_are_named():
    pts = star(0)
    wide = np.zeros((len(pts), 5))
    wide[:, :3] = pts
    view = wide[:, :3]  # rows 5 doubles apart: passed in place
    assert not view.flags["C_CONTIGUOUS"]
    with voxkin.Volume.from_points(view, VS) as vol:
        assert len(vol) == len(pts)
        got = vol.centres()
        assert got.shape == (len(pts), 3) and got.dtype == np.float64
        key = lambda a: set(map(tuple, np.round(a / VS).astype(int)))
        assert key(got) == key(pts)
        # Camera centres: none on a volume from points, set and cleared
        # here, non-finite ones refused.
        assert vol.viewpoint_count == 0
        vol.set_viewpoints([[3500.0, 1200.0, 0.0], [0.0, 1200.0, 3500.0]])
        assert vol.viewpoint_count == 2
        with pytest.raises(voxkin.VoxkinError, match="viewpoint 0 is not finite"):
            vol.set_viewpoints([[np.nan, 0.0, 0.0]])
        assert vol.viewpoint_count == 2
        vol.set_viewpoints(np.zeros((0, 3)))
        assert vol.viewpoint_count == 0
    with pytest.raises(ValueError, match=r"\(N, 3\) array, got shape \(3, 4\).*transposed"):
        voxkin.Volume.from_points(np.zeros((3, 4)), VS)
    with pytest.raises(ValueError, match=r"got shape \(9,\)"):
        voxkin.Volume.from_points(np.zeros(9), VS)
    with pytest.raises(voxkin.VoxkinError) as e:
        voxkin.Volume.from_points(pts, -1.0)
    assert e.value.status == voxkin.Status.INVALID_ARGUMENT and "voxel" in e.value.message


def test_a_swinging_star_gives_three_limbs_and_its_motion():
    solver = voxkin.Solver(landmarks="auto")
    seq = voxkin.Sequence(fps=30.0, cutoff_hz=6.0, names="structural")
    leaves = []
    for t in range(12):
        with voxkin.Volume.from_points(star(t), VS) as vol, solver.solve(vol) as frame:
            leaves.append(frame.leaf_count)
            xyz, parents = frame.nodes()
            assert xyz.shape == (frame.node_count, 3) and parents[0] == -1
            assert np.all((parents[1:] >= 0) & (parents[1:] < len(parents)))
            seq.push(frame)
    seq.push(None)  # an unsolved frame is interpolated
    assert leaves == [3] * 12
    assert len(seq) == 13
    seq.finish()
    names, parents = seq.joint_names, seq.joint_parents()
    assert len(names) == seq.joint_count == len(parents) and parents[0] == -1
    bvh = seq.bvh(mm_per_unit=1000.0)
    assert bvh.startswith("HIERARCHY") and bvh.count("End Site") == 3
    assert "Frames: 13" in bvh
    xyz, wxyz = seq.poses()
    assert xyz.shape == (13, seq.joint_count, 3) and wxyz.shape == (13, seq.joint_count, 4)
    assert np.allclose(np.linalg.norm(wxyz, axis=2), 1.0, atol=1e-9)
    # The hub stays at the origin (within a voxel).
    assert np.all(np.linalg.norm(xyz[:, 0], axis=1) < VS)
    one = seq.pose(5)
    assert np.array_equal(one[0], xyz[5]) and np.array_equal(one[1], wxyz[5])
    with pytest.raises(voxkin.VoxkinError, match="frame"):
        seq.pose(13)


def test_bvh_and_model_files_and_a_second_take_with_the_model(tmp_path):
    solver = voxkin.Solver()
    seq = voxkin.Sequence(fps=30.0)
    frames = []
    for t in range(10):
        with voxkin.Volume.from_points(star(t), VS) as vol:
            f = solver.solve(vol)
            frames.append(f)
            seq.push(f)
    seq.write_bvh(tmp_path / "a.bvh", mm_per_unit=10.0)
    seq.write_model(tmp_path / "a.model.json")
    assert (tmp_path / "a.bvh").read_text().startswith("HIERARCHY")
    take = voxkin.Sequence(fps=30.0, body_model=tmp_path / "a.model.json")
    for f in frames:
        take.push(f)
    take.finish()
    assert take.bvh().count("End Site") == 3
    with pytest.raises(voxkin.VoxkinError) as e:
        voxkin.Sequence(body_model=tmp_path / "missing.json")
    assert "missing.json" in e.value.message


def ring_rig(n=4, f=800.0, size=(640, 480), distance=4000.0):
    """``n`` cameras on a circle in the XY plane, looking at the origin."""
    cams = []
    for k in range(n):
        a = 2 * np.pi * k / n
        c = distance * np.array([np.cos(a), np.sin(a), 0.0])
        z = -c / np.linalg.norm(c)
        x = np.cross(z, [0.0, 0.0, 1.0])
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        R = np.stack([x, y, z])
        K = [[f, 0, size[0] / 2], [0, f, size[1] / 2], [0, 0, 1]]
        cams.append(voxkin.Camera(f"cam{k}", size[0], size[1], K=K, R=R, t=-R @ c))
    return voxkin.Rig.from_cameras(cams)


def test_rig_and_carver_with_numpy_masks():
    rig = ring_rig()
    assert len(rig) == 4 and rig.camera_names == ["cam0", "cam1", "cam2", "cam3"]
    assert rig.camera_size(2) == (640, 480)
    with pytest.raises(voxkin.VoxkinError, match="4 cameras"):
        rig.camera_size(4)
    bounds = (-200, -200, -200, 200, 200, 200)  # 20 x 20 x 20 voxels of 20 mm
    carver = voxkin.Carver(rig, bounds, VS, min_views=0, threshold=127)
    full = [np.full((480, 640), 255, np.uint8) for _ in range(4)]
    with carver.carve(full) as vol:
        assert len(vol) == 20 ** 3
    # A mask inside a wider buffer (row stride 700 bytes) is read in place:
    # the last camera's left half alone keeps exactly the half of the grid
    # on that side of the plane x = 0 (no voxel centre lies on it).
    buf = np.zeros((480, 700), np.uint8)
    buf[:, :320] = 255
    wide = buf[:, :640]
    assert wide.strides == (700, 1)
    with carver.carve(full[:3] + [wide]) as vol:
        c = vol.centres()
        assert len(vol) == 20 ** 3 // 2
        assert np.all(np.sign(c[:, 0]) == np.sign(c[0, 0]))
    with pytest.raises(ValueError, match=r"mask 1 must be a 2-D uint8 array.*\(480, 640, 3\)"):
        carver.carve([full[0], np.zeros((480, 640, 3), np.uint8), full[2], full[3]])
    with pytest.raises(ValueError, match="mask 0 must be uint8, got dtype float64"):
        carver.carve([np.zeros((480, 640))] + full[1:])
    with pytest.raises(voxkin.VoxkinError, match="3 masks for 4 cameras"):
        carver.carve(full[:3])
    carver.set_option("min_seen", 2)
    with pytest.raises(voxkin.VoxkinError):
        carver.set_option("min_seen", "many")
    with pytest.raises(ValueError, match="exactly one of R and rvec"):
        voxkin.Camera("c", 10, 10, K=np.eye(3), t=[0, 0, 0])._struct()


def test_rig_from_a_calibration_file():
    calib = REPO / "tests" / "data" / "calib" / "pose2sim"
    files = sorted(calib.glob("*.toml"))
    if not files:
        pytest.skip("no Pose2Sim calibration excerpt in tests/data")
    with voxkin.Rig.load(files[0]) as rig:
        assert len(rig) >= 2 and all(rig.camera_names)
    with pytest.raises(voxkin.VoxkinError) as e:
        voxkin.Rig.load(REPO / "no-such-calibration.toml")
    assert e.value.status == voxkin.Status.IO


def test_errors_carry_the_library_message_and_closed_handles_refuse():
    with pytest.raises(voxkin.VoxkinError) as e:
        voxkin.Volume.read_ply("/nonexistent/frame.ply")
    assert e.value.status == voxkin.Status.IO and "frame.ply" in e.value.message
    with pytest.raises(voxkin.VoxkinError, match="shells"):
        voxkin.Solver(shells="many")
    with pytest.raises(voxkin.VoxkinError, match="no_such_option"):
        voxkin.Sequence(no_such_option=1)
    s = voxkin.Solver()
    s.close()
    with pytest.raises(ValueError, match="Solver is closed"):
        s.set_option("shells", 20)
    with pytest.raises(ValueError, match="positive byte count"):
        voxkin.set_memory_limit(0)


def test_progress_cancel_and_the_sidecar():
    solver = voxkin.Solver()
    seq = voxkin.Sequence(fps=30.0)
    for t in range(10):
        with voxkin.Volume.from_points(star(t), VS) as vol, solver.solve(vol) as f:
            seq.push(f)
    seen = []
    seq.set_progress(lambda stage, done, total: seen.append((stage, done, total)))
    seq.finish()
    assert [s for s, _, _ in seen[:4]] == ["normalise", "normalise", "motion", "motion"]
    assert ("track", 10, 10) in seen
    side = seq.sidecar(mm_per_unit=10.0)
    assert side["bvh_units"] == "cm" and len(side["frames"]) == 10
    names = seq.joint_names
    xyz, _ = seq.pose(4)
    for j, name in enumerate(names):
        assert np.allclose(side["frames"][4]["joint_positions_mm"][name], xyz[j])
    # False cancels; the result is dropped.
    seq.set_progress(lambda stage, done, total: stage != "track")
    with pytest.raises(voxkin.VoxkinError) as e:
        seq.finish()
    assert e.value.status == voxkin.Status.CANCELLED
    assert seq.joint_count == 0
    # An exception in the callback cancels and comes back from the call.
    def boom(stage, done, total):
        raise KeyError("from the callback")
    seq.set_progress(boom)
    with pytest.raises(KeyError, match="from the callback"):
        seq.finish()
    seq.set_progress(None)
    seq.finish()
    assert seq.joint_count == len(names)


def test_a_live_tracker_follows_the_take_of_its_model(tmp_path):
    solver = voxkin.Solver()
    seq = voxkin.Sequence(fps=30.0, cutoff_hz=None)
    vols = [voxkin.Volume.from_points(star(t), VS) for t in range(12)]
    for v in vols:
        with solver.solve(v) as f:
            seq.push(f)
    seq.write_model(tmp_path / "star.json")
    seq.finish()
    with voxkin.Tracker(tmp_path / "star.json", up="y") as tr:
        assert tr.joint_names == seq.joint_names
        assert np.array_equal(tr.joint_parents(), seq.joint_parents())
        for t, v in enumerate(vols):
            xyz, wxyz, q = tr.track(v)
            assert q.coverage > 0.7 and not q.predicted
            batch, _ = seq.pose(t)
            assert np.mean(np.linalg.norm(xyz - batch, axis=1)) < 10.0, t
            assert np.allclose(np.linalg.norm(wxyz, axis=1), 1.0)
        # Masks in, carved by a carver in the same call: an empty view gives
        # the prediction; a wrong mask count is refused.
        carver = voxkin.Carver(ring_rig(), (-500, -500, -200, 500, 500, 200), VS)
        empty = [np.zeros((480, 640), np.uint8) for _ in range(4)]
        xyz, _, q = tr.track_masks(carver, empty)
        assert q.predicted and xyz.shape == (tr.joint_count, 3)
        with pytest.raises(voxkin.VoxkinError, match="2 masks for 4 cameras"):
            tr.track_masks(carver, empty[:2])
        tr.reset()
        with pytest.raises(voxkin.VoxkinError, match="up"):
            tr.set_option("up", "x")
    with pytest.raises(voxkin.VoxkinError) as e:
        voxkin.Tracker(tmp_path / "nothing.json")
    assert e.value.status == voxkin.Status.IO


def test_option_tables_list_read_and_set_what_the_library_takes():
    keys = {o.key for o in voxkin.options("solver")}
    assert {"shells", "landmarks", "neighbours"} <= keys
    shells = next(o for o in voxkin.Solver.options() if o.key == "shells")
    assert shells.default == "25" and "2..=1000" in shells.values
    assert "min_seen" in voxkin.Carver.__doc__ and "cutoff_hz" in voxkin.Sequence.__doc__
    s = voxkin.Solver(neighbours="knn:8", shells=30)
    assert s.get_option("neighbours") == "knn:8" and s.get_option("shells") == "30"
    with pytest.raises(voxkin.VoxkinError, match="shells"):
        s.set_option("shells", 1)
    assert s.get_option("shells") == "30"
    with pytest.raises(voxkin.VoxkinError, match="unknown option 'wobble'"):
        s.get_option("wobble")
    seq = voxkin.Sequence(fps=60, cutoff_hz=None, up="z")
    assert (seq.get_option("fps"), seq.get_option("cutoff_hz"), seq.get_option("up")) == ("60", "off", "z")
    with pytest.raises(voxkin.VoxkinError) as e:
        voxkin.options("camera")
    assert e.value.status is voxkin.Status.INVALID_ARGUMENT


def test_frames_pickle_so_pass_1_can_run_in_other_processes():
    import pickle

    solver = voxkin.Solver()
    direct, shipped = voxkin.Sequence(), voxkin.Sequence()
    for t in range(10):
        with voxkin.Volume.from_points(star(t), VS) as vol:
            frame = solver.solve(vol)
        back = pickle.loads(pickle.dumps(frame))
        assert back.node_count == frame.node_count
        assert np.array_equal(back.nodes()[0], frame.nodes()[0])
        direct.push(frame)
        shipped.push(back)
    direct.finish()
    shipped.finish()
    assert direct.bvh(1000.0) == shipped.bvh(1000.0)
    with pytest.raises(voxkin.VoxkinError, match="not a voxkin frame"):
        voxkin.Frame.from_bytes(b'{"format": "png"}')


def test_every_function_of_the_header_is_bound():
    import re

    header = (REPO / "include" / "voxkin.h").read_text()
    declared = set(re.findall(r"\b(voxkin_[a-z0-9_]+)\(", header))
    bound = {name for name, _, _ in voxkin._SIGNATURES}
    assert declared - bound == set(), "unbound entry points"
    assert len(declared) >= 58
