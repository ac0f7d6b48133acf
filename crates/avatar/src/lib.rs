//! kamen-avatar: everything about an avatar that is not the GPU.
//!
//! - [`Avatar::load`]: glTF 2.0 (`.gltf` with external or embedded buffers, `.glb`) and VRM
//!   0.x / 1.0, resolving buffers and images itself (no file system, so it runs in wasm):
//!   node hierarchy, several skinned meshes, sparse morph targets with their names, base
//!   colour textures (PNG, JPEG, WebP), VRM humanoid bones and expressions.
//! - [`skeleton`]: world and joint matrices, CPU skinning, head framing.
//! - [`Morpher`]: sparse CPU morph blending.
//! - [`Config`] and [`Rig`]: face parameters → bone rotations and morph weights, from kamen's
//!   config format, the thesis's format, or defaults by VRM metadata and common names.
//! - [`vrm`], [`expression`], [`look_at`], [`constraint`], [`mtoon`]: VRM 1.0 / 0.x expressions
//!   with their overrides and binds, lookAt, node constraints, MToon material parameters.
//! - [`spring`]: VRM spring bones (hair and clothes that swing), simulated at a fixed step.
//! - [`Timeline`]: the jitter buffer interpolating received frames to the render rate.

mod accessor;
mod budget;
pub mod compressed;
pub mod config;
pub mod constraint;
pub mod expression;
pub mod face;
pub mod load;
pub mod lod;
pub mod look_at;
pub mod mapping;
mod material;
mod mesh;
pub mod model;
pub mod morph;
pub mod morph_names;
pub mod mtoon;
mod order;
mod pod;
pub mod skeleton;
pub mod spring;
pub mod vrm;

pub use budget::{DEFAULT_BUDGET_BYTES, LoadOptions};
pub use config::{Config, ConfigError};
pub use face::{Applied, Face, Param, Timeline};
pub use load::external_uris;
pub use mapping::{Rig, Role, find_bone};
pub use model::{Avatar, Format};
pub use morph::{CopyRing, Morpher};
pub use skeleton::{Pose, head_bounds, joint_matrices, world_matrices};

/// Why an avatar could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    #[error(
        "unsupported required glTF extension{}: {} (kamen supports {}; the page also decodes \
         {} and {})",
        if .0.len() > 1 { "s" } else { "" },
        .0.join(", "),
        load::SUPPORTED_REQUIRED_EXTENSIONS.join(", "),
        compressed::MESHOPT,
        compressed::DRACO
    )]
    UnsupportedExtensions(Vec<String>),
    #[error("{0}")]
    Invalid(String),
    #[error("missing external file `{0}`")]
    MissingResource(String),
    #[error("cannot decode {0}")]
    Image(String),
    #[error("too big to load: {0}")]
    TooBig(String),
}
