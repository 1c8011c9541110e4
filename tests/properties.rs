//! Property tests (proptest): invariants checked on random inputs.

use nalgebra::{Matrix3, UnitQuaternion, Vector3};
use proptest::prelude::*;
use std::path::Path;
use voxkin::bvh::Bvh;
use voxkin::camera::{Camera, Projection};
use voxkin::carve::{CarveParams, Carver, MaskView};
use voxkin::geodesic::{dijkstra_reference, geodesic_distances};
use voxkin::graph::{Connectivity, VoxelGraph};
use voxkin::grid::VoxelGrid;
use voxkin::sequence::motion::{FrameQuality, Motion, MotionJoint};
use voxkin::synth::presets::preset;
use voxkin::synth::render::RingRig;
use voxkin::volume::PointVolume;

/// A rotation from proptest: either any unit quaternion, or one in gimbal
/// lock for the BVH's Z-Y-X order (the middle angle exactly ±90°).
fn rotation() -> impl Strategy<Value = UnitQuaternion<f64>> {
    prop_oneof![
        (-1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0).prop_filter_map(
            "non-zero quaternion",
            |(w, x, y, z)| {
                let q = nalgebra::Quaternion::new(w, x, y, z);
                (q.norm() > 1e-3).then(|| UnitQuaternion::from_quaternion(q))
            }
        ),
        (-3.1f64..3.1, -3.1f64..3.1, prop::bool::ANY).prop_map(|(a, c, up)| {
            let b = if up { 90f64 } else { -90f64 }.to_radians();
            UnitQuaternion::from_euler_angles(c, b, a)
        }),
    ]
}

