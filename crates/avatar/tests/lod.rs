//! Levels of detail on the shared avatars and kamen.glb: fewer triangles over the same
//! vertices, each level's error how far the original vertices lie from its surface (checked by
//! brute force).

use std::collections::HashMap;
use std::time::Instant;

use glam::Vec3;
use kamen_avatar::Avatar;
use kamen_avatar::lod::{self, AvatarLevels, Level};

fn load(path: &std::path::Path) -> Avatar {
    Avatar::load(&std::fs::read(path).unwrap(), &HashMap::new()).unwrap()
}

/// At most this many of a primitive's vertices are measured (evenly spread): enough to find
/// where a level strays, at a test's cost.
const MEASURED_VERTICES: usize = 3000;

/// The farthest the measured vertices of the original triangles lie from the level's surface,
/// by brute force, and whether every vertex was measured.
fn measured_deviation(positions: &[Vec3], original: &[u32], level: &Level) -> (f32, bool) {
    let tris: Vec<[Vec3; 3]> = level
        .indices
        .chunks_exact(3)
        .map(|t| [0, 1, 2].map(|k| positions[t[k] as usize]))
        .collect();
    let mut used: Vec<u32> = original.to_vec();
    used.sort_unstable();
    used.dedup();
    let stride = used.len().div_ceil(MEASURED_VERTICES);
    let farthest = used
        .iter()
        .step_by(stride)
        .map(|&v| {
            let p = positions[v as usize];
            tris.iter()
                .map(|[a, b, c]| lod::point_triangle_distance(p, *a, *b, *c))
                .fold(f32::INFINITY, f32::min)
        })
        .fold(0.0, f32::max);
    (farthest, stride == 1)
}

/// Pixels per metre of a head drawn in one cell of the 8-avatar grid at 1280×720 (about 250 px
/// for a 0.25 m head), and filling a 720-pixel-high page.
const GRID_OF_8: f32 = 1000.0;
const FULL_PAGE: f32 = 2900.0;

/// Checks every level of `avatar` and returns its triangles drawn at `GRID_OF_8` and
/// `FULL_PAGE`, and all of them.
fn check(name: &str, avatar: &Avatar) -> [usize; 3] {
    let start = Instant::now();
    let levels = AvatarLevels::of(avatar);
    let built_ms = start.elapsed().as_secs_f64() * 1000.0;
    let back = AvatarLevels::from_bytes(&levels.to_bytes()).unwrap();
    let mut drawn = [0usize; 3];
    for (m, mesh) in avatar.meshes.iter().enumerate() {
        for (p, prim) in mesh.primitives.iter().enumerate() {
            let levels = back.of_primitive(m, p);
            let mut last = prim.indices.len();
            let mut last_error = 0.0;
            for level in levels {
                assert!(level.indices.len() < last && level.indices.len() % 3 == 0);
                assert!(
                    level
                        .indices
                        .iter()
                        .all(|&i| (i as usize) < prim.positions.len())
                );
                assert!(
                    level.error.whole >= last_error,
                    "{name}: errors grow with the level"
                );
                // The level's error is the grid search's farthest vertex: no measured vertex is
                // farther, and where all are measured it is the farthest one.
                let (measured, all) = measured_deviation(&prim.positions, &prim.indices, level);
                assert!(
                    measured <= level.error.whole + 1e-6,
                    "{name}: {measured} > {}",
                    level.error.whole
                );
                // By joint: no joint's error exceeds the whole, and a skinned primitive's
                // farthest vertex sets the error of a joint that moves it.
                assert!(level.error.by_joint.iter().all(|&e| e <= level.error.whole));
                if !prim.joints.is_empty() {
                    let top = level.error.by_joint.iter().copied().fold(0.0, f32::max);
                    assert_eq!(top, level.error.whole, "{name}: by-joint errors");
                }
                if all {
                    assert!(
                        level.error.whole - measured <= 1e-6,
                        "{name}: {} > {measured}",
                        level.error.whole
                    );
                }
                last = level.indices.len();
                last_error = level.error.whole;
            }
            let triangles_at = |pixels_per_unit: f32| {
                lod::choose(levels.iter().map(|l| &l.error), pixels_per_unit, &[])
                    .map_or(prim.indices.len(), |i| levels[i].indices.len())
                    / 3
            };
            drawn[0] += triangles_at(GRID_OF_8);
            drawn[1] += triangles_at(FULL_PAGE);
            drawn[2] += prim.indices.len() / 3;
        }
    }
    println!(
        "{name}: {} triangles, {} drawn full-page, {} in a cell of 8; levels built in \
         {built_ms:.1} ms",
        drawn[2], drawn[1], drawn[0]
    );
    drawn
}

