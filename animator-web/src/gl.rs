//! kamen's own WebGL plumbing for the avatars' draws: programs that remember what each uniform
//! holds (`program.rs`), vertex arrays built once per primitive, and the state last set
//! (program, vertex array, textures, render states), so that a frame makes only the calls that
//! change something.
//!
//! Why not three-d's `Program`: three-d 0.19 wraps every uniform in `useProgram(p)` …
//! `useProgram(null)`, re-points every attribute on every draw (eight calls each) and disables
//! them after — about 110 WebGL calls per primitive, each a crossing from wasm into the
//! browser's WebGL validation. A draw here is a vertex array bind, the uniforms whose values
//! changed and the draw call. three-d still makes the context, the canvas targets, the MToon
//! programs and egui; whatever three-d draws, [`GlState::forget`] is called after it. And
//! [`FrameGate`] keeps the page from queueing frames ahead of the GPU.

use std::cell::{Cell, RefCell};
use std::collections::HashMap;

use three_d::context::{self as gl, HasContext};
use three_d::{Context, RenderStates, Viewport};

use crate::program::GlProgram;

/// Attribute locations, fixed in the vertex shader (`layout(location = …)`), so one vertex
/// array serves every program that draws a primitive, three-d's MToon programs included.
pub const POSITION: u32 = 0;
pub const NORMAL: u32 = 1;
pub const UV: u32 = 2;
pub const JOINTS: u32 = 3;
pub const WEIGHTS: u32 = 4;

/// The texture unit of the joint matrices: above the units three-d hands its MToon textures
/// (it numbers a program's samplers from 0), so both can be bound at once.
pub const JOINT_UNIT: u32 = 15;

/// What the context was last set to by kamen's draws; `None` where unknown (after three-d or
/// egui drew, or at the start of a frame).
pub struct GlState {
    context: Context,
    program: Cell<Option<gl::Program>>,
    vertex_array: Cell<Option<gl::VertexArray>>,
    textures: RefCell<HashMap<u32, gl::Texture>>,
    render_states: Cell<Option<RenderStates>>,
    viewport: Cell<Option<Viewport>>,
}

impl GlState {
    pub fn new(context: &Context) -> GlState {
        GlState {
            context: context.clone(),
            program: Cell::default(),
            vertex_array: Cell::default(),
            textures: RefCell::default(),
            render_states: Cell::default(),
            viewport: Cell::default(),
        }
    }

    /// Forgets everything: someone else (three-d, egui) may have changed it.
    pub fn forget(&self) {
        self.program.set(None);
        self.vertex_array.set(None);
        self.textures.borrow_mut().clear();
        self.render_states.set(None);
        self.viewport.set(None);
    }

    /// The context it tracks.
    pub fn context(&self) -> &Context {
        &self.context
    }

    pub fn use_program(&self, program: &GlProgram) {
        let context = &self.context;
        if self.program.get() != Some(program.id()) {
            // SAFETY: the program is alive (borrowed).
            unsafe { context.use_program(Some(program.id())) };
            self.program.set(Some(program.id()));
        }
    }

    pub fn bind_vertex_array(&self, vertex_array: gl::VertexArray) {
        let context = &self.context;
        if self.vertex_array.get() != Some(vertex_array) {
            // SAFETY: as above.
            unsafe { context.bind_vertex_array(Some(vertex_array)) };
            self.vertex_array.set(Some(vertex_array));
        }
    }

    pub fn bind_texture(&self, unit: u32, texture: gl::Texture) {
        let context = &self.context;
        let mut bound = self.textures.borrow_mut();
        if bound.get(&unit) != Some(&texture) {
            // SAFETY: as above.
            unsafe {
                context.active_texture(gl::TEXTURE0 + unit);
                context.bind_texture(gl::TEXTURE_2D, Some(texture));
            }
            bound.insert(unit, texture);
        }
    }

    /// Sets the viewport and render states where they differ from the last draw's.
    pub fn set_states(&self, viewport: Viewport, states: RenderStates) {
        let context = &self.context;
        if self.viewport.get() != Some(viewport) {
            context.set_viewport(viewport);
            self.viewport.set(Some(viewport));
        }
        let same = self.render_states.get().is_some_and(|s| {
            s.cull == states.cull
                && s.write_mask == states.write_mask
                && s.depth_test == states.depth_test
                && s.blend == states.blend
        });
        if !same {
            context.set_render_states(states);
            self.render_states.set(Some(states));
        }
    }

    /// Draws `count` indices of the bound vertex array's element buffer with `program`.
    pub fn draw(&self, program: &GlProgram, count: u32) {
        // SAFETY: the vertex array bound holds the element buffer these indices are in.
        unsafe {
            self.context
                .draw_elements(gl::TRIANGLES, count as i32, gl::UNSIGNED_INT, 0)
        };
        program.check_complete();
    }
}

/// A buffer of plain values (vertex attributes or indices).
pub struct GlBuffer {
    context: Context,
    pub id: gl::Buffer,
    pub len: usize,
}

