//! GPU side of an avatar: a three-d `Geometry` that skins in its vertex shader (joint matrices
//! in a float texture) over CPU-morphed vertices, drawn with the avatar's materials.

use glam::{Mat4 as GMat4, Vec3 as GVec3};
use kamen_avatar::skeleton::Bounds;
use kamen_avatar::{Avatar, Morpher, Pose, Rig, Timeline, joint_matrices, world_matrices};
use three_d::*;

use crate::joints::JointTexture;
use crate::surface::Surface;

fn v3(v: GVec3) -> Vec3 {
    vec3(v.x, v.y, v.z)
}

fn m4(m: GMat4) -> Mat4 {
    Mat4::from(m.to_cols_array_2d())
}

/// Linear blend skinning over CPU-morphed positions and normals.
pub struct SkinnedGeometry {
    context: Context,
    positions: VertexBuffer<Vec3>,
    normals: VertexBuffer<Vec3>,
    uvs: VertexBuffer<Vec2>,
    indices: ElementBuffer<u32>,
    skin: Option<SkinBuffers>,
    model: Mat4,
}

struct SkinBuffers {
    joints: VertexBuffer<Vec4>,
    weights: VertexBuffer<Vec4>,
    /// RGBA32F, 4 texels (the matrix's columns) per joint, laid out by `layout`.
    texture: Texture2D,
    layout: JointTexture,
    texels: Vec<[f32; 4]>,
}

impl SkinnedGeometry {
    fn new(
        context: &Context,
        prim: &kamen_avatar::model::Primitive,
        joint_count: usize,
        layout: JointTexture,
    ) -> Self {
        let positions: Vec<Vec3> = prim.positions.iter().map(|p| v3(*p)).collect();
        let normals: Vec<Vec3> = prim.normals.iter().map(|n| v3(*n)).collect();
        let uvs: Vec<Vec2> = match &prim.uvs {
            Some(uvs) => uvs.iter().map(|[u, v]| vec2(*u, 1.0 - *v)).collect(),
            None => vec![vec2(0.0, 0.0); positions.len()],
        };
        let skin = (!prim.joints.is_empty() && joint_count > 0).then(|| {
            let joints: Vec<Vec4> = prim
                .joints
                .iter()
                .map(|j| vec4(j[0] as f32, j[1] as f32, j[2] as f32, j[3] as f32))
                .collect();
            let weights: Vec<Vec4> = prim
                .weights
                .iter()
                .map(|w| vec4(w[0], w[1], w[2], w[3]))
                .collect();
            SkinBuffers {
                joints: VertexBuffer::new_with_data(context, &joints),
                weights: VertexBuffer::new_with_data(context, &weights),
                texture: Texture2D::new_empty::<[f32; 4]>(
                    context,
                    layout.width,
                    layout.height,
                    Interpolation::Nearest,
                    Interpolation::Nearest,
                    None,
                    Wrapping::ClampToEdge,
                    Wrapping::ClampToEdge,
                ),
                layout,
                texels: vec![[0.0; 4]; (layout.width * layout.height) as usize],
            }
        });
        SkinnedGeometry {
            context: context.clone(),
            positions: VertexBuffer::new_with_data(context, &positions),
            normals: VertexBuffer::new_with_data(context, &normals),
            uvs: VertexBuffer::new_with_data(context, &uvs),
            indices: ElementBuffer::new_with_data(context, &prim.indices),
            skin,
            model: Mat4::identity(),
        }
    }

    fn set_joints(&mut self, joints: &[GMat4]) {
        let Some(skin) = &mut self.skin else { return };
        let (width, height) = (skin.layout.width as usize, skin.layout.height as usize);
        // three-d flips rows on upload: each row is written where it lands upside down.
        for (j, m) in joints.iter().enumerate() {
            for c in 0..4 {
                let t = skin.layout.texel(j, c);
                let (row, column) = (t / width, t % width);
                skin.texels[(height - 1 - row) * width + column] = m.col(c).to_array();
            }
        }
        skin.texture.fill(&skin.texels);
    }

    fn set_morphed(&mut self, morpher: &Morpher) {
        let p: Vec<Vec3> = morpher.positions.iter().map(|p| v3(*p)).collect();
        let n: Vec<Vec3> = morpher.normals.iter().map(|n| v3(*n)).collect();
        self.positions.fill(&p);
        self.normals.fill(&n);
    }
}

impl Geometry for SkinnedGeometry {
    fn draw(&self, viewer: &dyn Viewer, program: &Program, render_states: RenderStates) {
        program.use_uniform("viewProjection", viewer.projection() * viewer.view());
        program.use_uniform("modelMatrix", self.model);
        program.use_vertex_attribute("position", &self.positions);
        if program.requires_attribute("normal") {
            program.use_vertex_attribute("normal", &self.normals);
        }
        if program.requires_attribute("uv_coordinates") {
            program.use_vertex_attribute("uv_coordinates", &self.uvs);
        }
        if let Some(skin) = &self.skin {
            program.use_vertex_attribute("joint_indices", &skin.joints);
            program.use_vertex_attribute("joint_weights", &skin.weights);
            program.use_texture("jointTexture", &skin.texture);
            program.use_uniform("jointsPerRow", skin.layout.joints_per_row as i32);
        }
        program.draw_elements(render_states, viewer.viewport(), &self.indices);
    }

