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

/// What a level changes at the measured vertices of the original triangles (found by brute
/// force): the farthest any lies from the part of the level's surface facing its way, the
/// angles (degrees) between each one's normal and the level's normal at its nearest point there
/// (the level's triangles shade with the same vertex normals, interpolated), and whether every
/// vertex was measured.
struct Measured {
    farthest: f32,
    normal_degrees: Vec<f32>,
    all: bool,
}

fn measure(positions: &[Vec3], normals: &[Vec3], original: &[u32], level: &Level) -> Measured {
    let tris: Vec<[u32; 3]> = level
        .indices
        .chunks_exact(3)
        .map(|t| [t[0], t[1], t[2]])
        .collect();
    let mut used: Vec<u32> = original.to_vec();
    used.sort_unstable();
    used.dedup();
    let stride = used.len().div_ceil(MEASURED_VERTICES);
    let mut farthest = 0.0f32;
    let mut normal_degrees = Vec::new();
    let facing = lod::Facing::of(positions, original);
    for &v in used.iter().step_by(stride) {
        let p = positions[v as usize];
        let (distance, nearest) = tris
            .iter()
            .filter_map(|t| {
                let [a, b, c] = t.map(|i| positions[i as usize]);
                facing.agrees(v, (b - a).cross(c - a)).then(|| {
                    let weights = lod::closest_on_triangle(p, a, b, c);
                    (
                        p.distance(a * weights[0] + b * weights[1] + c * weights[2]),
                        (t, weights),
                    )
                })
            })
            .min_by(|x, y| x.0.total_cmp(&y.0))
            .expect("a level faces every way its vertices do");
        farthest = farthest.max(distance);
        let (t, w) = nearest;
        let n = (0..3).map(|k| normals[t[k] as usize] * w[k]).sum::<Vec3>();
        let original = normals[v as usize];
        if n.length() > 1e-6 && original.length() > 1e-6 {
            normal_degrees.push(n.angle_between(original).to_degrees());
        }
    }
    Measured {
        farthest,
        normal_degrees,
        all: stride == 1,
    }
}

/// Where a level's normals stray, in degrees.
struct Percentiles {
    p50: f32,
    p90: f32,
    p99: f32,
}

impl Percentiles {
    fn of(mut degrees: Vec<f32>) -> Percentiles {
        degrees.sort_by(f32::total_cmp);
        let at = |q: f32| {
            degrees
                .get(((degrees.len().max(1) - 1) as f32 * q) as usize)
                .copied()
                .unwrap_or(0.0)
        };
        Percentiles {
            p50: at(0.5),
            p90: at(0.9),
            p99: at(0.99),
        }
    }
}

impl std::fmt::Display for Percentiles {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{:.1}° / {:.1}° / {:.1}° (median / 90th / 99th percentile)",
            self.p50, self.p90, self.p99
        )
    }
}

/// Pixels per metre of a head drawn in one cell of the 8-avatar grid at 1280×720 (about 250 px
/// for a 0.25 m head), and filling a 720-pixel-high page.
const GRID_OF_8: f32 = 1000.0;
const FULL_PAGE: f32 = 2900.0;
/// A head some 60 pixels tall.
const SMALL: f32 = 250.0;