/// A random tree of `n` joints: joint k's parent is one of 0..k.
fn motion() -> impl Strategy<Value = Motion> {
    (1usize..10, 1usize..5).prop_flat_map(|(n, frames)| {
        (
            prop::collection::vec(any::<prop::sample::Index>(), n),
            prop::collection::vec(prop::array::uniform3(-500.0f64..500.0), n),
            prop::collection::vec(prop::collection::vec(rotation(), n), frames),
            prop::collection::vec(prop::array::uniform3(-3000.0f64..3000.0), frames),
        )
            .prop_map(move |(parents, offsets, rotations, roots)| {
                let mut joints: Vec<MotionJoint> = (0..n)
                    .map(|k| MotionJoint {
                        name: format!("j{k}"),
                        parent: (k > 0).then(|| parents[k].index(k)),
                        offset: if k == 0 { [0.0; 3] } else { offsets[k] },
                        end_site: None,
                        track_link: None,
                    })
                    .collect();
                for k in 0..n {
                    if !joints.iter().any(|j| j.parent == Some(k)) {
                        joints[k].end_site = Some([0.0, 100.0, 0.0]);
                    }
                }
                let frames = rotations.len();
                Motion {
                    joints,
                    fps: 30.0,
                    root_positions: roots,
                    rotations,
                    quality: vec![FrameQuality::default(); frames],
                }
            })
    })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 96, ..ProptestConfig::default() })]

    /// Written as BVH text and read back, every joint and End Site of every
    /// frame lands where the motion's own forward kinematics puts it, and
    /// every local rotation survives the Euler round trip, gimbal lock
    /// included.
    #[test]
    fn bvh_round_trip_on_random_trees(m in motion()) {
        let text = Bvh::from_motion(&m, 1.0).to_text();
        let b = Bvh::parse(Path::new("p.bvh"), &text).unwrap();
        prop_assert_eq!(b.frame_count, m.frame_count());
        prop_assert_eq!(b.joints.len(), m.joints.len());
        for t in 0..m.frame_count() {
            let (want, _) = m.world_positions(t);
            let got = b.world_positions(t);
            let index: Vec<usize> = m.joints.iter().map(|j| b.joint_index(&j.name).unwrap()).collect();
            for (k, w) in want.iter().enumerate() {
                let g = got[index[k]];
                let err = (Vector3::from(*w) - Vector3::from(g)).norm();
                prop_assert!(err < 1e-3, "frame {} joint {}: {:?} vs {:?}", t, k, w, g);
            }
            for (k, q) in m.rotations[t].iter().enumerate() {
                let r = b.local_transform(index[k], t).rotation;
                prop_assert!(r.angle_to(q) < 1e-6, "frame {} joint {}: {}", t, k, r.angle_to(q));
            }
        }
    }

    /// A pixel's back-projected ray passes through the point that projects
    /// to it (lens distortion included).
    #[test]
    fn projection_and_back_projection_agree(
        f in 200.0f64..2000.0, skew in -2.0f64..2.0, c in prop::array::uniform2(100.0f64..900.0),
        k1 in -0.2f64..0.2, p in prop::array::uniform2(-0.002f64..0.002),
        rot in rotation(), t in prop::array::uniform3(-2000.0f64..2000.0),
        cam_point in (prop::array::uniform2(-0.4f64..0.4), 500.0f64..8000.0),
    ) {
        let r: Matrix3<f64> = rot.to_rotation_matrix().into_inner();
        let cam = Camera {
            name: "c".into(),
            width: 1000,
            height: 1000,
            projection: Projection::Pinhole {
                k: Matrix3::new(f, skew, c[0], 0.0, f * 1.01, c[1], 0.0, 0.0, 1.0),
                dist: [k1, 0.0, p[0], p[1], 0.0],
                r,
                t: Vector3::from(t),
            },
        };
        // A point in front of the camera, in world coordinates.
        let ([x, y], z) = cam_point;
        let pc = Vector3::new(x * z, y * z, z);
        let world = r.transpose() * (pc - Vector3::from(t));
        let [u, v] = cam.project(world.into()).unwrap();
        let (centre, dir) = cam.ray(u, v);
        let to = world - centre;
        let off_ray = (to - dir * to.dot(&dir)).norm();
        prop_assert!(off_ray < 1e-6 * z, "{} mm off the ray at depth {}", off_ray, z);
        prop_assert!(to.dot(&dir) > 0.0);
    }

    /// Geodesic sweeps equal a plain heap Dijkstra on random blobs, for all
    /// three connectivities.
    #[test]
    fn geodesic_sweeps_match_dijkstra(
        cells in prop::collection::vec(prop::bool::weighted(0.65), 8 * 7 * 6),
        voxel in 1.0f64..50.0, source in any::<prop::sample::Index>(),
    ) {
        let v: Vec<[i32; 3]> = (0..cells.len())
            .filter(|&i| cells[i])
            .map(|i| [(i % 8) as i32, ((i / 8) % 7) as i32, (i / 56) as i32])
            .collect();
        prop_assume!(!v.is_empty());
        let vol = PointVolume::from_indices([0.0; 3], voxel, v).unwrap();
        for conn in [Connectivity::Six, Connectivity::Eighteen, Connectivity::TwentySix] {
            let g = VoxelGraph::new(&vol, conn);
            let s = source.index(vol.len());
            let a = geodesic_distances(&g, s);
            let b = dijkstra_reference(&g, s);
            for (x, y) in a.iter().zip(&b) {
                if y.is_finite() {
                    prop_assert!((*x as f64 - y).abs() <= 1e-4 * y.max(1.0), "{} vs {}", x, y);
                } else {
                    prop_assert!(x.is_infinite());
                }
            }
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 12, ..ProptestConfig::default() })]

    /// Carving is monotone in the views: adding cameras (every seeing
    /// camera must agree) never adds a voxel that the fewer cameras see,
    /// and asking for more votes never adds a voxel.
    #[test]
    fn carving_is_monotone_in_the_number_of_views(
        frame in 0usize..20, drop in prop::collection::vec(any::<bool>(), 6),
        k in 1usize..6,
    ) {
        let subject = preset("human_jumping_jacks", 20).unwrap();
        let cams = RingRig {
            cameras: 6,
            radius: 4000.0,
            height: 1200.0,
            target: [0.0, 900.0, 0.0],
            focal: 300.0,
            width: 200,
            image_height: 160,
            k1: 0.0,
        }
        .build();
        let masks: Vec<Vec<u8>> = cams.iter().map(|c| subject.silhouette(frame, c)).collect();
        let grid = VoxelGrid::from_bounds([-900.0, 0.0, -900.0], [900.0, 2000.0, 900.0], 50.0).unwrap();
        let params = CarveParams { min_seen: 1, ..CarveParams::default() };
        let carve = |keep: &[usize], min_views: Option<usize>| {
            let rig: Vec<Camera> = keep.iter().map(|&i| cams[i].clone()).collect();
            let c = Carver::new(&rig, grid, CarveParams { min_views, ..params.clone() }).unwrap();
            let views: Vec<MaskView> = keep.iter().map(|&i| MaskView::packed(&masks[i], 200, 160)).collect();
            let v = c.carve(&views).unwrap();
            v.voxels().iter().map(|&x| v.centre_of(x).map(|c| c.round() as i64)).collect::<std::collections::HashSet<[i64; 3]>>()
        };
        let seen_by = |keep: &[usize], c: &[i64; 3]| {
            let p = c.map(|x| x as f64);
            keep.iter().any(|&i| cams[i].pixel_of(p).is_some())
        };
        let all: Vec<usize> = (0..6).collect();
        let some: Vec<usize> = (0..6).filter(|&i| !drop[i]).collect();
        prop_assume!(!some.is_empty());
        let with_all = carve(&all, None);
        let with_some = carve(&some, None);
        for c in &with_all {
            if seen_by(&some, c) {
                prop_assert!(with_some.contains(c), "a camera added the voxel at {:?}", c);
            }
        }
        prop_assert!(!with_all.is_empty());
        let k_votes = carve(&all, Some(k));
        let more_votes = carve(&all, Some(k + 1));
        prop_assert!(more_votes.is_subset(&k_votes), "a vote more added a voxel");
    }
}
