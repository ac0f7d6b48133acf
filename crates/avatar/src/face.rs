//! The face state an avatar is posed from: the last values of every frame group, face
//! parameter paths (`head.yaw`, `shapes.jawOpen`, `legacy.gap`, …), and the jitter buffer
//! that interpolates received frames to the render rate.

use std::collections::{BTreeMap, VecDeque};
use std::fmt;
use std::str::FromStr;

use kamen_protocol::{ARKIT_BLENDSHAPES, Brows, Eyes, FaceFrame, Head, Legacy, Mouth};

/// One of the thesis's ten values.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LegacyField {
    Gap,
    Rot,
    Nod,
    Turn,
    BlinkL,
    BlinkR,
    EyeLH,
    EyeRH,
    EyeLV,
    EyeRV,
}

const LEGACY_NAMES: [(LegacyField, &str); 10] = [
    (LegacyField::Gap, "gap"),
    (LegacyField::Rot, "rot"),
    (LegacyField::Nod, "nod"),
    (LegacyField::Turn, "turn"),
    (LegacyField::BlinkL, "blinkL"),
    (LegacyField::BlinkR, "blinkR"),
    (LegacyField::EyeLH, "eye_L_H"),
    (LegacyField::EyeRH, "eye_R_H"),
    (LegacyField::EyeLV, "eye_L_V"),
    (LegacyField::EyeRV, "eye_R_V"),
];

impl LegacyField {
    pub fn of(self, l: &Legacy) -> f32 {
        match self {
            LegacyField::Gap => l.gap,
            LegacyField::Rot => l.rot,
            LegacyField::Nod => l.nod,
            LegacyField::Turn => l.turn,
            LegacyField::BlinkL => l.blink_l,
            LegacyField::BlinkR => l.blink_r,
            LegacyField::EyeLH => l.eye_l_h,
            LegacyField::EyeRH => l.eye_r_h,
            LegacyField::EyeLV => l.eye_l_v,
            LegacyField::EyeRV => l.eye_r_v,
        }
    }
}

/// A face parameter, named by its path in the frame.
#[derive(Debug, Clone, PartialEq)]
pub enum Param {
    HeadYaw,
    HeadPitch,
    HeadRoll,
    HeadX,
    HeadY,
    HeadZ,
    BlinkL,
    BlinkR,
    GazeLX,
    GazeLY,
    GazeRX,
    GazeRY,
    MouthOpen,
    MouthWide,
    SmileL,
    SmileR,
    VisemeA,
    VisemeI,
    VisemeU,
    VisemeE,
    VisemeO,
    BrowUpL,
    BrowUpR,
    /// `shapes.<ARKit name>`; 0 when the frame does not carry it.
    Shape(String),
    Legacy(LegacyField),
}

const PATHS: [(&str, Param); 23] = [
    ("head.yaw", Param::HeadYaw),
    ("head.pitch", Param::HeadPitch),
    ("head.roll", Param::HeadRoll),
    ("head.x", Param::HeadX),
    ("head.y", Param::HeadY),
    ("head.z", Param::HeadZ),
    ("eyes.blink_l", Param::BlinkL),
    ("eyes.blink_r", Param::BlinkR),
    ("eyes.gaze_l.x", Param::GazeLX),
    ("eyes.gaze_l.y", Param::GazeLY),
    ("eyes.gaze_r.x", Param::GazeRX),
    ("eyes.gaze_r.y", Param::GazeRY),
    ("mouth.open", Param::MouthOpen),
    ("mouth.wide", Param::MouthWide),
    ("mouth.smile_l", Param::SmileL),
    ("mouth.smile_r", Param::SmileR),
    ("mouth.visemes.a", Param::VisemeA),
    ("mouth.visemes.i", Param::VisemeI),
    ("mouth.visemes.u", Param::VisemeU),
    ("mouth.visemes.e", Param::VisemeE),
    ("mouth.visemes.o", Param::VisemeO),
    ("brows.up_l", Param::BrowUpL),
    ("brows.up_r", Param::BrowUpR),
];

