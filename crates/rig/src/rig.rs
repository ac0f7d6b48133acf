//! Landmarks → face parameters, frame after frame.

use std::collections::BTreeMap;

use kamen_protocol::{
    ARKIT_BLENDSHAPES, Brows, Eyes, FaceFrame, Head, Legacy, MAX_HEAD_OFFSET, Mouth, VERSION,
};
use nalgebra::Rotation3;

use crate::config::RigConfig;
use crate::eyes::{EyeRange, blinks};
use crate::features::{self, Measurements};
use crate::filter::{OneEuro, OneEuroParams};
use crate::geometry::{self, Point};
use crate::landmarks;
use crate::learned::{self, RestLevels, Scores, relative};
use crate::legacy;
use crate::mouth::visemes;
use crate::profile::{Profile, fit};
use crate::reference::to_point;
use crate::shapes::{ShapeInputs, arkit_shapes, brow_up};

/// One frame's face parameters: the wire format's groups, always within its ranges.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FaceParams {
    /// A face was seen in this frame (otherwise the rest is the last pose held).
    pub face: bool,
    pub head: Head,
    pub eyes: Eyes,
    pub mouth: Mouth,
    pub brows: Brows,
    /// ARKit blendshapes: all 52 from a face model that scores them (the Face Landmarker),
    /// else the geometric ones (see the crate docs).
    pub shapes: BTreeMap<String, f32>,
    pub legacy: Legacy,
}

impl FaceParams {
    /// The wire format's frame.
    pub fn to_frame(&self, seq: u64, t_us: u64, source: &str) -> FaceFrame {
        FaceFrame {
            v: VERSION,
            seq,
            t_us,
            source: source.to_string(),
            face: self.face,
            head: Some(self.head),
            eyes: Some(self.eyes),
            mouth: Some(self.mouth),
            brows: Some(self.brows),
            shapes: self.shapes.clone(),
            legacy: Some(self.legacy),
        }
    }
}

/// A face lost for longer than this starts afresh (filters and adaptive levels keep no stale
/// state across a long gap).
const RESET_AFTER_US: u64 = 500_000;
/// Time step assumed when timestamps do not advance (a still image processed twice).
const FALLBACK_DT: f64 = 1.0 / 30.0;

/// What the face model saw in one frame.
#[derive(Debug, Clone, Copy)]
pub struct FaceInput<'a> {
    /// The mesh's 478 points (pixels, relative depth × width).
    pub landmarks: &'a [[f32; 3]],
    /// The model's blendshape scores in `kamen_protocol::ARKIT_BLENDSHAPES` order, when it
    /// gives them (the Face Landmarker does, FaceMesh does not).
    pub shapes: Option<&'a Scores>,
}

impl<'a> FaceInput<'a> {
    /// Landmarks alone (FaceMesh).
    pub fn landmarks(landmarks: &'a [[f32; 3]]) -> Self {
        FaceInput {
            landmarks,
            shapes: None,
        }
    }
}

#[derive(Debug, Clone)]
struct Filters {
    head_rotation: [OneEuro; 3],
    head_position: [OneEuro; 3],
    blink: [OneEuro; 4],
    /// The model's 52 scores relative to their rest levels.
    learned: [OneEuro; ARKIT_BLENDSHAPES.len()],
    gaze: [OneEuro; 4],
    mouth: [OneEuro; 6],
    brows: [OneEuro; 4],
    legacy: [OneEuro; 10],
}

impl Default for Filters {
    fn default() -> Self {
        Filters {
            head_rotation: Default::default(),
            head_position: Default::default(),
            blink: Default::default(),
            learned: std::array::from_fn(|_| OneEuro::default()),
            gaze: Default::default(),
            mouth: Default::default(),
            brows: Default::default(),
            legacy: Default::default(),
        }
    }
}

impl Filters {
    fn reset(&mut self) {
        *self = Filters::default();
    }
}

fn run<const N: usize>(
    filters: &mut [OneEuro; N],
    values: [f64; N],
    dt: f64,
    params: &OneEuroParams,
) -> [f64; N] {
    let mut out = values;
    for (o, f) in out.iter_mut().zip(filters.iter_mut()) {
        *o = f.filter(*o, dt, params);
    }
    out
}

