//! kamen-rig: MediaPipe Face Mesh's 478 landmarks → kamen's face parameters. Pure math, no I/O.
//!
//! Per frame, [`Rig::update`]:
//! 1. places the landmarks in 3-D ([`geometry::back_project`]: each on its pixel ray, focal length
//!    = image width) and fits the stable ones (forehead, nose, cheekbones, eye corners) to the
//!    neutral face with a robust scaled rigid fit (Umeyama / Kabsch via SVD): yaw, pitch, roll
//!    and position, relative to the calibrated neutral pose;
//! 2. undoes that pose and measures the face in its own frame ([`features`]): lid openings, iris
//!    offsets, lip gap, mouth width and corners, brow heights;
//! 3. maps the measurements to the wire format's values against the user's neutral face and
//!    adaptive eye levels, smooths each with a One-Euro filter ([`filter`]) and adds the ARKit
//!    blendshapes ([`shapes`]) and the thesis's ten values ([`legacy`]).
//!
//! Axes and signs are the wire format's (see `kamen_protocol`): +X the subject's left, +Y up, +Z
//! towards the camera; `yaw` > 0 face turned to its left, `pitch` > 0 tilted down, `roll` > 0
//! head tilted towards its right shoulder. ARKit "Left" is the subject's left.
//!
//! Blendshapes produced: `eyeBlinkLeft/Right`, `eyeWideLeft/Right`,
//! `eyeLook{In,Out,Up,Down}{Left,Right}`, `jawOpen`, `mouthSmileLeft/Right`,
//! `mouthFrownLeft/Right`, `mouthFunnel`, `mouthPucker`, `mouthStretchLeft/Right`,
//! `browInnerUp`, `browDownLeft/Right`, `browOuterUpLeft/Right` — each one a single geometric
//! quantity the landmarks measure reliably (no cheek puff or tongue: the mesh does not see them).

pub mod config;
mod eyes;
pub mod features;
pub mod filter;
pub mod geometry;
pub mod landmarks;
pub mod learned;
pub mod legacy;
mod mouth;
pub mod pnp;
mod profile;
pub mod reference;
mod rig;
pub mod shapes;
pub mod synthetic;

pub use config::{BrowConfig, EyeConfig, MouthConfig, RigConfig, Smoothing};
pub use filter::{OneEuro, OneEuroParams};
pub use profile::{Calibrator, DEFAULT_DISTANCE, PROFILE_VERSION, Profile};
pub use rig::{FaceInput, FaceParams, Rig};
pub use shapes::{ShapeInputs, arkit_shapes};
