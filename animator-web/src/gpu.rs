//! GPU side of an avatar: its primitives (see [`crate::geometry`]) posed each frame, their
//! levels of detail chosen, drawn with the avatar's materials.

use std::cell::RefCell;
use std::rc::Rc;

use glam::{Mat4 as GMat4, Vec3 as GVec3};
use kamen_avatar::skeleton::{self, Bounds};
use kamen_avatar::spring::SpringState;
use kamen_avatar::{Avatar, Morpher, Pose, Rig, Timeline, world_matrices};
use three_d::*;

use crate::geometry::{Lighting, SkinTexture, SkinnedGeometry};
use crate::joints::JointTexture;
use crate::mtoon::{MToonSurface, MToonTextures, Outlined, SceneLights};
use crate::program::DrawCache;
use crate::stats::Triangles;
use crate::surface::Surface;

struct Draw {
    node: usize,
    mesh: usize,
    primitive: usize,
    geometry: SkinnedGeometry,
    material: usize,
    morpher: Option<Morpher>,
    /// Drawn in the first, opaque part of the order, sorted nearest first each frame.
    opaque: bool,
    /// The primitive's bounding box in its mesh's space (rigid meshes).
    bounds: Bounds,
    /// Skinned: the box of the vertices each joint moves, by skin slot.
    joint_bounds: Vec<(usize, Bounds)>,
}

/// Where a draw is in the world this frame.
struct Placed {
    /// The box holding its vertices as posed.
    bounds: Bounds,
    /// Skinned: each joint's box as posed, by skin slot.
    joints: Vec<(usize, Bounds)>,
    /// The largest scale its mesh is drawn at (world units per model unit; exporters often
    /// scale the armature, e.g. centimetres).
    scale: f32,
}

impl Placed {
    /// Screen pixels per model unit where the draw comes nearest `camera` (infinite with the
    /// camera inside its box), as a whole and by joint slot, for
    /// [`kamen_avatar::lod::LevelError::pixels`].
    fn pixels_per_unit(&self, camera: &Camera) -> (f32, Vec<f32>) {
        let p = camera.position();
        let eye = GVec3::new(p.x, p.y, p.z);
        // The projection's y scale is 1 / tan(fov / 2): half the viewport's height per world
        // unit at distance 1.
        let half_height = camera.viewport().height as f32 * camera.projection().y.y / 2.0;
        let at = |b: &Bounds| half_height * self.scale / b.distance_to(eye).max(1e-6);
        let mut by_joint = vec![
            0.0;
            self.joints
                .iter()
                .map(|(slot, _)| slot + 1)
                .max()
                .unwrap_or(0)
        ];
        for (slot, b) in &self.joints {
            by_joint[*slot] = at(b);
        }
        (at(&self.bounds), by_joint)
    }
}

/// Below this mean edge on screen (pixels), a surface that can be is lit per vertex
/// (skinned.vert's `VERTEX_LIGHTING`): its triangles' corners are so near that the light
/// between them is what they interpolate, and a software GL (SwiftShader) runs the fragment
/// shader for every 2×2 block of pixels each triangle touches.
const VERTEX_LIGHTING_BELOW: f32 = 12.0;

/// The key of kamen's program drawing with `surface` a primitive whose vertex shader blends
/// `influences` joint slots, lit as `lighting` says.
fn program_key(influences: u8, lighting: Lighting, surface: &Surface) -> (u16, u16) {
    (
        u16::from(influences) | (lighting as u16) << 8,
        surface.kind(),
    )
}

/// That program's sources: vertex, fragment and what it draws (for errors).
fn program_sources(
    influences: u8,
    lighting: Lighting,
    surface: &Surface,
    material: usize,
    lights: &[&dyn Light],
) -> (String, String, String) {
    let fragment = match lighting {
        Lighting::Pixel => surface.material().fragment_shader_source(lights),
        _ => surface.vertex_lit_fragment_source(),
    };
    (
        SkinnedGeometry::vertex_source(influences, lighting),
        fragment,
        format!("material {material} ({:#x})", surface.kind()),
    )
}

/// How `surface` is lit on a primitive whose edges come to `edge_pixels` on screen.
fn lighting(surface: &Surface, edge_pixels: f32) -> Lighting {
    if !surface.lights_per_vertex() || edge_pixels >= VERTEX_LIGHTING_BELOW {
        Lighting::Pixel
    } else if surface.two_sided() {
        Lighting::VertexTwoSided
    } else {
        Lighting::Vertex
    }
}

