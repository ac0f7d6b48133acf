//! Levels of detail for drawing an avatar small, as when several share a page: a primitive's
//! triangles simplified by meshoptimizer over the same vertices, so skinning and morph targets
//! apply to every level unchanged. A software GL (SwiftShader) pays per triangle as well as per
//! pixel, and a head a few hundred pixels tall has many triangles smaller than a pixel: the
//! renderer draws the coarsest level whose error stays under a pixel ([`choose`]). Errors are
//! measured at rest; a level keeps a subset of the vertices, which morphs and joints move as in
//! the full mesh.

use glam::Vec3;
use meshoptimizer_rs::{
    Attributes, Positions, SimplifyOptions, SimplifySettings, Workspace, simplify_scale,
    simplify_with_attributes,
};
use serde::{Deserialize, Serialize};

use crate::model::Avatar;
use crate::skeleton::Bounds;

/// One coarser set of triangles over a primitive's vertices.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Level {
    #[serde(with = "crate::pod")]
    pub indices: Vec<u32>,
    pub error: LevelError,
}

/// The mean length of the triangles' edges, in the mesh's units: times the pixels per unit, how
/// big they are drawn (the animator lights a primitive per vertex where they come to a pixel
/// or two). Indices past `positions` count as the origin.
pub fn mean_edge(positions: &[Vec3], indices: &[u32]) -> f32 {
    let triangles = indices.chunks_exact(3);
    let edges = 3 * triangles.len();
    if edges == 0 {
        return 0.0;
    }
    let at = |i: u32| positions.get(i as usize).copied().unwrap_or(Vec3::ZERO);
    let total: f32 = triangles
        .map(|t| {
            let [a, b, c] = [at(t[0]), at(t[1]), at(t[2])];
            a.distance(b) + b.distance(c) + c.distance(a)
        })
        .sum();
    total / edges as f32
}

/// How far a level strays from the full triangles, in the model's units: the farthest any
/// vertex of the full triangles lies from the level's surface (measured: meshoptimizer's own
/// estimate falls up to 8.5× short of it on the shared avatars).
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct LevelError {
    pub whole: f32,
    /// Skinned primitives: the farthest among the vertices each joint moves, by the joint's
    /// slot in the skin (0 where it moves none), so that a body seen from its face is held
    /// to its face's error and not its hands'.
    pub by_joint: Vec<f32>,
}

impl LevelError {
    /// How far, in pixels, the level strays drawn at `whole` pixels per model unit, or, where
    /// both are known, at `by_joint` pixels per unit for each joint's vertices: a vertex lies
    /// no nearer the camera than the nearest of its joints' boxes, and strays no more than any
    /// of its joints' errors.
    pub fn pixels(&self, whole: f32, by_joint: &[f32]) -> f32 {
        if self.by_joint.is_empty() || by_joint.len() < self.by_joint.len() {
            return self.whole * whole;
        }
        self.by_joint
            .iter()
            .zip(by_joint)
            .map(|(e, p)| e * p)
            .fold(0.0, f32::max)
    }
}

/// Primitives below this many triangles are not simplified (eyes, teeth: little to gain).
const MIN_TRIANGLES: usize = 512;
/// Each level aims at this share of the last one's triangles…
const STEP: f32 = 0.5;
/// …and one that keeps more than this share of the last one's is not worth a level.
const MIN_GAIN: f32 = 0.8;
const MAX_LEVELS: usize = 4;
/// Levels that move the surface by more than this share of the primitive's size are not built
/// (at the smallest a head is drawn they would still show), which also bounds the search for
/// each level's error.
const MAX_ERROR_SHARE: f32 = 0.02;

/// How much the normals and the texture coordinates weigh against the surface's movement when
/// meshoptimizer picks the edges to collapse: a normal 0.1 (about 6°) from what the new
/// triangles interpolate costs as much as moving the surface by 3 % of the primitive's size, a
/// texture coordinate 0.01 off as much as 16 %. By position alone the crease of kamen.glb's
/// closed lips, where the surface barely moves but the shading turns, was smoothed and smeared;
/// without the texture coordinates the irises slid across the eyes.
const NORMAL_WEIGHT: f32 = 0.3;
const UV_WEIGHT: f32 = 16.0;

/// How far, in screen pixels, a drawn level may stray from the full triangles.
const MAX_PIXELS: f32 = 1.0;