    fn vertex_shader_source(&self) -> String {
        let skin = if self.skin.is_some() {
            "#define USE_SKIN\n"
        } else {
            ""
        };
        format!("{skin}{}", include_str!("shaders/skinned.vert"))
    }

    fn id(&self) -> GeometryId {
        // In the range three-d leaves to applications.
        GeometryId(0x4b00 | self.skin.is_some() as u16)
    }

    fn render_with_material(
        &self,
        material: &dyn Material,
        viewer: &dyn Viewer,
        lights: &[&dyn Light],
    ) {
        if let Err(e) = render_with_material(&self.context, viewer, self, material, lights) {
            panic!("{e}");
        }
    }

    fn render_with_effect(
        &self,
        material: &dyn Effect,
        viewer: &dyn Viewer,
        lights: &[&dyn Light],
        color_texture: Option<ColorTexture>,
        depth_texture: Option<DepthTexture>,
    ) {
        let result = render_with_effect(
            &self.context,
            viewer,
            self,
            material,
            lights,
            color_texture,
            depth_texture,
        );
        if let Err(e) = result {
            panic!("{e}");
        }
    }

    fn aabb(&self) -> AxisAlignedBoundingBox {
        // Skinned vertices go where the bones take them: never frustum-culled.
        AxisAlignedBoundingBox::INFINITE
    }
}

struct Draw {
    node: usize,
    mesh: usize,
    primitive: usize,
    geometry: SkinnedGeometry,
    material: usize,
    morpher: Option<Morpher>,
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
    draws: Vec<Draw>,
    materials: Vec<Surface>,
    fallback_material: Surface,
    /// Nodes and morph targets the mapping drives (what the test hook reports).
    pub driven_nodes: Vec<usize>,
    pub driven_targets: Vec<(usize, usize)>,
}

impl GpuAvatar {
    /// Uploads `avatar`; fails when a skin needs more joints than the GPU's textures hold.
    pub fn new(context: &Context, avatar: Avatar, rig: Rig) -> Result<Self, String> {
        // SAFETY: a plain query of the current WebGL2 context.
        let max_texture_size =
            unsafe { context.get_parameter_i32(context::MAX_TEXTURE_SIZE) }.max(1) as u32;
        let materials = avatar
            .materials
            .iter()
            .map(|m| Surface::new(context, m, &avatar.images))
            .collect();
        let fallback_material = Surface::fallback(context);
        let mut draws = Vec::new();
        for node in avatar.mesh_nodes() {
            let mesh = avatar.nodes[node].mesh.expect("a mesh node");
            let joint_count = avatar.nodes[node]
                .skin
                .map_or(0, |s| avatar.skins[s].joints.len());
            let layout = JointTexture::for_joints(joint_count, max_texture_size)?;
            for (pi, prim) in avatar.meshes[mesh].primitives.iter().enumerate() {
                draws.push(Draw {
                    node,
                    mesh,
                    primitive: pi,
                    geometry: SkinnedGeometry::new(context, prim, joint_count, layout),
                    material: prim.material.unwrap_or(usize::MAX),
                    morpher: (!prim.targets.is_empty()).then(|| Morpher::new(prim)),
                });
            }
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
        let mut driven_targets: Vec<(usize, usize)> = rig
            .morphs
            .iter()
            .flat_map(|m| m.binds.iter().map(|&(mesh, t, _)| (mesh, t)))
            .collect();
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
            materials,
            fallback_material,
            driven_nodes,
            driven_targets,
        })
    }

    /// Samples the jitter buffer, poses the avatar, re-blends changed morphs and uploads the
    /// joint matrices.
    pub fn update(&mut self, now_us: u64) {
        if let Some(face) = self.timeline.sample(now_us) {
            self.rig.apply(&self.avatar, &face, &mut self.pose);
        }
        self.world = world_matrices(&self.avatar, &self.pose.rotations, self.placement);
        for draw in &mut self.draws {
            let prim = &self.avatar.meshes[draw.mesh].primitives[draw.primitive];
            if let Some(morpher) = &mut draw.morpher
                && morpher.update(prim, &self.pose.weights[draw.mesh])
            {
                draw.geometry.set_morphed(morpher);
            }
            draw.geometry.model = m4(self.world[draw.node]);
            if draw.geometry.skin.is_some() {
                let joints = joint_matrices(&self.avatar, draw.node, &self.world);
                draw.geometry.set_joints(&joints);
            }
        }
    }

    pub fn render(&self, camera: &Camera, lights: &[&dyn Light]) {
        // Opaque first, then blended materials.
        for transparent in [false, true] {
            for draw in &self.draws {
                let material = self
                    .materials
                    .get(draw.material)
                    .unwrap_or(&self.fallback_material);
                if material.transparent == transparent {
                    draw.geometry
                        .render_with_material(material.material(), camera, lights);
                }
            }
        }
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

    /// World position of the head: the head bone, else the centre of the rest head bounds.
    pub fn head_position(&self) -> GVec3 {
        match self.rig.head {
            Some(h) => self.world[h].transform_point3(GVec3::ZERO),
            None => self.placement.transform_point3(self.rest_head.center()),
        }
    }

    /// Radius of the head after placement.
    pub fn head_radius(&self) -> f32 {
        let scale = self
            .placement
            .to_scale_rotation_translation()
            .0
            .max_element();
        self.rest_head.size().max_element() * 0.5 * scale
    }
}
