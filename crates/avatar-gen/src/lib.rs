//! kamen's own default avatar, generated from code: a stylised head and shoulders with a
//! skeleton (Hips … Head, Jaw, eyes, upper eyelids, the joints of the hair's and drawstrings'
//! strands) and ARKit/VRM morph targets, written as a binary glTF and as VRM 1.0; plus the
//! background images the animator offers.
//!
//! Everything is deterministic: the same code writes the same bytes.

mod anatomy;
pub mod backgrounds;
mod body;
mod drape;
mod expressions;
mod eyes;
mod gltf_out;
mod hair;
mod head;
pub mod image;
mod mask;
mod model;
pub mod preview;
mod shape;
mod textures;
mod tube;
mod vrm_out;

use std::path::Path;

use anyhow::Context;
use glam::Vec3;

pub use expressions::{TARGET_COUNT, Target};
pub use model::{Avatar, Joint};

/// Where the generated files go inside an assets directory.
pub const AVATAR_FILE: &str = "avatars/kamen.glb";
pub const VRM_FILE: &str = "avatars/kamen.vrm";
pub const BACKGROUND_DIR: &str = "backgrounds";

/// Builds the avatar in memory.
pub fn build_avatar() -> Avatar {
    let anatomy = anatomy::Anatomy::new();
    let [left_eye, right_eye] = anatomy.eyes.map(|e| e.centre);
    let mut skeleton = model::Skeleton::new(Joint::ALL.map(|joint| match joint {
        Joint::Hips => Vec3::new(0.0, 1.0, -0.02),
        Joint::Spine => Vec3::new(0.0, 1.13, -0.02),
        Joint::Chest => Vec3::new(0.0, 1.30, -0.022),
        Joint::Neck => Vec3::new(0.0, 1.465, -0.016),
        Joint::Head => Vec3::new(0.0, 1.525, -0.018),
        Joint::Jaw => anatomy.jaw_pivot,
        Joint::LeftEye | Joint::LeftEyelid => left_eye,
        Joint::RightEye | Joint::RightEyelid => right_eye,
    }));
    let head = head::build(&anatomy);
    let eyes = eyes::build(&anatomy);
    let (hair, mut strands) = hair::build(&mut skeleton);
    let body = body::build(&anatomy, &mut skeleton);
    strands.extend(body.strands);

    let mut skin = head.skin;
    skin.append(eyes.lids);
    let face = model::Mesh {
        name: "Face",
        primitives: vec![
            skin,
            head.mouth,
            head.teeth,
            head.tongue,
            eyes.lashes,
            eyes.brows,
        ],
        morphed: true,
    };
    let eye_mesh = model::Mesh {
        name: "Eyes",
        primitives: vec![eyes.eyeballs],
        morphed: false,
    };
    let hair = model::Mesh {
        name: "Hair",
        primitives: vec![hair, mask::build()],
        morphed: false,
    };
    let body_mesh = model::Mesh {
        name: "Body",
        primitives: vec![body.neck, body.hoodie, body.accents],
        morphed: false,
    };
    Avatar {
        skeleton,
        strands,
        meshes: vec![face, eye_mesh, hair, body_mesh],
        textures: textures::all(&anatomy),
    }
}

/// The avatar as a binary glTF file.
pub fn avatar_glb(avatar: &Avatar) -> Vec<u8> {
    gltf_out::to_glb(avatar)
}

/// The avatar as VRM 1.0 (MToon, spring bones, expressions, lookAt).
pub fn avatar_vrm(avatar: &Avatar) -> Vec<u8> {
    vrm_out::to_vrm(avatar)
}

/// Writes the avatar (glTF and VRM) and the backgrounds under `assets_dir`; returns the paths
/// written.
pub fn write_assets(assets_dir: &Path, avatar: &Avatar) -> anyhow::Result<Vec<std::path::PathBuf>> {
    let mut written = Vec::new();
    let mut files = vec![
        (assets_dir.join(AVATAR_FILE), avatar_glb(avatar)),
        (assets_dir.join(VRM_FILE), avatar_vrm(avatar)),
    ];
    for background in backgrounds::all() {
        files.push((
            assets_dir
                .join(BACKGROUND_DIR)
                .join(format!("{}.png", background.name)),
            background.png,
        ));
    }
    for (path, bytes) in files {
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        std::fs::write(&path, bytes).with_context(|| format!("writing {}", path.display()))?;
        written.push(path);
    }
    Ok(written)
}