/// Coarser levels of a primitive's triangles, finest first, with their errors. Borders stay
/// where they are (the lips, the eyelids, the edges of clothes: open edges that animation
/// moves apart), and edges across which the `normals` turn or the `uvs` (texture coordinates)
/// change are collapsed last.
/// `joints` and `weights` are the skinned vertices' (empty for a rigid primitive).
pub fn levels(
    positions: &[Vec3],
    normals: &[Vec3],
    uvs: Option<&[[f32; 2]]>,
    indices: &[u32],
    joints: &[[u16; 4]],
    weights: &[[f32; 4]],
) -> Vec<Level> {
    let mut out = Vec::new();
    if indices.len() / 3 < MIN_TRIANGLES {
        return out;
    }
    let packed: Vec<[f32; 3]> = positions.iter().map(|p| p.to_array()).collect();
    let Ok(size) = simplify_scale(Positions::from_packed(&packed)) else {
        return out;
    };
    let max_error = MAX_ERROR_SHARE * size;
    // Normals, then texture coordinates where there are any, one record a vertex.
    let uvs = uvs.filter(|uvs| uvs.len() == normals.len());
    let width = if uvs.is_some() { 5 } else { 3 };
    let mut records = Vec::with_capacity(normals.len() * width);
    for (i, n) in normals.iter().enumerate() {
        records.extend(n.to_array());
        records.extend(uvs.map(|uvs| uvs[i]).into_iter().flatten());
    }
    let attribute_weights = [
        NORMAL_WEIGHT,
        NORMAL_WEIGHT,
        NORMAL_WEIGHT,
        UV_WEIGHT,
        UV_WEIGHT,
    ];
    let Ok(attributes) = Attributes::from_interleaved(&records, positions.len(), width, width, 0)
    else {
        return out;
    };
    let facing = Facing::of(positions, indices);
    let mut workspace = Workspace::default();
    let mut count = indices.len();
    for _ in 0..MAX_LEVELS {
        let settings = SimplifySettings {
            target_index_count: ((count as f32 * STEP) as usize / 3) * 3,
            target_error: f32::MAX,
            options: SimplifyOptions::LOCK_BORDER | SimplifyOptions::ERROR_ABSOLUTE,
        };
        let Ok(level) = simplify_with_attributes(
            indices,
            Positions::from_packed(&packed),
            attributes,
            &attribute_weights[..width],
            None,
            settings,
            &mut workspace,
        ) else {
            break;
        };
        // Stop where halving no longer pays, or (below) at the first level past the limit by
        // measure — meshoptimizer's estimate counts the normals and texture coordinates too;
        // coarser levels mostly stray further.
        if level.indices.is_empty() || level.indices.len() as f32 > count as f32 * MIN_GAIN {
            break;
        }
        let Some(deviations) = deviations(positions, &facing, indices, &level.indices, max_error)
        else {
            break;
        };
        count = level.indices.len();
        let error = level_error(&deviations, joints, weights);
        // Each level is simplified from the full triangles, and one can stray less than the
        // finer one before it: that one has more triangles and more error, and goes.
        while out
            .last()
            .is_some_and(|l: &Level| l.error.whole > error.whole)
        {
            out.pop();
        }
        out.push(Level {
            indices: level.indices,
            error,
        });
    }
    out
}

/// The ways each vertex's triangles face (their normals by winding), for telling the side of
/// a surface a vertex lies on.
pub struct Facing {
    /// Vertex `v`'s triangles' normals are `normals[start[v]..start[v + 1]]`.
    start: Vec<u32>,
    normals: Vec<Vec3>,
}

impl Facing {
    pub fn of(positions: &[Vec3], indices: &[u32]) -> Facing {
        let mut start = vec![0u32; positions.len() + 1];
        for &v in indices {
            start[v as usize + 1] += 1;
        }
        for v in 0..positions.len() {
            start[v + 1] += start[v];
        }
        let mut filled = start.clone();
        let mut normals = vec![Vec3::ZERO; indices.len()];
        for t in indices.chunks_exact(3) {
            let [a, b, c] = [0, 1, 2].map(|k| positions[t[k] as usize]);
            let n = (b - a).cross(c - a);
            for &v in t {
                normals[filled[v as usize] as usize] = n;
                filled[v as usize] += 1;
            }
        }
        Facing { start, normals }
    }

    /// Whether a triangle with normal `n` faces the way one of vertex `v`'s triangles does: at
    /// a fold both sides do, on one side of a thin sheet only that side.
    pub fn agrees(&self, v: u32, n: Vec3) -> bool {
        let range = self.start[v as usize] as usize..self.start[v as usize + 1] as usize;
        self.normals[range].iter().any(|f| f.dot(n) > 0.0)
    }
}