/// Draws `draw` with kamen's program for its surface (made the first time it is needed), lit
/// as `lighting` says.
#[allow(clippy::too_many_arguments)]
fn draw_plain(
    cache: &DrawCache,
    draw: &Draw,
    surface: &Surface,
    lighting: Lighting,
    camera: &Camera,
    lights: &[&dyn Light],
    scene: &SceneLights,
    view_projection: &[f32; 16],
) {
    let influences = draw.geometry.influences();
    let program = cache.program(program_key(influences, lighting, surface), || {
        program_sources(influences, lighting, surface, draw.material, lights)
    });
    // A shader that does not build is a bug (see `geometry::render_or_panic`).
    let program = program.unwrap_or_else(|e| panic!("{e}"));
    cache.state.use_program(&program);
    cache
        .state
        .set_states(camera.viewport(), surface.material().render_states());
    surface.use_uniforms(&program, &cache.state, camera, scene);
    draw.geometry.draw(&cache.state, &program, view_projection);
}

/// An avatar on the GPU with its mapping, pose and jitter buffer.
pub struct GpuAvatar {
    pub avatar: Avatar,
    pub rig: Rig,
    pub pose: Pose,
    pub timeline: Timeline,
    pub placement: GMat4,
    pub world: Vec<GMat4>,
    /// Head bounds at rest without placement (for framing).
    pub rest_head: Bounds,
    /// Opaque draws sorted by material (fewer program and texture switches), then the blended
    /// ones in file order.
    draws: Vec<Draw>,
    /// The joint texture of each skin a mesh node uses.
    skins: Vec<Option<Rc<RefCell<SkinTexture>>>>,
    materials: Vec<Surface>,
    fallback_material: Surface,
    /// VRM materials drawn with MToon (by material index), and their textures.
    mtoon: Vec<Option<MToonSurface>>,
    mtoon_textures: MToonTextures,
    /// The VRM's spring bones, simulated at their own fixed step.
    springs: Option<SpringState>,
    last_update_us: Option<u64>,
    /// Nodes and morph targets the mapping drives (what the test hook reports).
    pub driven_nodes: Vec<usize>,
    pub driven_targets: Vec<(usize, usize)>,
    /// Whether the loader worker's levels of detail have arrived.
    pub has_levels: bool,
}