impl GlBuffer {
    /// A buffer for `target` (ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER) holding `data`; `dynamic`
    /// when parts are rewritten each frame (morphed vertices).
    pub fn new<T: bytemuck::Pod>(
        context: &Context,
        target: u32,
        data: &[T],
        dynamic: bool,
    ) -> Result<GlBuffer, String> {
        let usage = if dynamic {
            gl::DYNAMIC_DRAW
        } else {
            gl::STATIC_DRAW
        };
        // SAFETY: a new buffer, filled while bound to `target`. An element buffer is only
        // bound with its vertex array bound (see `GlState`), so the binding is left to that.
        unsafe {
            let id = context.create_buffer()?;
            if target == gl::ELEMENT_ARRAY_BUFFER {
                context.bind_vertex_array(None);
            }
            context.bind_buffer(target, Some(id));
            context.buffer_data_u8_slice(target, bytemuck::cast_slice(data), usage);
            context.bind_buffer(target, None);
            Ok(GlBuffer {
                context: context.clone(),
                id,
                len: data.len(),
            })
        }
    }

    /// Rewrites the values from index `start` on with `data`.
    pub fn write<T: bytemuck::Pod>(&self, start: usize, data: &[T]) {
        // SAFETY: the buffer is this object's own; the range is checked by WebGL.
        unsafe {
            self.context.bind_buffer(gl::ARRAY_BUFFER, Some(self.id));
            self.context.buffer_sub_data_u8_slice(
                gl::ARRAY_BUFFER,
                (start * std::mem::size_of::<T>()) as i32,
                bytemuck::cast_slice(data),
            );
            self.context.bind_buffer(gl::ARRAY_BUFFER, None);
        }
    }
}

impl Drop for GlBuffer {
    fn drop(&mut self) {
        // SAFETY: the buffer is this object's own.
        unsafe { self.context.delete_buffer(self.id) }
    }
}

/// three-d's sRGB → linear conversion of 8-bit colour (`TextureData::to_linear_srgb`) as two
/// tables, colour and alpha, built once by that same conversion: the same bytes, one lookup per
/// channel, where the conversion runs `powf` three times a texel (kamen.glb's textures took
/// ~40 ms of the page's thread that way in wasm's baseline tier, before its first frame).
static LINEAR_SRGB: std::sync::LazyLock<([u8; 256], [u8; 256])> =
    std::sync::LazyLock::new(linear_srgb_tables);

fn linear_srgb_tables() -> ([u8; 256], [u8; 256]) {
    let mut color = [0; 256];
    let mut alpha = [0; 256];
    for v in 0..=255u8 {
        let linear = three_d::Srgba::from(three_d::Srgba::new(v, v, v, v).to_linear_srgb());
        color[v as usize] = linear.r;
        alpha[v as usize] = linear.a;
    }
    (color, alpha)
}

/// A 2D texture owned by kamen's draws.
pub struct GlTexture {
    context: Context,
    pub id: gl::Texture,
}

impl GlTexture {
    /// A colour image (RGBA8, rows from the top), mipmapped and repeating, made as three-d
    /// 0.19's materials make theirs from a default `CpuTexture`: colour converted to linear on
    /// the CPU, rows flipped, its mip count. (Left sRGB for the GPU to decode, SwiftShader
    /// decodes every texel it filters: slower per pixel.)
    pub fn color(context: &Context, width: u32, height: u32, rgba: &[u8]) -> Result<Self, String> {
        let max_side = width.max(height);
        let levels = if max_side < 2 {
            1
        } else {
            max_side.next_power_of_two().ilog2() as i32
        };
        let (color, alpha) = &*LINEAR_SRGB;
        let flipped: Vec<u8> = rgba
            .chunks_exact(width as usize * 4)
            .rev()
            .flat_map(|row| row.chunks_exact(4))
            .flat_map(|c| {
                [
                    color[c[0] as usize],
                    color[c[1] as usize],
                    color[c[2] as usize],
                    alpha[c[3] as usize],
                ]
            })
            .collect();
        let texture = Self::new(context, levels, gl::RGBA8, width, height)?;
        // SAFETY: the texture was just made and is bound to TEXTURE_2D.
        unsafe {
            let c = context;
            c.tex_sub_image_2d(
                gl::TEXTURE_2D,
                0,
                0,
                0,
                width as i32,
                height as i32,
                gl::RGBA,
                gl::UNSIGNED_BYTE,
                gl::PixelUnpackData::Slice(Some(&flipped)),
            );
            let params = [
                (gl::TEXTURE_MIN_FILTER, gl::LINEAR_MIPMAP_LINEAR),
                (gl::TEXTURE_MAG_FILTER, gl::LINEAR),
                (gl::TEXTURE_WRAP_S, gl::REPEAT),
                (gl::TEXTURE_WRAP_T, gl::REPEAT),
            ];
            for (name, value) in params {
                c.tex_parameter_i32(gl::TEXTURE_2D, name, value as i32);
            }
            c.generate_mipmap(gl::TEXTURE_2D);
            c.bind_texture(gl::TEXTURE_2D, None);
        }
        Ok(texture)
    }