/// How far each vertex of `original`'s triangles lies from the part of `level`'s surface that
/// faces its way (over the same `positions`, see [`Facing`]), found through a uniform grid of
/// the level's triangles; `None` where one lies `limit` or farther. Facing matters where the
/// surface folds or doubles (the corners of the lips, strands of hair): a level that lays one
/// side onto the other still lies near every vertex, but shows the back where the front was.
fn deviations(
    positions: &[Vec3],
    facing: &Facing,
    original: &[u32],
    level: &[u32],
    limit: f32,
) -> Option<Vec<(u32, f32)>> {
    let grid = Grid::new(positions, level);
    let mut used: Vec<u32> = original.to_vec();
    used.sort_unstable();
    used.dedup();
    used.into_iter()
        .map(|v| {
            let d = grid.distance(positions[v as usize], |n| facing.agrees(v, n), limit);
            (d < limit).then_some((v, d))
        })
        .collect()
}

/// The farthest of the vertices' `deviations`, as a whole and by the joints that move them.
fn level_error(deviations: &[(u32, f32)], joints: &[[u16; 4]], weights: &[[f32; 4]]) -> LevelError {
    let whole = deviations.iter().map(|&(_, d)| d).fold(0.0, f32::max);
    let mut by_joint: Vec<f32> = Vec::new();
    if joints.len() == weights.len() {
        for &(v, d) in deviations {
            let (Some(j), Some(w)) = (joints.get(v as usize), weights.get(v as usize)) else {
                continue;
            };
            for k in (0..4).filter(|&k| w[k] > 0.0) {
                let slot = j[k] as usize;
                if by_joint.len() <= slot {
                    by_joint.resize(slot + 1, 0.0);
                }
                by_joint[slot] = by_joint[slot].max(d);
            }
        }
    }
    LevelError { whole, by_joint }
}

/// Triangles by the cells of a uniform grid their bounding boxes overlap.
struct Grid {
    triangles: Vec<[Vec3; 3]>,
    cells: std::collections::HashMap<[i32; 3], Vec<u32>>,
    cell: f32,
    min: Vec3,
    /// How many cells the grid spans along its longest side.
    extent: i32,
}

impl Grid {
    fn new(positions: &[Vec3], indices: &[u32]) -> Grid {
        let triangles: Vec<[Vec3; 3]> = indices
            .chunks_exact(3)
            .map(|t| [0, 1, 2].map(|k| positions[t[k] as usize]))
            .collect();
        let Bounds { min, max } =
            Bounds::of(triangles.iter().flatten().copied()).unwrap_or(Bounds {
                min: Vec3::ZERO,
                max: Vec3::ZERO,
            });
        // About as many cells on the surface as triangles: a cell the size of an average
        // triangle's edge.
        let mean_edge = triangles
            .iter()
            .map(|[a, b, c]| (a.distance(*b) + b.distance(*c) + c.distance(*a)) / 3.0)
            .sum::<f32>()
            / triangles.len().max(1) as f32;
        let size = (max - min).max_element().max(f32::MIN_POSITIVE);
        let cell = mean_edge.max(size / 256.0).max(f32::MIN_POSITIVE);
        let mut grid = Grid {
            triangles,
            cells: Default::default(),
            cell,
            min,
            extent: (size / cell).ceil() as i32 + 1,
        };
        for (i, t) in grid.triangles.iter().enumerate() {
            let lo = grid.at(t[0].min(t[1]).min(t[2]));
            let hi = grid.at(t[0].max(t[1]).max(t[2]));
            for x in lo[0]..=hi[0] {
                for y in lo[1]..=hi[1] {
                    for z in lo[2]..=hi[2] {
                        grid.cells.entry([x, y, z]).or_default().push(i as u32);
                    }
                }
            }
        }
        grid
    }

    fn at(&self, p: Vec3) -> [i32; 3] {
        ((p - self.min) / self.cell).floor().as_ivec3().to_array()
    }