impl GpuAvatar {
    /// Uploads `avatar`; `vrm` draws its VRM materials with MToon and swings its spring bones.
    /// `cache` starts linking the programs it draws with (under the page's `lights`) first.
    /// Fails when a skin needs more joints than the GPU's textures hold.
    pub fn new(
        context: &Context,
        cache: &DrawCache,
        lights: &[&dyn Light],
        avatar: Avatar,
        rig: Rig,
        vrm: bool,
    ) -> Result<Self, String> {
        // SAFETY: a plain query of the current WebGL2 context.
        let max_texture_size =
            unsafe { context.get_parameter_i32(context::MAX_TEXTURE_SIZE) }.max(1) as u32;
        let placeholder =
            Texture2DRef::from_texture(Texture2D::new(context, &CpuTexture::default()));
        let materials: Vec<Surface> = avatar
            .materials
            .iter()
            .map(|m| Surface::new(context, m, &avatar.images, &placeholder))
            .collect::<Result<_, _>>()?;
        let fallback_material = Surface::fallback(context, &placeholder);
        let mut mtoon_textures = MToonTextures::new(context);
        let mtoon: Vec<Option<MToonSurface>> = avatar
            .materials
            .iter()
            .map(|m| {
                vrm.then(|| MToonSurface::new(m, &avatar.images, &mut mtoon_textures))
                    .flatten()
            })
            .collect();
        let springs = (vrm && !avatar.springs.is_empty()).then(|| SpringState::new(&avatar));
        let mut skins: Vec<Option<Rc<RefCell<SkinTexture>>>> = vec![None; avatar.skins.len()];
        let mut draws = Vec::new();
        for node in avatar.mesh_nodes() {
            let mesh = avatar.nodes[node].mesh.expect("a mesh node");
            let skin = match avatar.nodes[node].skin {
                Some(s) => Some(match &skins[s] {
                    Some(texture) => texture.clone(),
                    None => {
                        let layout = JointTexture::for_joints(
                            avatar.skins[s].joints.len(),
                            max_texture_size,
                        )?;
                        let texture = Rc::new(RefCell::new(SkinTexture::new(context, layout)?));
                        skins[s] = Some(texture.clone());
                        texture
                    }
                }),
                None => None,
            };
            for (pi, prim) in avatar.meshes[mesh].primitives.iter().enumerate() {
                let material = prim.material.unwrap_or(usize::MAX);
                // Its program first: the GPU process compiles it while the vertices are
                // uploaded, where compiles asked for at the first draw were waited for one by
                // one (~75 ms of kamen.glb's first frame on software GL). MToon's are three-d's.
                if mtoon.get(material).is_none_or(Option::is_none) {
                    let surface = materials.get(material).unwrap_or(&fallback_material);
                    let influences = SkinnedGeometry::influences_of(prim, skin.is_some());
                    cache.prepare(program_key(influences, Lighting::Pixel, surface), || {
                        program_sources(influences, Lighting::Pixel, surface, material, lights)
                    })?;
                }
                draws.push(Draw {
                    node,
                    mesh,
                    primitive: pi,
                    geometry: SkinnedGeometry::new(context, prim, skin.clone())?,
                    material,
                    morpher: (!prim.targets.is_empty()).then(|| Morpher::new(prim)),
                    opaque: true,
                    bounds: Bounds::of(prim.positions.iter().copied()).unwrap_or(Bounds {
                        min: GVec3::ZERO,
                        max: GVec3::ZERO,
                    }),
                    joint_bounds: if skin.is_some() {
                        skeleton::joint_bounds(prim)
                    } else {
                        Vec::new()
                    },
                });
            }
        }
        // Drawn in this order: opaque then blended (MToon ones in their render queue, as
        // three-vrm sorts them), opaque ones grouped by program and material (fewer switches);
        // the sort is stable, so blended draws otherwise keep the file's order.
        draws.sort_by_key(|d| {
            let toon = mtoon.get(d.material).and_then(Option::as_ref);
            let plain = materials.get(d.material).unwrap_or(&fallback_material);
            let transparent = toon.map_or(plain.transparent, MToonSurface::transparent);
            let queue = toon.map_or(0, MToonSurface::render_order);
            let program = if transparent { 0 } else { plain.kind() };
            let material = if transparent { 0 } else { d.material };
            (transparent, queue, program, material)
        });
        for d in &mut draws {
            let toon = mtoon.get(d.material).and_then(Option::as_ref);
            let plain = materials.get(d.material).unwrap_or(&fallback_material);
            d.opaque = !toon.map_or(plain.transparent, MToonSurface::transparent);
        }
        let head = rig.head;
        let rest_head = kamen_avatar::head_bounds(&avatar, head, GMat4::IDENTITY)
            .map(|(h, _)| h)
            .unwrap_or(Bounds {
                min: GVec3::splat(-0.1),
                max: GVec3::splat(0.1),
            });
        let mut driven_nodes: Vec<usize> = rig.bones.iter().map(|b| b.node).collect();
        driven_nodes.sort_unstable();
        driven_nodes.dedup();
        // Morph targets the mapping moves, directly or through VRM expressions; eye bones a
        // VRM's lookAt turns.
        let mut driven_targets: Vec<(usize, usize)> = rig
            .morphs
            .iter()
            .flat_map(|m| m.binds.iter().map(|&(mesh, t, _)| (mesh, t)))
            .chain(rig.expressions.iter().flat_map(|d| {
                avatar.expressions[d.expression]
                    .binds
                    .iter()
                    .map(|&(mesh, t, _)| (mesh, t))
            }))
            .collect();
        if avatar.look_at.is_some() && rig.vrm {
            driven_nodes.extend(
                ["leftEye", "rightEye"]
                    .iter()
                    .filter_map(|b| avatar.humanoid.get(*b)),
            );
            driven_nodes.sort_unstable();
            driven_nodes.dedup();
        }
        driven_targets.sort_unstable();
        driven_targets.dedup();
        let pose = Pose::rest(&avatar);
        let world = world_matrices(&avatar, &pose.rotations, GMat4::IDENTITY);
        Ok(GpuAvatar {
            avatar,
            rig,
            pose,
            timeline: Timeline::default(),
            placement: GMat4::IDENTITY,
            world,
            rest_head,
            draws,
            skins,
            materials,
            fallback_material,
            mtoon,
            mtoon_textures,
            springs,
            last_update_us: None,
            driven_nodes,
            driven_targets,
            has_levels: false,
        })
    }

