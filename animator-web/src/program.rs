//! kamen's shader programs: linked from their sources, sent to be linked before they are first
//! needed ([`DrawCache::prepare`]), and remembering what each uniform holds, so that a draw
//! sets only the values that changed (see `gl.rs` for why not three-d's `Program`).

use std::cell::{Cell, RefCell};
use std::collections::HashMap;
use std::rc::Rc;

use three_d::Context;
use three_d::context::{self as gl, HasContext};

use crate::gl::GlState;

/// A value of a uniform, as compared with the one the program holds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Value {
    F32(f32),
    I32(i32),
    U32(u32),
    Vec3([f32; 3]),
    Vec4([f32; 4]),
    Mat3([f32; 9]),
    Mat4([f32; 16]),
}

struct Uniform {
    location: gl::UniformLocation,
    /// What the program holds (`None` until first set).
    value: Cell<Option<Value>>,
}

/// A linked program and its active uniforms.
pub struct GlProgram {
    context: Context,
    id: gl::Program,
    uniforms: HashMap<String, Uniform>,
    /// Names and sampler units given out, in order.
    samplers: RefCell<Vec<String>>,
    /// Checked once, after the first draw: every active uniform was given a value.
    checked: Cell<bool>,
    /// What the program draws, for the error naming a uniform nothing sets.
    label: String,
}

/// A program whose shaders were sent to be compiled and linked, not yet asked whether they
/// were: the GPU process compiles while the page goes on (uploading the avatar), and the
/// first question waits for it once instead of once per step.
pub struct Linking {
    context: Context,
    id: gl::Program,
    shaders: [gl::Shader; 2],
}

impl GlProgram {
    /// The GL program.
    pub fn id(&self) -> gl::Program {
        self.id
    }

    /// Sends `vertex` and `fragment` (without their `#version` header, which is three-d's:
    /// WebGL2's GLSL ES 3.00 at high precision where the GPU has it) to be compiled and
    /// linked; [`Linking::finish`] gives the program.
    pub fn start(context: &Context, vertex: &str, fragment: &str) -> Result<Linking, String> {
        const HEADER: &str = "#version 300 es\n#ifdef GL_FRAGMENT_PRECISION_HIGH\n\
            precision highp float;\nprecision highp int;\nprecision highp sampler2DArray;\n\
            precision highp sampler3D;\n#else\nprecision mediump float;\nprecision mediump int;\n\
            precision mediump sampler2DArray;\nprecision mediump sampler3D;\n#endif\n";
        // SAFETY: plain object creation on the current WebGL2 context.
        unsafe {
            let compile = |kind: u32, source: &str| -> Result<gl::Shader, String> {
                let shader = context.create_shader(kind)?;
                context.shader_source(shader, &format!("{HEADER}{source}"));
                context.compile_shader(shader);
                Ok(shader)
            };
            let shaders = [
                compile(gl::VERTEX_SHADER, vertex)?,
                compile(gl::FRAGMENT_SHADER, fragment)?,
            ];
            let id = context.create_program()?;
            for shader in shaders {
                context.attach_shader(id, shader);
            }
            context.link_program(id);
            Ok(Linking {
                context: context.clone(),
                id,
                shaders,
            })
        }
    }

    /// Sets uniform `name` to `value` if the program uses it and holds something else.
    pub fn set(&self, name: &str, value: Value) {
        let Some(uniform) = self.uniforms.get(name) else {
            return;
        };
        if uniform.value.get() == Some(value) {
            return;
        }
        uniform.value.set(Some(value));
        let at = Some(&uniform.location);
        let c = &self.context;
        // SAFETY: the program is current (see `GlState::use_program`) and `at` is its own.
        unsafe {
            match value {
                Value::F32(x) => c.uniform_1_f32(at, x),
                Value::I32(x) => c.uniform_1_i32(at, x),
                Value::U32(x) => c.uniform_1_u32(at, x),
                Value::Vec3([x, y, z]) => c.uniform_3_f32(at, x, y, z),
                Value::Vec4([x, y, z, w]) => c.uniform_4_f32(at, x, y, z, w),
                Value::Mat3(m) => c.uniform_matrix_3_f32_slice(at, false, &m),
                Value::Mat4(m) => c.uniform_matrix_4_f32_slice(at, false, &m),
            }
        }
    }

    /// The texture unit of sampler `name` (one per sampler, numbered as first asked for; the
    /// sampler uniform is pointed at it).
    pub fn unit(&self, name: &str) -> u32 {
        let mut samplers = self.samplers.borrow_mut();
        let unit = match samplers.iter().position(|s| s == name) {
            Some(i) => i as u32,
            None => {
                samplers.push(name.to_string());
                samplers.len() as u32 - 1
            }
        };
        drop(samplers);
        self.set(name, Value::I32(unit as i32));
        unit
    }

