//! A primitive on the GPU: its vertices in one vertex array, three when morphed (skinned in the
//! vertex shader by joint matrices in a float texture, over CPU-morphed positions and normals),
//! its levels of detail, and its draw through kamen's programs or, for MToon, through three-d's.

use std::cell::{Cell, RefCell};
use std::ops::Range;
use std::rc::Rc;

use glam::Mat4 as GMat4;
use kamen_avatar::lod::LevelError;
use kamen_avatar::{CopyRing, Morpher};
use three_d::context::{self as gl, HasContext};
use three_d::*;

use crate::gl::{FrameGate, GlBuffer, GlState, GlTexture, JOINT_UNIT};
use crate::joints::{JointTexture, TEXELS_PER_JOINT};
use crate::program::{GlProgram, Value};
use crate::stats::Triangles;

/// Joint matrices of one skin, on the GPU once per frame, shared by every primitive it deforms.
pub struct SkinTexture {
    texture: GlTexture,
    layout: JointTexture,
    texels: Vec<[f32; 4]>,
}

impl SkinTexture {
    pub fn new(context: &Context, layout: JointTexture) -> Result<Self, String> {
        Ok(SkinTexture {
            texture: GlTexture::rgba32f(context, layout.width, layout.height)?,
            layout,
            texels: vec![[0.0; 4]; (layout.width * layout.height) as usize],
        })
    }

    /// Uploads this frame's joint matrices (between frames: see [`GlState::forget`]).
    pub fn upload(&mut self, joints: impl Iterator<Item = GMat4>) {
        for (j, m) in joints.enumerate() {
            for r in 0..TEXELS_PER_JOINT {
                self.texels[self.layout.texel(j, r)] = m.row(r).to_array();
            }
        }
        self.texture
            .fill_rgba32f(self.layout.width, self.layout.height, &self.texels);
    }
}

/// Linear blend skinning over CPU-morphed positions and normals.
pub struct SkinnedGeometry {
    pub context: Context,
    /// One copy of the vertices, or, when morphed, [`MORPHED_COPIES`] written in turn.
    copies: Vec<VertexCopy>,
    ring: CopyRing,
    /// Read by the GPU through the vertex arrays only; kept for their lifetime.
    _attributes: Vec<GlBuffer>,
    indices: GlBuffer,
    /// Coarser triangles over the same vertices and their errors in the mesh's units (see
    /// `kamen_avatar::lod`; none until the loader worker has sent them), and the one chosen
    /// for this frame's draw.
    levels: Vec<(GlBuffer, LevelError)>,
    level: Cell<Option<usize>>,
    /// The full triangles' mean edge (`kamen_avatar::lod::mean_edge`).
    mean_edge: f32,
    pub skin: Option<Rc<RefCell<SkinTexture>>>,
    /// Joint slots the vertex shader blends (`Primitive::influences`; 0 when rigid).
    influences: u8,
    /// World matrix of unskinned primitives (skinned ones are placed by their joints), and the
    /// matrix for its normals.
    model: [f32; 16],
    normal_matrix: [f32; 9],
}

/// Where a surface's light is worked out: three-d's shaders per pixel, or kamen's per vertex
/// (skinned.vert's `VERTEX_LIGHTING`), from both sides for a double-sided surface.
#[derive(Clone, Copy, PartialEq, Eq)]
pub enum Lighting {
    Pixel,
    Vertex,
    VertexTwoSided,
}

/// How many copies of a morphed primitive's positions and normals there are: one more than the
/// frames the GPU may still be reading (`FrameGate::IN_FLIGHT`), so that each frame's morphs go
/// into a copy no queued frame reads. Chromium's GL (ANGLE, on Vulkan) handles a write into a
/// buffer a queued frame still reads by moving the buffer to new memory and copying what the
/// write leaves, or by staging the write and copying it on the GPU; with 8 avatars that cost the
/// GPU process about 40 ms a frame.
const MORPHED_COPIES: usize = FrameGate::IN_FLIGHT + 1;

/// Positions and normals in a vertex array with the primitive's other attributes.
struct VertexCopy {
    vertex_array: gl::VertexArray,
    positions: GlBuffer,
    normals: GlBuffer,
    /// The index buffer the vertex array holds now.
    bound_indices: Cell<gl::Buffer>,
}

