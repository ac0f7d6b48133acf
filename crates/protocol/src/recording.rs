//! The tracker's JSONL line (also its recording format): the frame's landmarks, the face
//! model's own blendshape scores and the face frame sent on the wire.

use serde::de::{MapAccess, Visitor};
use serde::ser::SerializeMap;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::{ARKIT_BLENDSHAPES, FaceFrame};

/// One line of the tracker's JSONL output, which is also its recording format.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordedFrame {
    /// 0-based index of the frame in its source.
    pub frame: u64,
    /// Strictly increasing over a run, whatever the source's own clock did (see `clock`).
    pub t_us: u64,
    pub face: bool,
    /// 478 landmarks `[x, y, z]` in pixels, or `None` without a face.
    pub landmarks: Option<Vec<[f32; 3]>>,
    /// The face model's 52 ARKit scores as it gave them (raw, unsmoothed), by name; `None`
    /// without a face or with a model that gives none (FaceMesh).
    #[serde(default)]
    pub blendshapes: Option<Blendshapes>,
    pub params: FaceFrame,
    /// Set when the source's clock was not usable for this frame; absent when it was.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clock: Option<ClockNote>,
}

/// Why a recorded frame's `t_us` is not the source's own timestamp.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ClockNote {
    /// The video container's timestamp was missing or did not increase: `t_us` follows the
    /// frame rate from the previous frame.
    FrameRate,
    /// The clock repeated or went back: `t_us` is the previous frame's plus 1 µs.
    Nudged,
}

/// The 52 ARKit blendshape scores in [`ARKIT_BLENDSHAPES`] order, written as a JSON object by
/// name (no map is built to write a line).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Blendshapes(pub [f32; ARKIT_BLENDSHAPES.len()]);

impl Blendshapes {
    /// The score of `name`, if it is an ARKit name.
    pub fn get(&self, name: &str) -> Option<f32> {
        ARKIT_BLENDSHAPES
            .iter()
            .position(|n| *n == name)
            .map(|i| self.0[i])
    }
}

impl Serialize for Blendshapes {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        let mut map = serializer.serialize_map(Some(self.0.len()))?;
        for (name, value) in ARKIT_BLENDSHAPES.iter().zip(&self.0) {
            map.serialize_entry(name, value)?;
        }
        map.end()
    }
}

impl<'de> Deserialize<'de> for Blendshapes {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct Scores;
        impl<'de> Visitor<'de> for Scores {
            type Value = Blendshapes;

            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("the 52 ARKit blendshape scores by name")
            }

            fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Blendshapes, A::Error> {
                let mut scores = [None; ARKIT_BLENDSHAPES.len()];
                while let Some((name, value)) = map.next_entry::<String, f32>()? {
                    let i = ARKIT_BLENDSHAPES
                        .iter()
                        .position(|n| *n == name)
                        .ok_or_else(|| {
                            serde::de::Error::custom(format!("{name} is not an ARKit blendshape"))
                        })?;
                    scores[i] = Some(value);
                }
                let mut out = [0.0; ARKIT_BLENDSHAPES.len()];
                for (i, s) in scores.iter().enumerate() {
                    out[i] = s.ok_or_else(|| {
                        serde::de::Error::custom(format!("{} is missing", ARKIT_BLENDSHAPES[i]))
                    })?;
                }
                Ok(Blendshapes(out))
            }
        }
        deserializer.deserialize_map(Scores)
    }
}