impl FromStr for Param {
    type Err = String;
    fn from_str(path: &str) -> Result<Self, String> {
        if let Some((_, p)) = PATHS.iter().find(|(name, _)| *name == path) {
            return Ok(p.clone());
        }
        if let Some(name) = path.strip_prefix("shapes.") {
            // A misspelt name would read 0 forever: only the names a frame can carry.
            return if ARKIT_BLENDSHAPES.contains(&name) {
                Ok(Param::Shape(name.to_string()))
            } else {
                Err(format!(
                    "`{path}` is not an ARKit blendshape (shapes.<name> takes one of the 52, \
                     e.g. shapes.jawOpen, shapes.eyeBlinkLeft, shapes.mouthSmileLeft)"
                ))
            };
        }
        if let Some(name) = path.strip_prefix("legacy.")
            && let Some((field, _)) = LEGACY_NAMES.iter().find(|(_, n)| *n == name)
        {
            return Ok(Param::Legacy(*field));
        }
        Err(format!(
            "unknown face parameter `{path}` (expected head.yaw|pitch|roll|x|y|z, eyes.blink_l|blink_r, \
             eyes.gaze_l.x|y, eyes.gaze_r.x|y, mouth.open|wide|smile_l|smile_r, mouth.visemes.a|i|u|e|o, \
             brows.up_l|up_r, shapes.<ARKit name> or legacy.<thesis name>)"
        ))
    }
}

impl fmt::Display for Param {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Param::Shape(name) => write!(f, "shapes.{name}"),
            Param::Legacy(field) => {
                let name = LEGACY_NAMES
                    .iter()
                    .find(|(l, _)| l == field)
                    .map(|(_, n)| *n);
                write!(f, "legacy.{}", name.unwrap_or("?"))
            }
            other => {
                let path = PATHS.iter().find(|(_, p)| p == other).map(|(n, _)| *n);
                f.write_str(path.unwrap_or("?"))
            }
        }
    }
}

/// The current values of every face parameter: the last received value of each group.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Face {
    pub head: Head,
    pub eyes: Eyes,
    pub mouth: Mouth,
    pub brows: Brows,
    pub shapes: BTreeMap<String, f32>,
    pub legacy: Legacy,
    /// Whether any thesis values arrived (the thesis's bones move only then).
    pub has_legacy: bool,
}

impl Face {
    /// Takes the groups a frame carries; a frame without a face changes nothing (last pose holds).
    pub fn update(&mut self, frame: &FaceFrame) {
        if !frame.face {
            return;
        }
        if let Some(h) = frame.head {
            self.head = h;
        }
        if let Some(e) = frame.eyes {
            self.eyes = e;
        }
        if let Some(m) = frame.mouth {
            self.mouth = m;
        }
        if let Some(b) = frame.brows {
            self.brows = b;
        }
        if !frame.shapes.is_empty() {
            self.shapes = frame.shapes.clone();
        }
        if let Some(l) = frame.legacy {
            self.legacy = l;
            self.has_legacy = true;
        }
    }

    pub fn value(&self, param: &Param) -> f32 {
        let (h, e, m, b) = (&self.head, &self.eyes, &self.mouth, &self.brows);
        match param {
            Param::HeadYaw => h.yaw,
            Param::HeadPitch => h.pitch,
            Param::HeadRoll => h.roll,
            Param::HeadX => h.x,
            Param::HeadY => h.y,
            Param::HeadZ => h.z,
            Param::BlinkL => e.blink_l,
            Param::BlinkR => e.blink_r,
            Param::GazeLX => e.gaze_l[0],
            Param::GazeLY => e.gaze_l[1],
            Param::GazeRX => e.gaze_r[0],
            Param::GazeRY => e.gaze_r[1],
            Param::MouthOpen => m.open,
            Param::MouthWide => m.wide,
            Param::SmileL => m.smile_l,
            Param::SmileR => m.smile_r,
            Param::VisemeA => m.visemes.a,
            Param::VisemeI => m.visemes.i,
            Param::VisemeU => m.visemes.u,
            Param::VisemeE => m.visemes.e,
            Param::VisemeO => m.visemes.o,
            Param::BrowUpL => b.up_l,
            Param::BrowUpR => b.up_r,
            Param::Shape(name) => self.shapes.get(name).copied().unwrap_or(0.0),
            Param::Legacy(field) => field.of(&self.legacy),
        }
    }