    /// Distance from `p` to the nearest triangle whose normal `faces` accepts (`limit` where
    /// none is nearer): the cells within `r` of `p`'s, `r` doubling until the nearest found lies
    /// within the searched cube.
    fn distance(&self, p: Vec3, faces: impl Fn(Vec3) -> bool, limit: f32) -> f32 {
        let c = self.at(p);
        let mut best = f32::INFINITY;
        let mut searched = -1;
        let mut r = 1;
        loop {
            for x in c[0] - r..=c[0] + r {
                for y in c[1] - r..=c[1] + r {
                    for z in c[2] - r..=c[2] + r {
                        // Only the shell not searched before.
                        let ring = (x - c[0]).abs().max((y - c[1]).abs()).max((z - c[2]).abs());
                        if ring <= searched {
                            continue;
                        }
                        for &t in self.cells.get(&[x, y, z]).map_or(&[][..], Vec::as_slice) {
                            let [a, b, c] = self.triangles[t as usize];
                            if faces((b - a).cross(c - a)) {
                                best = best.min(point_triangle_distance(p, a, b, c));
                            }
                        }
                    }
                }
            }
            // Everything nearer than `r` cells is in the searched cube.
            let searched_to = r as f32 * self.cell;
            if best <= searched_to || searched_to >= limit || r > self.extent {
                return best.min(limit);
            }
            searched = r;
            r *= 2;
        }
    }
}

/// Distance from `p` to the triangle `abc`.
pub fn point_triangle_distance(p: Vec3, a: Vec3, b: Vec3, c: Vec3) -> f32 {
    let [u, v, w] = closest_on_triangle(p, a, b, c);
    p.distance(a * u + b * v + c * w)
}

/// The point of the triangle `abc` closest to `p`, as weights of `a`, `b` and `c` (Ericson,
/// Real-Time Collision Detection, 5.1.5: the closest point by Voronoi region).
pub fn closest_on_triangle(p: Vec3, a: Vec3, b: Vec3, c: Vec3) -> [f32; 3] {
    let (ab, ac, ap) = (b - a, c - a, p - a);
    let (d1, d2) = (ab.dot(ap), ac.dot(ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return [1.0, 0.0, 0.0];
    }
    let bp = p - b;
    let (d3, d4) = (ab.dot(bp), ac.dot(bp));
    if d3 >= 0.0 && d4 <= d3 {
        return [0.0, 1.0, 0.0];
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let t = d1 / (d1 - d3);
        return [1.0 - t, t, 0.0];
    }
    let cp = p - c;
    let (d5, d6) = (ab.dot(cp), ac.dot(cp));
    if d6 >= 0.0 && d5 <= d6 {
        return [0.0, 0.0, 1.0];
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let t = d2 / (d2 - d6);
        return [1.0 - t, 0.0, t];
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && d4 - d3 >= 0.0 && d5 - d6 >= 0.0 {
        let t = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return [0.0, 1.0 - t, t];
    }
    let denom = 1.0 / (va + vb + vc);
    let (v, w) = (vb * denom, vc * denom);
    [1.0 - v - w, v, w]
}

/// The level to draw, given the levels' errors and where the primitive is drawn (screen pixels
/// per model unit, see [`LevelError::pixels`]): the coarsest that strays under [`MAX_PIXELS`],
/// `None` for the full triangles.
pub fn choose<'a>(
    errors: impl DoubleEndedIterator<Item = &'a LevelError> + ExactSizeIterator,
    whole: f32,
    by_joint: &[f32],
) -> Option<usize> {
    errors
        .into_iter()
        .rposition(|e| e.pixels(whole, by_joint) <= MAX_PIXELS)
}

/// The levels of every primitive of an avatar, by mesh and primitive.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct AvatarLevels {
    pub meshes: Vec<Vec<Vec<Level>>>,
}

impl AvatarLevels {
    pub fn of(avatar: &Avatar) -> AvatarLevels {
        let meshes = avatar
            .meshes
            .iter()
            .map(|m| {
                m.primitives
                    .iter()
                    .map(|p| {
                        levels(
                            &p.positions,
                            &p.normals,
                            p.uvs.as_deref(),
                            &p.indices,
                            &p.joints,
                            &p.weights,
                        )
                    })
                    .collect()
            })
            .collect();
        AvatarLevels { meshes }
    }

    /// Compact bytes, for the page's loader worker to send them to the page.
    pub fn to_bytes(&self) -> Vec<u8> {
        postcard::to_allocvec(self).expect("levels always serialize")
    }

    pub fn from_bytes(bytes: &[u8]) -> Result<AvatarLevels, String> {
        postcard::from_bytes(bytes)
            .map_err(|e| format!("the levels of detail do not read back: {e}"))
    }

    /// The levels of `mesh`'s `primitive` (none if it has none or the indices are unknown).
    pub fn of_primitive(&self, mesh: usize, primitive: usize) -> &[Level] {
        self.meshes
            .get(mesh)
            .and_then(|m| m.get(primitive))
            .map_or(&[], Vec::as_slice)
    }
}