    /// An RGBA32F texture read with `texelFetch` (joint matrices), filled by [`Self::fill_rgba32f`].
    pub fn rgba32f(context: &Context, width: u32, height: u32) -> Result<Self, String> {
        let texture = Self::new(context, 1, gl::RGBA32F, width, height)?;
        // SAFETY: as above.
        unsafe {
            for name in [gl::TEXTURE_MIN_FILTER, gl::TEXTURE_MAG_FILTER] {
                context.tex_parameter_i32(gl::TEXTURE_2D, name, gl::NEAREST as i32);
            }
            context.bind_texture(gl::TEXTURE_2D, None);
        }
        Ok(texture)
    }

    /// Rewrites the whole of an RGBA32F texture, rows from the top (`texelFetch` reads them
    /// as given).
    /// Between frames (it binds the texture: see [`GlState::forget`]).
    pub fn fill_rgba32f(&self, width: u32, height: u32, texels: &[[f32; 4]]) {
        // SAFETY: the texture is this object's own.
        unsafe {
            self.context.active_texture(gl::TEXTURE0 + JOINT_UNIT);
            self.context.bind_texture(gl::TEXTURE_2D, Some(self.id));
            self.context.tex_sub_image_2d(
                gl::TEXTURE_2D,
                0,
                0,
                0,
                width as i32,
                height as i32,
                gl::RGBA,
                gl::FLOAT,
                gl::PixelUnpackData::Slice(Some(bytemuck::cast_slice(texels))),
            );
        }
    }

    fn new(
        context: &Context,
        levels: i32,
        format: u32,
        width: u32,
        height: u32,
    ) -> Result<Self, String> {
        // SAFETY: a new texture, left bound to TEXTURE_2D for the caller to fill.
        unsafe {
            let id = context.create_texture()?;
            context.bind_texture(gl::TEXTURE_2D, Some(id));
            context.tex_storage_2d(gl::TEXTURE_2D, levels, format, width as i32, height as i32);
            Ok(GlTexture {
                context: context.clone(),
                id,
            })
        }
    }
}

impl Drop for GlTexture {
    fn drop(&mut self) {
        // SAFETY: the texture is this object's own.
        unsafe { self.context.delete_texture(self.id) }
    }
}

/// Keeps at most two of the page's frames queued in the GPU: a frame is drawn only once the
/// GPU has finished the one before the last (a fence after each). Without it, a page drawing
/// faster than the GPU keeps up (a browser not throttled to the display, on software GL) piles
/// frames up, each showing an older pose — in headless Chromium without a frame limit kamen.glb
/// went from 300 frames/s to under 1 within seconds, and the page died. Not one frame: a fence's
/// status reaches the page a frame late, so at the display's rate every other frame was skipped.
/// While it holds a frame back the page waits on timers, not animation frames (see `lib.rs`).
pub struct FrameGate {
    context: Context,
    /// Fences after the frames still queued, oldest first.
    fences: RefCell<std::collections::VecDeque<gl::Fence>>,
    /// When the oldest fence was first found unfinished (page clock, ms).
    waiting_since: Cell<Option<f64>>,
}

impl FrameGate {
    pub const IN_FLIGHT: usize = 2;
    /// How long a fence may stay unsignalled before it is dropped (a lost context never
    /// signals it).
    const PATIENCE_MS: f64 = 1000.0;

    pub fn new(context: &Context) -> FrameGate {
        FrameGate {
            context: context.clone(),
            fences: RefCell::default(),
            waiting_since: Cell::new(None),
        }
    }

    /// Whether the GPU still has as many frames queued as allowed at `now_ms` (the page should
    /// not draw yet).
    pub fn busy(&self, now_ms: f64) -> bool {
        let mut fences = self.fences.borrow_mut();
        // SAFETY: the fences are this gate's own; their status is read without waiting.
        let done = |f: gl::Fence| unsafe { self.context.get_sync_status(f) } == gl::SIGNALED;
        while let Some(&oldest) = fences.front() {
            if !done(oldest) {
                let since = self.waiting_since.get().unwrap_or(now_ms);
                self.waiting_since.set(Some(since));
                if now_ms - since < Self::PATIENCE_MS {
                    break;
                }
            }
            // SAFETY: as above.
            unsafe { self.context.delete_sync(oldest) };
            fences.pop_front();
            self.waiting_since.set(None);
        }
        fences.len() >= Self::IN_FLIGHT
    }

    /// Marks the end of a frame's commands.
    pub fn submitted(&self) {
        // SAFETY: a new fence in the page's context.
        if let Ok(fence) = unsafe { self.context.fence_sync(gl::SYNC_GPU_COMMANDS_COMPLETE, 0) } {
            self.fences.borrow_mut().push_back(fence);
        }
    }
}