/// Turns landmarks into face parameters; keeps the state that needs history (smoothing,
/// adaptive eye levels, the last pose).
pub struct Rig {
    config: RigConfig,
    profile: Profile,
    target: Vec<Point>,
    unit: f64,
    offset: Rotation3<f64>,
    eye_ranges: [EyeRange; 2],
    /// Where the model's scores rest for this user (when not calibrated).
    rest: RestLevels,
    filters: Filters,
    gaze: [[f32; 2]; 2],
    last: FaceParams,
    last_face_us: Option<u64>,
}

impl Rig {
    pub fn new(config: RigConfig) -> Self {
        let mut rig = Rig {
            config,
            profile: Profile::default(),
            target: Vec::new(),
            unit: 1.0,
            offset: Rotation3::identity(),
            eye_ranges: Default::default(),
            rest: RestLevels::default(),
            filters: Filters::default(),
            gaze: [[0.0; 2]; 2],
            last: FaceParams::default(),
            last_face_us: None,
        };
        rig.set_profile(Profile::default());
        rig
    }

    /// Uses a calibration from now on (and forgets what was learnt without it).
    pub fn set_profile(&mut self, profile: Profile) {
        let (target, unit) = profile.target();
        self.target = target;
        self.unit = unit;
        let [yaw, pitch, roll] = profile.head_offset.map(f64::from);
        self.offset = geometry::from_euler(yaw, pitch, roll);
        self.profile = profile;
        self.eye_ranges.iter_mut().for_each(EyeRange::clear);
        self.rest.clear();
        self.filters.reset();
    }

    pub fn profile(&self) -> &Profile {
        &self.profile
    }

    pub fn config(&self) -> &RigConfig {
        &self.config
    }

