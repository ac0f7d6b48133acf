//! The tracker's core, as thin glue: RGB frame → kamen-mesh landmarks → kamen-rig parameters;
//! and the neutral-face calibration.

use kamen_mesh::{BLENDSHAPE_NAMES, FaceMesh, ImageView, MeshConfig};
use kamen_protocol::{Blendshapes, FaceFrame};
use kamen_rig::learned::from_named;
use kamen_rig::{Calibrator, FaceInput, Profile, Rig, RigConfig};

use crate::error::TrackerError;
use crate::source::Frame;

pub struct Analyzer {
    mesh: FaceMesh,
    rig: Rig,
    source_id: String,
}

/// What one frame gave.
pub struct Analysis {
    /// The first face's 478 landmarks in pixels, if a face was found.
    pub landmarks: Option<Vec<[f32; 3]>>,
    /// Its 52 ARKit blendshape scores as the Face Landmarker gave them (FaceMesh gives none).
    pub blendshapes: Option<Blendshapes>,
    pub params: FaceFrame,
}

impl Analyzer {
    pub fn new(
        mesh: &MeshConfig,
        rig: RigConfig,
        profile: Option<Profile>,
        source_id: String,
    ) -> Result<Self, TrackerError> {
        let mesh = FaceMesh::new(mesh).map_err(|e| TrackerError::Mesh(e.to_string()))?;
        let mut rig = Rig::new(rig);
        if let Some(profile) = profile {
            rig.set_profile(profile);
        }
        Ok(Analyzer {
            mesh,
            rig,
            source_id,
        })
    }

    pub fn analyze(&mut self, frame: &Frame) -> Result<Analysis, TrackerError> {
        // Unsmoothed landmarks (`process`, not MediaPipe's video-mode smoothing): the rig
        // smooths each output itself, tuned for them.
        let faces = self
            .mesh
            .process(ImageView {
                width: frame.width,
                height: frame.height,
                data: &frame.rgb,
            })
            .map_err(|e| TrackerError::Mesh(e.to_string()))?;
        let (landmarks, blendshapes) = match faces.into_iter().next() {
            Some(face) => {
                let scores = face
                    .blendshapes
                    .map(|b| Blendshapes(from_named(&BLENDSHAPE_NAMES, &b, face.tongue_out)));
                (Some(face.landmarks), scores)
            }
            None => (None, None),
        };
        let input = landmarks.as_deref().map(|landmarks| FaceInput {
            landmarks,
            shapes: blendshapes.as_ref().map(|b| &b.0),
        });
        let params = self
            .rig
            .update(input, frame.width, frame.height, frame.t_us)
            .to_frame(frame.seq, frame.t_us, &self.source_id);
        Ok(Analysis {
            landmarks,
            blendshapes,
            params,
        })
    }

    /// The picture jumped (a looped video): track afresh instead of from the last face.
    pub fn restart(&mut self) {
        self.mesh.reset();
    }

    pub fn set_profile(&mut self, profile: Profile) {
        self.rig.set_profile(profile);
    }
}

/// A neutral-face capture in progress.
pub struct Calibration {
    calibrator: Calibrator,
    needed: usize,
    done: usize,
}

impl Calibration {
    pub fn new(frames: usize) -> Self {
        Calibration {
            calibrator: Calibrator::new(frames),
            needed: frames,
            done: 0,
        }
    }

    /// Adds a frame's face; returns the profile once enough frames are in.
    pub fn push(&mut self, face: FaceInput<'_>, width: u32, height: u32) -> Option<Profile> {
        let progress = self.calibrator.push(face, width, height);
        self.done = (progress * self.needed as f32).round() as usize;
        if progress < 1.0 {
            return None;
        }
        std::mem::replace(&mut self.calibrator, Calibrator::new(self.needed)).finish()
    }

    /// Frames captured, frames needed.
    pub fn progress(&self) -> (usize, usize) {
        (self.done, self.needed)
    }
}