    /// Samples the jitter buffer, poses the avatar, re-blends changed morphs (uploading only
    /// the vertices that moved) and uploads each skin's joint matrices once.
    pub fn update(&mut self, now_us: u64) {
        if let Some(face) = self.timeline.sample(now_us) {
            self.rig.apply(&self.avatar, &face, &mut self.pose);
        }
        // Springs and UV animation run on the page's clock (a stalled tab skips ahead).
        let dt = self
            .last_update_us
            .map_or(0.0, |last| now_us.saturating_sub(last) as f32 * 1e-6);
        self.last_update_us = Some(now_us);
        if let Some(springs) = &mut self.springs {
            springs.advance(&self.avatar, &mut self.pose.rotations, dt);
        }
        for (i, surface) in self.mtoon.iter_mut().enumerate() {
            if let Some(surface) = surface {
                let shift = self
                    .pose
                    .expressions
                    .materials
                    .get(i)
                    .and_then(Option::as_ref);
                surface.update(shift, dt);
            }
        }
        self.world = world_matrices(&self.avatar, &self.pose.rotations, self.placement);
        for (skin, texture) in self.avatar.skins.iter().zip(&self.skins) {
            if let Some(texture) = texture {
                // glTF ignores a skinned mesh node's own transform: joints place the vertices.
                let joints = skin
                    .joints
                    .iter()
                    .zip(&skin.inverse_bind_matrices)
                    .map(|(&j, ibm)| self.world[j] * *ibm);
                texture.borrow_mut().upload(joints);
            }
        }
        for draw in &mut self.draws {
            let prim = &self.avatar.meshes[draw.mesh].primitives[draw.primitive];
            if let Some(morpher) = &mut draw.morpher
                && let Some(range) = morpher.update(prim, &self.pose.weights[draw.mesh])
            {
                draw.geometry.set_morphed(morpher, range);
            }
            if draw.geometry.skin.is_none() {
                draw.geometry.set_model(self.world[draw.node]);
            }
        }
    }

    /// Draws the avatar through `camera`; returns the triangles drawn (each draw once).
    /// `lights` are the page's, the ambient one first, and `scene` the same as MToon takes them;
    /// without `vertex_lighting`, every surface is lit per pixel however small.
    pub fn render(
        &self,
        cache: &DrawCache,
        camera: &Camera,
        lights: &[&dyn Light],
        scene: &SceneLights,
        vertex_lighting: bool,
    ) -> Triangles {
        // In the order sorted at creation, but the opaque draws nearest first, as three.js
        // orders them: a GPU rejects the hidden fragments of later draws by depth before
        // shading them, so a face drawn before the head behind it saves shading. (SwiftShader
        // does not: it tests depth after the fragment shader, whatever the order; see README.)
        // MToon outlines right after their surfaces.
        let placed: Vec<Placed> = self.draws.iter().map(|d| self.placed(d)).collect();
        let view_projection =
            GMat4::from_cols_array_2d(&(camera.projection() * camera.view()).into())
                .to_cols_array();
        let mut triangles = Triangles::default();
        for i in self.draw_order(camera, &placed) {
            let draw = &self.draws[i];
            let pixels_per_unit = placed[i].pixels_per_unit(camera);
            let whole = pixels_per_unit.0;
            let chosen = draw.geometry.choose_level(pixels_per_unit);
            triangles += chosen;
            match self.mtoon_of(draw.material) {
                Some(surface) => {
                    for pass in surface.surface_passes(&self.mtoon_textures, scene) {
                        draw.geometry.render_with_material(&pass, camera, lights);
                    }
                    if surface.has_outline() {
                        let outline = surface.pass(&self.mtoon_textures, scene, true);
                        let hull = Outlined {
                            geometry: &draw.geometry,
                            context: &draw.geometry.context,
                        };
                        hull.render_with_material(&outline, camera, lights);
                    }
                    // three-d drew it with its own program, textures and states.
                    cache.state.forget();
                }
                None => {
                    let surface = self
                        .materials
                        .get(draw.material)
                        .unwrap_or(&self.fallback_material);
                    let lighting = if vertex_lighting {
                        lighting(surface, draw.geometry.edge_pixels(whole))
                    } else {
                        Lighting::Pixel
                    };
                    if lighting != Lighting::Pixel {
                        triangles.lit_per_vertex += chosen.drawn;
                    }
                    draw_plain(
                        cache,
                        draw,
                        surface,
                        lighting,
                        camera,
                        lights,
                        scene,
                        &view_projection,
                    );
                }
            }
        }
        triangles
    }

    /// Indices into `draws`: the opaque ones by distance from `camera` (a stable sort, so
    /// equally near draws keep their grouping by program and material), then the blended ones.
    fn draw_order(&self, camera: &Camera, placed: &[Placed]) -> Vec<usize> {
        let view = GMat4::from_cols_array_2d(&camera.view().into());
        let opaque = self.draws.iter().take_while(|d| d.opaque).count();
        let depth: Vec<f32> = placed[..opaque]
            .iter()
            .map(|p| -view.transform_point3(p.bounds.center()).z)
            .collect();
        let mut order: Vec<usize> = (0..opaque).collect();
        order.sort_by(|&a, &b| depth[a].total_cmp(&depth[b]));
        order.extend(opaque..self.draws.len());
        order
    }