impl SkinnedGeometry {
    /// Uploads `prim` (made between frames: it binds buffers and a vertex array).
    pub fn new(
        context: &Context,
        prim: &kamen_avatar::model::Primitive,
        skin: Option<Rc<RefCell<SkinTexture>>>,
    ) -> Result<Self, String> {
        // v flipped, as three-d's textures are stored (see `GlTexture::color`).
        let uvs: Vec<[f32; 2]> = match &prim.uvs {
            Some(uvs) => uvs.iter().map(|[u, v]| [*u, 1.0 - *v]).collect(),
            None => vec![[0.0, 0.0]; prim.positions.len()],
        };
        let skin = skin.filter(|_| !prim.joints.is_empty());
        let influences = Self::influences_of(prim, skin.is_some());
        let array = gl::ARRAY_BUFFER;
        let morphed = !prim.targets.is_empty();
        let mut attributes = vec![(
            crate::gl::UV,
            2,
            GlBuffer::new(context, array, &uvs, false)?,
        )];
        if skin.is_some() {
            let joints: Vec<[f32; 4]> = prim.joints.iter().map(|j| j.map(f32::from)).collect();
            attributes.push((
                crate::gl::JOINTS,
                4,
                GlBuffer::new(context, array, &joints, false)?,
            ));
            attributes.push((
                crate::gl::WEIGHTS,
                4,
                GlBuffer::new(context, array, &prim.weights, false)?,
            ));
        }
        let indices = GlBuffer::new(context, gl::ELEMENT_ARRAY_BUFFER, &prim.indices, false)?;
        let copies = (0..if morphed { MORPHED_COPIES } else { 1 })
            .map(|_| {
                let positions = GlBuffer::new(context, array, &prim.positions[..], morphed)?;
                let normals = GlBuffer::new(context, array, &prim.normals[..], morphed)?;
                let pointers = [
                    (crate::gl::POSITION, 3, &positions),
                    (crate::gl::NORMAL, 3, &normals),
                ];
                let others = attributes.iter().map(|(l, s, b)| (*l, *s, b));
                // SAFETY: a new vertex array over buffers this geometry owns.
                let vertex_array = unsafe {
                    let vao = context.create_vertex_array()?;
                    context.bind_vertex_array(Some(vao));
                    for (location, size, buffer) in pointers.into_iter().chain(others) {
                        context.bind_buffer(array, Some(buffer.id));
                        context.enable_vertex_attrib_array(location);
                        context.vertex_attrib_pointer_f32(location, size, gl::FLOAT, false, 0, 0);
                    }
                    context.bind_buffer(array, None);
                    context.bind_buffer(gl::ELEMENT_ARRAY_BUFFER, Some(indices.id));
                    context.bind_vertex_array(None);
                    vao
                };
                Ok(VertexCopy {
                    vertex_array,
                    positions,
                    normals,
                    bound_indices: Cell::new(indices.id),
                })
            })
            .collect::<Result<Vec<_>, String>>()?;
        Ok(SkinnedGeometry {
            context: context.clone(),
            ring: CopyRing::new(copies.len()),
            copies,
            _attributes: attributes.into_iter().map(|(_, _, b)| b).collect(),
            indices,
            levels: Vec::new(),
            level: Cell::new(None),
            mean_edge: kamen_avatar::lod::mean_edge(&prim.positions, &prim.indices),
            skin,
            influences,
            model: GMat4::IDENTITY.to_cols_array(),
            normal_matrix: glam::Mat3::IDENTITY.to_cols_array(),
        })
    }

    pub fn set_model(&mut self, world: GMat4) {
        self.model = world.to_cols_array();
        self.normal_matrix = glam::Mat3::from_mat4(world)
            .inverse()
            .transpose()
            .to_cols_array();
    }

    pub fn set_levels(&mut self, levels: &[kamen_avatar::lod::Level]) -> Result<(), String> {
        let levels = levels
            .iter()
            .map(|l| {
                GlBuffer::new(&self.context, gl::ELEMENT_ARRAY_BUFFER, &l.indices, false)
                    .map(|b| (b, l.error.clone()))
            })
            .collect::<Result<_, _>>()?;
        // The full triangles back in the vertex arrays before any earlier level goes.
        self.level.set(None);
        for copy in &self.copies {
            // SAFETY: the vertex array is this geometry's own; none is left bound.
            unsafe {
                self.context.bind_vertex_array(Some(copy.vertex_array));
                self.select_indices(copy);
                self.context.bind_vertex_array(None);
            }
        }
        self.levels = levels;
        Ok(())
    }