    /// `a` at `t` = 0, `b` at 1; shapes present in only one side fade from/to 0.
    pub fn lerp(a: &Face, b: &Face, t: f32) -> Face {
        let l = |x: f32, y: f32| x + (y - x) * t;
        let l2 = |x: [f32; 2], y: [f32; 2]| [l(x[0], y[0]), l(x[1], y[1])];
        let mut shapes = BTreeMap::new();
        for name in a.shapes.keys().chain(b.shapes.keys()) {
            let va = a.shapes.get(name).copied().unwrap_or(0.0);
            let vb = b.shapes.get(name).copied().unwrap_or(0.0);
            shapes.insert(name.clone(), l(va, vb));
        }
        let (la, lb) = (&a.legacy, &b.legacy);
        Face {
            head: Head {
                yaw: l(a.head.yaw, b.head.yaw),
                pitch: l(a.head.pitch, b.head.pitch),
                roll: l(a.head.roll, b.head.roll),
                x: l(a.head.x, b.head.x),
                y: l(a.head.y, b.head.y),
                z: l(a.head.z, b.head.z),
            },
            eyes: Eyes {
                blink_l: l(a.eyes.blink_l, b.eyes.blink_l),
                blink_r: l(a.eyes.blink_r, b.eyes.blink_r),
                gaze_l: l2(a.eyes.gaze_l, b.eyes.gaze_l),
                gaze_r: l2(a.eyes.gaze_r, b.eyes.gaze_r),
            },
            mouth: Mouth {
                open: l(a.mouth.open, b.mouth.open),
                wide: l(a.mouth.wide, b.mouth.wide),
                smile_l: l(a.mouth.smile_l, b.mouth.smile_l),
                smile_r: l(a.mouth.smile_r, b.mouth.smile_r),
                visemes: kamen_protocol::Visemes {
                    a: l(a.mouth.visemes.a, b.mouth.visemes.a),
                    i: l(a.mouth.visemes.i, b.mouth.visemes.i),
                    u: l(a.mouth.visemes.u, b.mouth.visemes.u),
                    e: l(a.mouth.visemes.e, b.mouth.visemes.e),
                    o: l(a.mouth.visemes.o, b.mouth.visemes.o),
                },
            },
            brows: Brows {
                up_l: l(a.brows.up_l, b.brows.up_l),
                up_r: l(a.brows.up_r, b.brows.up_r),
            },
            shapes,
            legacy: Legacy {
                gap: l(la.gap, lb.gap),
                rot: l(la.rot, lb.rot),
                nod: l(la.nod, lb.nod),
                turn: l(la.turn, lb.turn),
                // The thesis thresholds blinks: interpolating would invent half-closed lids.
                blink_l: if t < 0.5 { la.blink_l } else { lb.blink_l },
                blink_r: if t < 0.5 { la.blink_r } else { lb.blink_r },
                eye_l_h: l(la.eye_l_h, lb.eye_l_h),
                eye_r_h: l(la.eye_r_h, lb.eye_r_h),
                eye_l_v: l(la.eye_l_v, lb.eye_l_v),
                eye_r_v: l(la.eye_r_v, lb.eye_r_v),
            },
            has_legacy: a.has_legacy || b.has_legacy,
        }
    }
}

/// The frame a rendered pose last reached.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Applied {
    pub seq: u64,
    pub t_us: u64,
}

#[derive(Debug, Clone)]
struct Keyframe {
    t_us: u64,
    seq: u64,
    face: Face,
}

/// Jitter buffer: frames arrive with capture times `t_us`; poses are sampled at the render
/// rate, a short delay behind the newest frame, interpolating between the two around it.
///
/// The sender's clock is mapped to the local one by the smallest observed `arrival − t_us`
/// over recent frames (the fastest frame had the least network delay), so clocks need not
/// agree. The delay is one typical frame interval (at most 100 ms): enough to always have a
/// frame on each side while frames keep coming at their rate.
#[derive(Debug, Clone)]
pub struct Timeline {
    frames: VecDeque<Keyframe>,
    offsets: VecDeque<i64>,
    interval_us: Option<f64>,
    face: Face,
    /// Interpolate (default); off: every sample is the newest frame.
    pub smoothing: bool,
    last: Option<Applied>,
    /// The `source` of the frames on the timeline.
    source: String,
}

const OFFSET_WINDOW: usize = 90;
const MAX_DELAY_US: f64 = 100_000.0;
/// A pause in the sender's clock after which the timeline starts afresh (no interpolation
/// across it, the clocks mapped again).
const LONG_GAP_US: u64 = 2_000_000;

impl Default for Timeline {
    fn default() -> Self {
        Timeline {
            frames: VecDeque::new(),
            offsets: VecDeque::new(),
            interval_us: None,
            face: Face::default(),
            smoothing: true,
            last: None,
            source: String::new(),
        }
    }
}