/// Checks every level of `avatar` (with `shading_limit`, the 90th percentile of its large
/// primitives' normal changes, in degrees) and returns its triangles drawn at `GRID_OF_8`,
/// `FULL_PAGE` and `SMALL`, and all of them.
fn check(name: &str, avatar: &Avatar, shading_limit: Option<f32>) -> [usize; 4] {
    let start = Instant::now();
    let levels = AvatarLevels::of(avatar);
    let built_ms = start.elapsed().as_secs_f64() * 1000.0;
    let back = AvatarLevels::from_bytes(&levels.to_bytes()).unwrap();
    let mut drawn = [0usize; 4];
    for (m, mesh) in avatar.meshes.iter().enumerate() {
        for (p, prim) in mesh.primitives.iter().enumerate() {
            let levels = back.of_primitive(m, p);
            let mut last = prim.indices.len();
            let mut last_error = 0.0;
            let mut shadings = Vec::new();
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
                let Measured {
                    farthest: measured,
                    normal_degrees,
                    all,
                } = measure(&prim.positions, &prim.normals, &prim.indices, level);
                assert!(
                    measured <= level.error.whole + 1e-6,
                    "{name}: {measured} > {}",
                    level.error.whole
                );
                let shading = Percentiles::of(normal_degrees);
                println!(
                    "{name}: mesh {m} primitive {p}, {} of {} triangles, {:.2} mm off: normals \
                     off by {shading}",
                    level.indices.len() / 3,
                    prim.indices.len() / 3,
                    level.error.whole * 1000.0
                );
                shadings.push(shading);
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
            // The simplifier weighs normals: where a large primitive is drawn at a level, nine
            // in ten vertices keep their shading within a few degrees (by position alone
            // kamen's face went to 5.4° and 17°, and its closed lips' crease smeared).
            for pixels_per_unit in [GRID_OF_8, FULL_PAGE] {
                let chosen = lod::choose(levels.iter().map(|l| &l.error), pixels_per_unit, &[]);
                if let (Some(limit), Some(i)) = (shading_limit, chosen)
                    && prim.indices.len() / 3 >= 2048
                {
                    assert!(
                        shadings[i].p90 <= limit,
                        "{name}: mesh {m} primitive {p} at {pixels_per_unit} px/m: normals off \
                         by {}",
                        shadings[i]
                    );
                }
            }
            drawn[0] += triangles_at(GRID_OF_8);
            drawn[1] += triangles_at(FULL_PAGE);
            drawn[2] += triangles_at(SMALL);
            drawn[3] += prim.indices.len() / 3;
        }
    }
    println!(
        "{name}: {} triangles, {} drawn full-page, {} in a cell of 8, {} with a 60-pixel head; \
         levels built in {built_ms:.1} ms",
        drawn[3], drawn[1], drawn[0], drawn[2]
    );
    drawn
}

#[test]
fn levels_of_real_avatars() {
    let kamen =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/avatars/kamen.glb");
    let [grid, _, _, all] = check("kamen.glb", &load(&kamen), Some(8.0));
    assert!(
        grid * 10 < all * 7,
        "kamen.glb in a cell of 8: {grid} of {all} triangles"
    );
    for name in [
        "valid_white_m_1_casual.plain.glb",
        "valid_asian_f_1_default.plain.glb",
    ] {
        // Here a level is picked by the whole body's error, which its hands and clothes set;
        // the renderer picks by each joint's (the browser's layout test counts those).
        let [_, _, small, all] = check(name, &load(&kamen_testdata::avatar_path(name)), None);
        assert!(
            small * 10 < all * 7,
            "{name} with a 60-pixel head: {small} of {all} triangles"
        );
    }
    // Its parts are small: nothing to simplify, nothing changed.
    let [grid, full, small, all] = check(
        "robot_expressive.glb",
        &load(&kamen_testdata::avatar_path("robot_expressive.glb")),
        None,
    );
    assert_eq!((grid, full, small), (all, all, all));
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

#[test]
fn mean_edge_of_triangles() {
    let positions = [Vec3::ZERO, Vec3::X, Vec3::Y, Vec3::new(0.0, 0.0, 2.0)];
    // Edges 1, √2, 1 and 1, √5, 2.
    let two = lod::mean_edge(&positions, &[0, 1, 2, 0, 1, 3]);
    let expected = (1.0 + 2f32.sqrt() + 1.0 + 1.0 + 5f32.sqrt() + 2.0) / 6.0;
    assert!((two - expected).abs() < 1e-6, "{two} against {expected}");
    // A trailing partial triangle is no triangle; none at all measure 0.
    assert_eq!(
        lod::mean_edge(&positions, &[0, 1, 2, 3]),
        lod::mean_edge(&positions, &[0, 1, 2])
    );
    assert_eq!(lod::mean_edge(&positions, &[]), 0.0);
}