    /// One frame: what the face model saw, or `None` when no face was found (the last pose is
    /// held, `face` = false). `t_us` is the capture time in microseconds.
    pub fn update(
        &mut self,
        face: Option<FaceInput<'_>>,
        width: u32,
        height: u32,
        t_us: u64,
    ) -> FaceParams {
        let usable = |f: &FaceInput<'_>| {
            f.landmarks.len() >= landmarks::COUNT
                && width > 0
                && height > 0
                && f.landmarks.iter().flatten().all(|v| v.is_finite())
                && f.shapes.is_none_or(|s| s.iter().all(|v| v.is_finite()))
        };
        let Some(face) = face.filter(usable) else {
            self.last.face = false;
            return self.last.clone();
        };
        let dt = match self.last_face_us {
            Some(last) if t_us.saturating_sub(last) > RESET_AFTER_US || t_us < last => {
                self.filters.reset();
                self.eye_ranges.iter_mut().for_each(EyeRange::clear);
                0.0
            }
            Some(last) if t_us > last => (t_us - last) as f64 * 1e-6,
            Some(_) => FALLBACK_DT,
            None => 0.0,
        };
        self.last_face_us = Some(t_us);
        let points = face.landmarks;
        let fitted = fit(points, width, height, &self.target);
        let m = features::measure(&fitted.head_frame, self.unit);
        let camera_yaw = geometry::euler(&fitted.pose.rotation)[0] as f32;
        let mut params = self.parameters(
            &fitted.pose,
            &m,
            camera_yaw,
            points,
            width,
            height,
            t_us,
            dt,
        );
        if let Some(scores) = face.shapes {
            self.apply_learned(&mut params, scores, t_us, dt);
        }
        self.last = params.clone();
        params
    }

    /// The model's own scores in the outputs they measure better than the geometry (see
    /// README, "Face parameters"): every ARKit shape, the blinks (the mean of both measures),
    /// the smiles and the brows. Mouth opening, width, visemes and gaze stay geometric.
    fn apply_learned(&mut self, params: &mut FaceParams, scores: &Scores, t_us: u64, dt: f64) {
        let smoothing = &self.config.smoothing;
        let calibrated: Option<Scores> = self.profile.shape_rest.as_slice().try_into().ok();
        let rest = self.rest.update(t_us, scores, calibrated.as_ref());
        let filters = &mut self.filters;
        let mut value: Scores = std::array::from_fn(|i| relative(scores[i], rest[i]));
        for (v, f) in value.iter_mut().zip(filters.learned.iter_mut()) {
            *v = f
                .filter(f64::from(*v), dt, &smoothing.shapes)
                .clamp(0.0, 1.0) as f32;
        }
        let s = |name: &str| value[learned::index(name)];

        // Blinks: the geometric lid opening (smoothed) and the model's score agree on closed
        // eyes and err differently around them (the geometry lingers after a blink, the score
        // wavers on half-shut lids): their mean is the blink. The score is taken as it comes —
        // smoothing it too would add the lag the geometry already has.
        let eyes = &mut params.eyes;
        let score = |name: &str| scores[learned::index(name)];
        eyes.blink_l = (0.5 * (eyes.blink_l + score("eyeBlinkLeft"))).clamp(0.0, 1.0);
        eyes.blink_r = (0.5 * (eyes.blink_r + score("eyeBlinkRight"))).clamp(0.0, 1.0);
        params.mouth.smile_l = s("mouthSmileLeft");
        params.mouth.smile_r = s("mouthSmileRight");
        let up = |outer: &str, down: &str| {
            (0.5 * (s("browInnerUp") + s(outer)) - s(down)).clamp(-1.0, 1.0)
        };
        params.brows.up_l = up("browOuterUpLeft", "browDownLeft");
        params.brows.up_r = up("browOuterUpRight", "browDownRight");
        value[learned::index("eyeBlinkLeft")] = eyes.blink_l;
        value[learned::index("eyeBlinkRight")] = eyes.blink_r;
        params.shapes = ARKIT_BLENDSHAPES
            .iter()
            .zip(value)
            .map(|(name, v)| (name.to_string(), v))
            .collect();
    }

    #[allow(clippy::too_many_arguments)]
    fn parameters(
        &mut self,
        pose: &geometry::Similarity,
        m: &Measurements,
        camera_yaw: f32,
        points: &[[f32; 3]],
        width: u32,
        height: u32,
        t_us: u64,
        dt: f64,
    ) -> FaceParams {
        let smoothing = self.config.smoothing.clone();
        let neutral = self.profile.neutral;
        let filters = &mut self.filters;

        // Head: rotation relative to the neutral pose, position relative to the neutral place,
        // both in the neutral head's axes.
        let rotation = self.offset.inverse() * pose.rotation;
        let position = self.offset.inverse()
            * (pose.translation / pose.scale - to_point(self.profile.neutral_position));
        let [yaw, pitch, roll] = run(
            &mut filters.head_rotation,
            geometry::euler(&rotation),
            dt,
            &smoothing.head_rotation,
        );
        let [x, y, z] = run(
            &mut filters.head_position,
            [position.x, position.y, position.z],
            dt,
            &smoothing.head_position,
        );
        let limit = MAX_HEAD_OFFSET as f64;
        let head = Head {
            yaw: yaw as f32,
            pitch: pitch as f32,
            roll: roll as f32,
            x: x.clamp(-limit, limit) as f32,
            y: y.clamp(-limit, limit) as f32,
            z: z.clamp(-limit, limit) as f32,
        };

        // Eyes.
        let eyes_config = &self.config.eyes;
        let mut ratio = [0.0f32; 2];
        let mut closed = [0.0f32; 2];
        for side in 0..2 {
            let (open, closed_level) = self.eye_ranges[side].update(
                t_us,
                m.eye_opening[side],
                neutral.eye_opening[side],
                self.profile.eye_closed[side],
                eyes_config,
            );
            ratio[side] = m.eye_opening[side] / open;
            closed[side] = closed_level;
        }
        let blink = blinks(ratio, closed, camera_yaw, eyes_config);
        let wide = ratio.map(|r| ((r - 1.0) / 0.3).clamp(0.0, 1.0));
        let [blink_l, blink_r, wide_l, wide_r] = run(
            &mut filters.blink,
            [blink[0], blink[1], wide[0], wide[1]].map(f64::from),
            dt,
            &smoothing.blink,
        )
        .map(|v| v.clamp(0.0, 1.0) as f32);
        // The iris is hidden in a blink: hold the gaze from before it.
        if blink[0].max(blink[1]) < eyes_config.gaze_hold_blink {
            for side in 0..2 {
                let d = [
                    m.iris[side][0] - neutral.iris[side][0],
                    m.iris[side][1] - neutral.iris[side][1],
                ];
                self.gaze[side] = [
                    (d[0] / eyes_config.gaze_range_x).clamp(-1.0, 1.0),
                    (d[1] / eyes_config.gaze_range_y).clamp(-1.0, 1.0),
                ];
            }
        }
        let [glx, gly, grx, gry] = run(
            &mut filters.gaze,
            [
                self.gaze[0][0],
                self.gaze[0][1],
                self.gaze[1][0],
                self.gaze[1][1],
            ]
            .map(f64::from),
            dt,
            &smoothing.gaze,
        )
        .map(|v| v.clamp(-1.0, 1.0) as f32);
        let eyes = Eyes {
            blink_l,
            blink_r,
            gaze_l: [glx, gly],
            gaze_r: [grx, gry],
        };

        // Mouth.
        let mc = &self.config.mouth;
        let open = ((m.mouth_gap - neutral.mouth_gap) / mc.open_range).clamp(0.0, 1.0);
        let stretch = m.mouth_width / neutral.mouth_width.max(1e-6) - 1.0;
        let width_signed = if stretch >= 0.0 {
            stretch / mc.wide_range
        } else {
            stretch / mc.narrow_range
        }
        .clamp(-1.0, 1.0);
        let corner = |side: usize| {
            let rise = (m.corner_height[side] - neutral.corner_height[side]) / mc.smile_rise;
            let spread = (m.corner_spread[side] - neutral.corner_spread[side]) / mc.smile_spread;
            (
                (rise + 0.5 * spread.max(0.0)).clamp(0.0, 1.0),
                (-rise).clamp(0.0, 1.0),
            )
        };
        let ((smile_l, frown_l), (smile_r, frown_r)) = (corner(0), corner(1));
        let [open, width_signed, smile_l, smile_r, frown_l, frown_r] = run(
            &mut filters.mouth,
            [open, width_signed, smile_l, smile_r, frown_l, frown_r].map(f64::from),
            dt,
            &smoothing.mouth,
        )
        .map(|v| v as f32);
        let open = open.clamp(0.0, 1.0);
        let width_signed = width_signed.clamp(-1.0, 1.0);
        let mouth = Mouth {
            open,
            wide: width_signed.max(0.0),
            smile_l: smile_l.clamp(0.0, 1.0),
            smile_r: smile_r.clamp(0.0, 1.0),
            visemes: visemes(open, width_signed, mc.viseme_sigma),
        };

        // Brows: [left inner, left outer, right inner, right outer], −1..1.
        let bc = &self.config.brows;
        let brow = |side: usize, part: usize| {
            let d = m.brow_height[side][part] - neutral.brow_height[side][part];
            if d >= 0.0 {
                d / bc.raise_range
            } else {
                d / bc.lower_range
            }
        };
        let [li, lo, ri, ro] = run(
            &mut filters.brows,
            [brow(0, 0), brow(0, 1), brow(1, 0), brow(1, 1)].map(f64::from),
            dt,
            &smoothing.brows,
        )
        .map(|v| v.clamp(-1.0, 1.0) as f32);
        let brows = Brows {
            up_l: brow_up([li, lo]),
            up_r: brow_up([ri, ro]),
        };

        let shapes = arkit_shapes(&ShapeInputs {
            eyes,
            mouth,
            width: width_signed,
            frown: [frown_l, frown_r],
            eye_wide: [wide_l, wide_r],
            brows: [[li, lo], [ri, ro]],
        });

        let raw = legacy::compute(points, width, height);
        let smoothed = run(
            &mut filters.legacy,
            [
                raw.gap,
                raw.rot,
                raw.nod,
                raw.turn,
                raw.blink_l,
                raw.blink_r,
                raw.eye_l_h,
                raw.eye_r_h,
                raw.eye_l_v,
                raw.eye_r_v,
            ]
            .map(f64::from),
            dt,
            &smoothing.legacy,
        )
        .map(|v| v as f32);
        let [gap, rot, nod, turn, lbl, lbr, elh, erh, elv, erv] = smoothed;
        let legacy = Legacy {
            gap,
            rot,
            nod,
            turn,
            blink_l: lbl,
            blink_r: lbr,
            eye_l_h: elh,
            eye_r_h: erh,
            eye_l_v: elv,
            eye_r_v: erv,
        };

        FaceParams {
            face: true,
            head,
            eyes,
            mouth,
            brows,
            shapes,
            legacy,
        }
    }
}