impl Timeline {
    /// Adds a received frame; `now_us` is the local receive time.
    pub fn push(&mut self, frame: &FaceFrame, now_us: u64) {
        // A late or repeated frame changes nothing, not even the newest face.
        let Some(t_us) = self.admit(frame.t_us, frame.seq, &frame.source) else {
            return;
        };
        self.face.update(frame);
        self.store(t_us, frame.seq, now_us);
    }

    /// The face as of the newest received frame (what the pose converges to).
    pub fn newest(&self) -> &Face {
        &self.face
    }

    /// Adds a thesis message (no timestamp: its arrival time stands for the capture time).
    pub fn push_thesis(&mut self, legacy: &Legacy, seq: u64, now_us: u64) {
        let Some(t_us) = self.admit(now_us, seq, "") else {
            return;
        };
        self.face.legacy = *legacy;
        self.face.has_legacy = true;
        self.store(t_us, seq, now_us);
    }

    /// Where a frame (`seq` from `source`, captured at `t_us`) goes on the timeline, if it
    /// does. The timeline starts afresh only for a restarted sender — a `seq` that goes back,
    /// another `source` — or after a long pause; then a newer `seq` is the newest frame (at
    /// least 1 µs after the previous one, for clocks that repeat), a repeated `seq` or one
    /// captured before the newest frame is ignored.
    fn admit(&mut self, t_us: u64, seq: u64, source: &str) -> Option<u64> {
        let restarted = self.frames.back().is_none_or(|newest| {
            seq < newest.seq || source != self.source || t_us > newest.t_us + LONG_GAP_US
        });
        if restarted {
            self.frames.clear();
            self.offsets.clear();
            source.clone_into(&mut self.source);
            return Some(t_us);
        }
        let newest = self.frames.back().expect("not restarted: a newest frame");
        if seq == newest.seq || t_us < newest.t_us {
            return None;
        }
        let t_us = t_us.max(newest.t_us + 1);
        let dt = (t_us - newest.t_us) as f64;
        self.interval_us = Some(match self.interval_us {
            Some(i) => i + (dt.min(MAX_DELAY_US) - i) * 0.1,
            None => dt.min(MAX_DELAY_US),
        });
        Some(t_us)
    }

    fn store(&mut self, t_us: u64, seq: u64, now_us: u64) {
        self.offsets.push_back(now_us as i64 - t_us as i64);
        if self.offsets.len() > OFFSET_WINDOW {
            self.offsets.pop_front();
        }
        let face = self.face.clone();
        self.frames.push_back(Keyframe { t_us, seq, face });
    }

    /// Interpolation delay behind the newest frame, µs.
    pub fn delay_us(&self) -> f64 {
        if self.smoothing {
            self.interval_us.unwrap_or(0.0).min(MAX_DELAY_US)
        } else {
            0.0
        }
    }

    /// The face to render at local time `now_us`, or `None` before the first frame.
    pub fn sample(&mut self, now_us: u64) -> Option<Face> {
        let newest = self.frames.back()?;
        if !self.smoothing || self.frames.len() == 1 {
            let (face, applied) = (
                newest.face.clone(),
                Applied {
                    seq: newest.seq,
                    t_us: newest.t_us,
                },
            );
            self.keep_last_only();
            self.last = Some(applied);
            return Some(face);
        }
        let offset = *self.offsets.iter().min().expect("a frame has an offset");
        let at = now_us as f64 - offset as f64 - self.delay_us();
        // Drop frames no longer needed: keep the last one at or before `at`.
        while self.frames.len() > 1 && (self.frames[1].t_us as f64) <= at {
            self.frames.pop_front();
        }
        let a = &self.frames[0];
        let (face, reached) = match self.frames.get(1) {
            Some(b) if (a.t_us as f64) < at => {
                let t = ((at - a.t_us as f64) / (b.t_us - a.t_us) as f64) as f32;
                (Face::lerp(&a.face, &b.face, t.clamp(0.0, 1.0)), a)
            }
            Some(_) => (a.face.clone(), a),
            None => (a.face.clone(), a),
        };
        let applied = Applied {
            seq: reached.seq,
            t_us: reached.t_us,
        };
        if (reached.t_us as f64) <= at {
            self.last = Some(applied);
        }
        Some(face)
    }

    fn keep_last_only(&mut self) {
        while self.frames.len() > 1 {
            self.frames.pop_front();
        }
    }

    /// The newest frame the sampled poses have fully reached.
    pub fn applied(&self) -> Option<Applied> {
        self.last
    }
}