#[test]
fn levels_of_real_avatars() {
    let kamen =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/avatars/kamen.glb");
    let [grid, _, all] = check("kamen.glb", &load(&kamen));
    assert!(
        grid * 10 < all * 7,
        "kamen.glb in a cell of 8: {grid} of {all} triangles"
    );
    for name in [
        "valid_white_m_1_casual.plain.glb",
        "valid_asian_f_1_default.plain.glb",
    ] {
        let [grid, _, all] = check(name, &load(&kamen_testdata::avatar_path(name)));
        assert!(
            grid < all,
            "{name} in a cell of 8: {grid} of {all} triangles"
        );
    }
    // Its parts are small: nothing to simplify, nothing changed.
    let [grid, full, all] = check(
        "robot_expressive.glb",
        &load(&kamen_testdata::avatar_path("robot_expressive.glb")),
    );
    assert_eq!((grid, full), (all, all));
}

/// The renderer picks a level by how near the camera comes to a primitive's box as posed: the
/// union of its joints' boxes, each moved by its joint. At rest and with the head turned, that
/// box holds every skinned vertex, whatever the bind space (VALID's is ±1 with centimetre
/// joints; the robot's rest pose is not its bind pose).
#[test]
fn posed_bounds_hold_every_skinned_vertex() {
    use kamen_avatar::skeleton::{
        Bounds, joint_bounds, posed_joint_bounds, skin_positions, union, world_matrices,
    };
    use kamen_avatar::{Face, Pose, Rig};
    let kamen =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/avatars/kamen.glb");
    let mut checked = 0;
    for path in [
        kamen,
        kamen_testdata::avatar_path("valid_white_m_1_casual.plain.glb"),
        kamen_testdata::avatar_path("robot_expressive.glb"),
    ] {
        let avatar = load(&path);
        let rig = Rig::new(&avatar, None).unwrap();
        let mut turned = Pose::rest(&avatar);
        let mut face = Face::default();
        face.head.yaw = 0.6;
        face.head.pitch = -0.35;
        rig.apply(&avatar, &face, &mut turned);
        for pose in [Pose::rest(&avatar), turned] {
            let world = world_matrices(&avatar, &pose.rotations, glam::Mat4::IDENTITY);
            for n in avatar.mesh_nodes() {
                let Some(skin) = avatar.nodes[n].skin.map(|s| &avatar.skins[s]) else {
                    continue;
                };
                let mesh = &avatar.meshes[avatar.nodes[n].mesh.unwrap()];
                for (p, prim) in mesh.primitives.iter().enumerate() {
                    let skinned = skin_positions(&avatar, n, p, &prim.positions, &world);
                    let (moved, scale) = posed_joint_bounds(skin, &joint_bounds(prim), &world);
                    let boxed = union(&moved).unwrap();
                    assert!(scale > 0.0);
                    let slack = 1e-4 * boxed.size().max_element();
                    let outside = skinned
                        .iter()
                        .filter(|v| boxed.distance_to(**v) > slack)
                        .count();
                    assert_eq!(outside, 0, "{}: vertices outside {boxed:?}", path.display());
                    // And no vertex is nearer a camera than the nearest of its joints' boxes
                    // (what choosing a level by joint relies on).
                    let middle = boxed.center();
                    for eye in [
                        middle + Vec3::new(0.0, 0.2, 0.6),
                        middle + Vec3::new(0.5, -0.5, 0.3),
                    ] {
                        let by_slot: HashMap<usize, Bounds> = moved.iter().copied().collect();
                        for (v, (j, w)) in prim.joints.iter().zip(prim.weights.iter()).enumerate() {
                            let nearest_box = (0..4)
                                .filter(|&k| w[k] > 0.0)
                                .map(|k| by_slot[&(j[k] as usize)].distance_to(eye))
                                .fold(f32::INFINITY, f32::min);
                            assert!(
                                skinned[v].distance(eye) + slack >= nearest_box,
                                "{}: vertex {v} nearer than its joints' boxes",
                                path.display()
                            );
                        }
                    }
                    checked += 1;
                }
            }
        }
    }
    assert!(checked > 20, "{checked} skinned primitives");
    // The distance to a box: zero inside, to the nearest face, edge or corner outside.
    let unit = Bounds {
        min: Vec3::ZERO,
        max: Vec3::ONE,
    };
    assert_eq!(unit.distance_to(Vec3::splat(0.5)), 0.0);
    assert!((unit.distance_to(Vec3::new(0.5, 3.0, 0.5)) - 2.0).abs() < 1e-6);
    assert!((unit.distance_to(Vec3::new(2.0, 2.0, 0.5)) - 2f32.sqrt()).abs() < 1e-6);
    let turned = unit.transformed(glam::Mat4::from_rotation_z(std::f32::consts::FRAC_PI_4));
    assert!((turned.size().x - 2f32.sqrt()).abs() < 1e-5);
}