    /// Draws the coarsest level that strays under a pixel where the primitive is drawn (see
    /// `gpu::Placed`); returns the triangles it will draw and its full count.
    pub fn choose_level(&self, (whole, by_joint): (f32, Vec<f32>)) -> Triangles {
        let level = kamen_avatar::lod::choose(self.levels.iter().map(|(_, e)| e), whole, &by_joint);
        self.level.set(level);
        Triangles {
            drawn: self.chosen_indices().len / 3,
            full: self.indices.len / 3,
            lit_per_vertex: 0,
        }
    }

    /// Uploads the morphed vertices in `range` (those changed since the last upload) into the
    /// next copy, with what changed since that copy was last written, and draws from it.
    pub fn set_morphed(&mut self, morpher: &Morpher, range: Range<usize>) {
        let stale = self.ring.advance(range);
        let copy = &self.copies[self.ring.current()];
        copy.positions
            .write(stale.start, &morpher.positions[stale.clone()]);
        copy.normals.write(stale.start, &morpher.normals[stale]);
    }

    /// The copy this frame draws from.
    fn current(&self) -> &VertexCopy {
        &self.copies[self.ring.current()]
    }

    fn chosen_indices(&self) -> &GlBuffer {
        match self.level.get().and_then(|i| self.levels.get(i)) {
            Some((level, _)) => level,
            None => &self.indices,
        }
    }

    /// How long its full triangles' edges are drawn, on average, at `whole` pixels per model
    /// unit (the full triangles', not the chosen level's: whatever the level, the same
    /// primitive is lit the same way).
    pub fn edge_pixels(&self, whole: f32) -> f32 {
        self.mean_edge * whole
    }

    /// Puts this frame's level in `copy`'s vertex array, which is bound; returns its index
    /// count.
    fn select_indices(&self, copy: &VertexCopy) -> u32 {
        let indices = self.chosen_indices();
        if copy.bound_indices.get() != indices.id {
            // SAFETY: the vertex array is bound: the element binding is its own.
            unsafe {
                self.context
                    .bind_buffer(gl::ELEMENT_ARRAY_BUFFER, Some(indices.id));
            }
            copy.bound_indices.set(indices.id);
        }
        indices.len as u32
    }

    /// The joint slots the vertex shader blends for `prim`, drawn by a node with a skin or
    /// without (0: rigid).
    pub fn influences_of(prim: &kamen_avatar::model::Primitive, skinned: bool) -> u8 {
        if skinned { prim.influences() } else { 0 }
    }

    /// The text of the vertex shader blending `influences` joint slots, lighting each vertex
    /// as `lighting` says (three-d's header is added by whoever links it).
    pub fn vertex_source(influences: u8, lighting: Lighting) -> String {
        let skin = match influences {
            0 => String::new(),
            n => format!("#define USE_SKIN\n#define SKIN_INFLUENCES {n}\n"),
        };
        let lighting = match lighting {
            Lighting::Pixel => "",
            Lighting::Vertex => "#define VERTEX_LIGHTING\n",
            Lighting::VertexTwoSided => "#define VERTEX_LIGHTING\n#define TWO_SIDED\n",
        };
        format!("{skin}{lighting}{}", include_str!("shaders/skinned.vert"))
    }

    /// The joint slots its vertex shader blends.
    pub fn influences(&self) -> u8 {
        self.influences
    }

    /// Draws with one of kamen's programs, `program` already in use.
    pub fn draw(&self, state: &GlState, program: &GlProgram, view_projection: &[f32; 16]) {
        program.set("viewProjection", Value::Mat4(*view_projection));
        match &self.skin {
            Some(skin) => {
                let skin = skin.borrow();
                state.bind_texture(JOINT_UNIT, skin.texture.id);
                program.set("jointTexture", Value::I32(JOINT_UNIT as i32));
                program.set(
                    "jointsPerRow",
                    Value::I32(skin.layout.joints_per_row as i32),
                );
            }
            None => {
                program.set("modelMatrix", Value::Mat4(self.model));
                program.set("normalMatrix", Value::Mat3(self.normal_matrix));
            }
        }
        let copy = self.current();
        state.bind_vertex_array(copy.vertex_array);
        let count = self.select_indices(copy);
        state.draw(program, count);
    }
}