    /// Where a draw is as posed this frame.
    fn placed(&self, d: &Draw) -> Placed {
        let skin = self.avatar.nodes[d.node]
            .skin
            .map(|s| &self.avatar.skins[s]);
        if let (Some(_), Some(skin)) = (&d.geometry.skin, skin) {
            let (joints, scale) = skeleton::posed_joint_bounds(skin, &d.joint_bounds, &self.world);
            if let Some(bounds) = skeleton::union(&joints) {
                return Placed {
                    bounds,
                    joints,
                    scale,
                };
            }
        }
        let world = self.world[d.node];
        Placed {
            bounds: d.bounds.transformed(world),
            joints: Vec::new(),
            scale: skeleton::max_scale(world),
        }
    }

    /// Attaches the levels of detail the loader worker built.
    pub fn set_levels(&mut self, levels: &kamen_avatar::lod::AvatarLevels) -> Result<(), String> {
        for d in &mut self.draws {
            d.geometry
                .set_levels(levels.of_primitive(d.mesh, d.primitive))?;
        }
        self.has_levels = true;
        Ok(())
    }

    fn mtoon_of(&self, material: usize) -> Option<&MToonSurface> {
        self.mtoon.get(material).and_then(Option::as_ref)
    }

    /// The driven values for the newest received frame, as one JSON object (for the trace):
    /// what the pose becomes once the renderer reaches that frame, whatever its frame rate.
    pub fn trace_entry(&self, seq: u64, t_us: u64, received_us: u64) -> serde_json::Value {
        let mut pose = Pose::rest(&self.avatar);
        self.rig
            .apply(&self.avatar, self.timeline.newest(), &mut pose);
        let morphs: serde_json::Map<String, serde_json::Value> = self
            .driven_targets
            .iter()
            .map(|&(mesh, t)| {
                let name = self.avatar.meshes[mesh].target_names[t].clone();
                (name, pose.weights[mesh][t].into())
            })
            .collect();
        let bones: serde_json::Map<String, serde_json::Value> = self
            .driven_nodes
            .iter()
            .map(|&n| {
                let q = pose.rotations[n];
                (
                    self.avatar.nodes[n].name.clone(),
                    serde_json::json!([q.x, q.y, q.z, q.w]),
                )
            })
            .collect();
        serde_json::json!({
            "seq": seq, "t_us": t_us, "received_us": received_us,
            "morphs": morphs, "bones": bones,
        })
    }

    /// Everything this avatar's next draw uses, for [`crate::snapshot`]: local rotations of
    /// every node, morph weights of every mesh, placement, expressions after their overrides,
    /// each MToon material's UV animation offsets.
    pub fn snapshot(&self) -> serde_json::Value {
        let rotations: Vec<[f32; 4]> = self.pose.rotations.iter().map(|q| q.to_array()).collect();
        let expressions: serde_json::Map<String, serde_json::Value> = self
            .avatar
            .expressions
            .iter()
            .zip(&self.pose.expressions.applied)
            .map(|(e, w)| (e.name.clone(), (*w).into()))
            .collect();
        serde_json::json!({
            "rotations": rotations,
            "weights": self.pose.weights,
            "placement": self.placement.to_cols_array(),
            "expressions": expressions,
            "uv_animation": self.mtoon.iter().map(|m| m.as_ref().map(MToonSurface::uv_animation)).collect::<Vec<_>>(),
        })
    }

    /// The VRM expressions' weights after their overrides (`None` without VRM expressions).
    pub fn expression_weights(&self) -> Option<Vec<(&str, f32)>> {
        (self.rig.vrm && !self.avatar.expressions.is_empty()).then(|| {
            self.avatar
                .expressions
                .iter()
                .zip(&self.pose.expressions.applied)
                .map(|(e, w)| (e.name.as_str(), *w))
                .collect()
        })
    }

    /// The lookAt's yaw and pitch (degrees) this frame.
    pub fn gaze(&self) -> Option<[f32; 2]> {
        self.pose.expressions.gaze
    }

    /// World position of the head: the head bone, else the centre of the rest head bounds.
    pub fn head_position(&self) -> GVec3 {
        match self.rig.head {
            Some(h) => self.world[h].transform_point3(GVec3::ZERO),
            None => self.placement.transform_point3(self.rest_head.center()),
        }
    }

    /// Radius of the head after placement.
    pub fn head_radius(&self) -> f32 {
        self.rest_head.size().max_element() * 0.5 * skeleton::max_scale(self.placement)
    }
}