    /// Panics, naming it, if a uniform the shaders use was never set: a shader that reads a
    /// uniform kamen does not know would draw with zeros (three-d's shaders changed).
    pub fn check_complete(&self) {
        if self.checked.replace(true) {
            return;
        }
        let mut missing: Vec<&str> = self
            .uniforms
            .iter()
            .filter(|(_, u)| u.value.get().is_none())
            .map(|(name, _)| name.as_str())
            .collect();
        missing.sort_unstable();
        assert!(
            missing.is_empty(),
            "kamen: the shader for {} reads uniforms nothing sets: {}",
            self.label,
            missing.join(", ")
        );
    }
}

impl Drop for GlProgram {
    fn drop(&mut self) {
        // SAFETY: the program is this object's own.
        unsafe { self.context.delete_program(self.id) }
    }
}

impl Linking {
    /// The linked program with its uniforms, or why its shaders do not compile or link
    /// (`label` says what it draws).
    pub fn finish(self, label: &str) -> Result<GlProgram, String> {
        let Linking {
            context,
            id,
            shaders,
        } = self;
        // SAFETY: queries and deletions of this program's own objects.
        unsafe {
            let linked = context.get_program_link_status(id);
            let problem = (!linked).then(|| {
                let names = ["vertex shader", "fragment shader"];
                match shaders
                    .iter()
                    .zip(names)
                    .find(|(s, _)| !context.get_shader_compile_status(**s))
                {
                    Some((s, name)) => format!(
                        "the {name} for {label} does not compile: {}",
                        context.get_shader_info_log(*s)
                    ),
                    None => format!(
                        "the shaders for {label} do not link: {}",
                        context.get_program_info_log(id)
                    ),
                }
            });
            for shader in shaders {
                context.detach_shader(id, shader);
                context.delete_shader(shader);
            }
            if let Some(problem) = problem {
                context.delete_program(id);
                return Err(problem);
            }
            let mut uniforms = HashMap::new();
            for i in 0..context.get_active_uniforms(id) {
                let Some(active) = context.get_active_uniform(id, i) else {
                    continue;
                };
                if let Some(location) = context.get_uniform_location(id, &active.name) {
                    uniforms.insert(
                        active.name,
                        Uniform {
                            location,
                            value: Cell::new(None),
                        },
                    );
                }
            }
            Ok(GlProgram {
                context: context.clone(),
                id,
                uniforms,
                samplers: RefCell::new(Vec::new()),
                checked: Cell::new(false),
                label: label.to_string(),
            })
        }
    }
}

/// kamen's programs by what they are built from (vertex shader variant, three-d material id),
/// and the state: one for the page, shared by its avatars.
pub struct DrawCache {
    pub state: GlState,
    programs: RefCell<HashMap<(u16, u16), Rc<GlProgram>>>,
    /// Programs sent to be linked ([`DrawCache::prepare`]) and not drawn with yet.
    linking: RefCell<HashMap<(u16, u16), (Linking, String)>>,
}

impl DrawCache {
    pub fn new(context: &Context) -> DrawCache {
        DrawCache {
            state: GlState::new(context),
            programs: RefCell::default(),
            linking: RefCell::default(),
        }
    }

    /// Sends the program for `key` to be linked from `sources()` (vertex, fragment, what it
    /// draws) unless it is linked or being linked: what an avatar will draw with, asked for
    /// before its vertices and textures are uploaded.
    pub fn prepare(
        &self,
        key: (u16, u16),
        sources: impl FnOnce() -> (String, String, String),
    ) -> Result<(), String> {
        if self.programs.borrow().contains_key(&key) || self.linking.borrow().contains_key(&key) {
            return Ok(());
        }
        let (vertex, fragment, label) = sources();
        let linking = GlProgram::start(self.state.context(), &vertex, &fragment)?;
        self.linking.borrow_mut().insert(key, (linking, label));
        Ok(())
    }

    /// The program for `key`, linked from `sources()` (as for [`DrawCache::prepare`]) the
    /// first time.
    pub fn program(
        &self,
        key: (u16, u16),
        sources: impl FnOnce() -> (String, String, String),
    ) -> Result<Rc<GlProgram>, String> {
        if let Some(p) = self.programs.borrow().get(&key) {
            return Ok(p.clone());
        }
        self.prepare(key, sources)?;
        let (linking, label) = self
            .linking
            .borrow_mut()
            .remove(&key)
            .expect("prepared just above");
        let program = Rc::new(linking.finish(&label)?);
        self.programs.borrow_mut().insert(key, program.clone());
        Ok(program)
    }
}