impl Drop for SkinnedGeometry {
    fn drop(&mut self) {
        for copy in &self.copies {
            // SAFETY: the vertex arrays are this geometry's own.
            unsafe { self.context.delete_vertex_array(copy.vertex_array) }
        }
    }
}

/// MToon's surfaces and outlines are three-d materials: drawn through three-d's program with
/// this geometry's vertex array (its attribute locations are fixed in the shader).
impl Geometry for SkinnedGeometry {
    fn draw(&self, viewer: &dyn Viewer, program: &Program, render_states: RenderStates) {
        program.use_uniform("viewProjection", viewer.projection() * viewer.view());
        match &self.skin {
            Some(skin) => {
                let skin = skin.borrow();
                // SAFETY: binds the joint texture on its own unit, above three-d's.
                unsafe {
                    self.context.active_texture(gl::TEXTURE0 + JOINT_UNIT);
                    self.context
                        .bind_texture(gl::TEXTURE_2D, Some(skin.texture.id));
                }
                program.use_uniform("jointTexture", JOINT_UNIT as i32);
                program.use_uniform("jointsPerRow", skin.layout.joints_per_row as i32);
            }
            None => {
                let m = |a: &[f32; 16]| Mat4::from(GMat4::from_cols_array(a).to_cols_array_2d());
                let n = glam::Mat3::from_cols_array(&self.normal_matrix).to_cols_array_2d();
                program.use_uniform("modelMatrix", m(&self.model));
                program.use_uniform("normalMatrix", Mat3::from(n));
            }
        }
        program.draw_with(render_states, viewer.viewport(), || {
            // SAFETY: three-d's program is in use; the vertex array is unbound after, so
            // three-d's clean-up (disabling its attributes) leaves it as it is.
            unsafe {
                let copy = self.current();
                self.context.bind_vertex_array(Some(copy.vertex_array));
                let count = self.select_indices(copy) as i32;
                self.context
                    .draw_elements(gl::TRIANGLES, count, gl::UNSIGNED_INT, 0);
                self.context.bind_vertex_array(None);
            }
        });
    }

    fn vertex_shader_source(&self) -> String {
        SkinnedGeometry::vertex_source(self.influences, Lighting::Pixel)
    }

    fn id(&self) -> GeometryId {
        // In the range three-d leaves to applications.
        GeometryId(0x4b00 | u16::from(self.influences))
    }

    renders_through_three_d!();

    fn aabb(&self) -> AxisAlignedBoundingBox {
        // Skinned vertices go where the bones take them: never frustum-culled.
        AxisAlignedBoundingBox::INFINITE
    }
}

/// A three-d draw that failed (a shader that does not build) is a bug, not a file's fault: it
/// stops the page with its message, as three-d's own renderers do.
pub fn render_or_panic(result: Result<(), RendererError>) {
    if let Err(e) = result {
        panic!("{e}");
    }
}

/// `Geometry::render_with_material` and `render_with_effect` through three-d's renderer, for a
/// geometry whose `context` field holds (or refers to) the page's context.
macro_rules! renders_through_three_d {
    () => {
        fn render_with_material(
            &self,
            material: &dyn Material,
            viewer: &dyn Viewer,
            lights: &[&dyn Light],
        ) {
            let result = render_with_material(&self.context, viewer, self, material, lights);
            $crate::geometry::render_or_panic(result);
        }

        fn render_with_effect(
            &self,
            effect: &dyn Effect,
            viewer: &dyn Viewer,
            lights: &[&dyn Light],
            color_texture: Option<ColorTexture>,
            depth_texture: Option<DepthTexture>,
        ) {
            let result = render_with_effect(
                &self.context,
                viewer,
                self,
                effect,
                lights,
                color_texture,
                depth_texture,
            );
            $crate::geometry::render_or_panic(result);
        }
    };
}
pub(crate) use renders_through_three_d;
