//! A generated idle face, for `--idle`: what a person at rest in front of the camera does, so that
//! avatars look alive without a camera. Pure: the face at time `t` depends only on the seed and
//! `t` (sampled at non-decreasing times).
//!
//! The motion (every figure below is drawn per seed within the ranges given):
//! - **head**: slow sway, each axis a sum of sines at incommensurate multiples of the breathing
//!   rate (12–18 breaths a minute), a few degrees of yaw, pitch and roll and millimetres of
//!   position; breathing itself nods the head and lifts it slightly; the head turns a little
//!   (4° per gaze unit) after each gaze shift, more slowly than the eyes;
//! - **blinks**: every 2.5–6 s (the first within 1.2 s), closing in a third of 150–250 ms, held
//!   shut a fifth, opening more slowly; one in eight is a double blink, one in ten incomplete;
//! - **gaze**: a new small target every 1–3 s (a third of them back near the centre), reached by
//!   a saccade of 20–80 ms (longer for larger jumps, minimum-jerk) and held; the upper lids
//!   follow a downward gaze a little;
//! - **brows**: neutral but for a faint drift and, every 6–16 s, a small raise (inner halves
//!   more than outer) that also widens the eyes a touch;
//! - **mouth**: closed; every 9–22 s a gentle, slightly lopsided smile for a few seconds.
//!
//! Every group is filled as the rig fills it: the ARKit shapes by the rig's own table, the
//! thesis's values measured on the reference face posed and shaped this way.

use std::collections::VecDeque;
use std::f64::consts::TAU;

use fastrand::Rng;
use kamen_protocol::{Brows, Eyes, Head, Mouth};
use kamen_rig::shapes::brow_up;
use kamen_rig::{FaceParams, RigConfig, ShapeInputs, arkit_shapes, legacy};

/// Frames per second of the generated face.
pub const IDLE_FPS: u32 = 30;

/// The seed used when none is given.
pub const DEFAULT_SEED: u64 = 1;

/// The raw motion at one moment, before it becomes face parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Motion {
    pub head: Head,
    /// Lid closure of both eyes, 0..1 (blinks and the lid following the gaze).
    pub blink: f32,
    /// Gaze of both eyes, `[x, y]`, −1..1.
    pub gaze: [f32; 2],
    /// Brow raise, `[[inner, outer]; 2]` for `[left, right]`.
    pub brows: [[f32; 2]; 2],
    /// Smile per side `[left, right]`.
    pub smile: [f32; 2],
    /// Eyes opened wider than neutral (with a brow raise).
    pub eye_wide: f32,
}

/// The generated face of one seed.
pub struct IdleFace {
    config: RigConfig,
    breathing: Sines,
    sway: [Sines; 6],
    blinks: Track<Envelope>,
    fixations: Track<Fixation>,
    brow_raises: Track<Raise>,
    smiles: Track<Raise>,
}

impl IdleFace {
    /// The face for `seed`; `config` is the rig's (its ranges place the lids and irises of the
    /// face the thesis's values are measured on).
    pub fn new(seed: u64, config: RigConfig) -> Self {
        let mut rng = Rng::with_seed(seed);
        let breath_hz = rng_range(&mut rng, 0.2, 0.3);
        let breathing = Sines::new(&mut rng, 1.0, &[(1.0, 1.0)], breath_hz);
        // Amplitudes (radians, metres) and [(multiple of the breathing rate, weight)].
        let axes: [(f64, &[(f64, f64)]); 6] = [
            (
                2.0f64.to_radians(),
                &[(0.19, 0.6), (0.44, 0.3), (1.07, 0.1)],
            ),
            (
                1.2f64.to_radians(),
                &[(0.157, 0.6), (0.38, 0.3), (0.87, 0.1)],
            ),
            (
                1.0f64.to_radians(),
                &[(0.124, 0.6), (0.33, 0.3), (0.77, 0.1)],
            ),
            (0.006, &[(0.117, 0.7), (0.29, 0.3)]),
            (0.003, &[(0.171, 0.7), (0.52, 0.3)]),
            (0.008, &[(0.093, 0.7), (0.245, 0.3)]),
        ];
        let sway = axes.map(|(amplitude, parts)| Sines::new(&mut rng, amplitude, parts, breath_hz));
        let mut track_rng = || Rng::with_seed(rng.u64(..));
        IdleFace {
            config,
            breathing,
            sway,
            blinks: Track::new(track_rng(), |rng| rng_range(rng, 0.4, 1.2)),
            // The first fixation starts at once, already on its target.
            fixations: Track::new(track_rng(), |_| 0.0),
            brow_raises: BROW_RAISE.track(track_rng()),
            smiles: SMILE.track(track_rng()),
        }
    }

    /// The motion at `t` seconds from the start.
    pub fn motion(&mut self, t: f64) -> Motion {
        let blink = self
            .blinks
            .update(t, next_blinks)
            .iter()
            .map(|b| b.at(t))
            .fold(0.0, f64::max);
        let fixation = *self
            .fixations
            .update(t, next_fixation)
            .back()
            .expect("a fixation from the start");
        let brows = self
            .brow_raises
            .update(t, |rng, start, _| BROW_RAISE.next(rng, start));
        let brow = sum_sides(brows, t);
        let smile = sum_sides(
            self.smiles
                .update(t, |rng, start, _| SMILE.next(rng, start)),
            t,
        );

        let gaze = fixation.eyes(t);
        // Fixational drift: the eyes are never perfectly still.
        let drift = GAZE_DRIFT * (TAU * 0.31 * t).sin();
        let gaze = [gaze[0] + drift, gaze[1] + 0.6 * drift];
        let follow = fixation.head(t);
        let breath = self.breathing.at(t);
        let [yaw, pitch, roll, x, y, z] = self.sway.each_ref().map(|s| s.at(t));
        let head = Head {
            yaw: (yaw + HEAD_FOLLOW_YAW * follow[0]) as f32,
            pitch: (pitch + BREATH_PITCH * breath - HEAD_FOLLOW_PITCH * follow[1]) as f32,
            roll: roll as f32,
            x: x as f32,
            y: (y + BREATH_RISE * breath) as f32,
            z: z as f32,
        };
        // The upper lids follow a downward gaze.
        let lids = blink + LID_FOLLOW * (-gaze[1]).max(0.0) * (1.0 - blink);
        let tone = BROW_TONE * (TAU * 0.07 * t).sin();
        let raise = |side: usize| [tone + brow[side], tone + BROW_OUTER * brow[side]];
        Motion {
            head,
            blink: lids.clamp(0.0, 1.0) as f32,
            gaze: gaze.map(|g| g.clamp(-1.0, 1.0) as f32),
            brows: [raise(0), raise(1)].map(|b| b.map(|v| v.clamp(-1.0, 1.0) as f32)),
            smile: smile.map(|v| v.clamp(0.0, 1.0) as f32),
            eye_wide: (EYE_WIDE_PER_RAISE * 0.5 * (brow[0] + brow[1])).clamp(0.0, 1.0) as f32,
        }
    }

    /// The face parameters at `t` seconds from the start.
    pub fn at(&mut self, t: f64) -> FaceParams {
        let m = self.motion(t);
        let eyes = Eyes {
            blink_l: m.blink,
            blink_r: m.blink,
            gaze_l: m.gaze,
            gaze_r: m.gaze,
        };
        let mouth = Mouth {
            smile_l: m.smile[0],
            smile_r: m.smile[1],
            ..Mouth::default()
        };
        let shapes = arkit_shapes(&ShapeInputs {
            eyes,
            mouth,
            width: 0.0,
            frown: [0.0; 2],
            eye_wide: [m.eye_wide; 2],
            brows: m.brows,
        });
        FaceParams {
            face: true,
            head: m.head,
            eyes,
            mouth,
            brows: Brows {
                up_l: brow_up(m.brows[0]),
                up_r: brow_up(m.brows[1]),
            },
            shapes,
            legacy: legacy::from_params(&m.head, &eyes, &mouth, &self.config),
        }
    }
}

/// Breathing's nod (radians at the top of a breath) and rise (metres).
const BREATH_PITCH: f64 = 0.006;
const BREATH_RISE: f64 = 0.0015;
/// Head turn per unit of gaze (radians) once it has followed a gaze shift.
const HEAD_FOLLOW_YAW: f64 = 0.07;
const HEAD_FOLLOW_PITCH: f64 = 0.04;
/// How long the head takes to follow a gaze shift, seconds.
const HEAD_FOLLOW_S: f64 = 0.6;
/// Gaze drift between saccades (gaze units).
const GAZE_DRIFT: f64 = 0.012;
/// Lid closure per unit of downward gaze.
const LID_FOLLOW: f64 = 0.25;
/// The brows' slow drift about neutral.
const BROW_TONE: f64 = 0.03;
/// The outer half of a brow rises this much of the inner half.
const BROW_OUTER: f64 = 0.7;
/// Eye widening per unit of brow raise.
const EYE_WIDE_PER_RAISE: f64 = 0.4;

fn rng_range(rng: &mut Rng, low: f64, high: f64) -> f64 {
    low + (high - low) * rng.f64()
}

/// Mostly mid-range: the mean of two uniform draws.
fn rng_central(rng: &mut Rng, low: f64, high: f64) -> f64 {
    low + (high - low) * 0.5 * (rng.f64() + rng.f64())
}

fn smoothstep(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * (3.0 - 2.0 * x)
}

/// The minimum-jerk profile of a quick, smooth movement from 0 to 1.
fn minimum_jerk(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * x * (10.0 - 15.0 * x + 6.0 * x * x)
}

/// A weighted sum of sines with random phases, at most `amplitude` in size.
struct Sines {
    parts: Vec<(f64, f64, f64)>,
}

impl Sines {
    /// `parts`: (frequency as a multiple of `base_hz`, weight); weights sum to 1.
    fn new(rng: &mut Rng, amplitude: f64, parts: &[(f64, f64)], base_hz: f64) -> Self {
        Sines {
            parts: parts
                .iter()
                .map(|&(multiple, weight)| {
                    let hz = multiple * base_hz * rng_range(rng, 0.92, 1.08);
                    (TAU * hz, amplitude * weight, TAU * rng.f64())
                })
                .collect(),
        }
    }

    fn at(&self, t: f64) -> f64 {
        self.parts
            .iter()
            .map(|&(w, a, phase)| a * (w * t + phase).sin())
            .sum()
    }
}

/// Makes the events that begin at a time, after the last one, and says when the next ones begin.
type NextEvents<E> = fn(&mut Rng, f64, Option<&E>) -> (Vec<E>, f64);

/// Something that happens over a stretch of time.
trait Timed {
    fn start(&self) -> f64;
    fn end(&self) -> f64;
}

/// A stream of events, generated ahead of time from its own random numbers (so that one kind of
/// event does not change another) and forgotten once over.
struct Track<E> {
    rng: Rng,
    events: VecDeque<E>,
    next_start: f64,
}

impl<E: Timed> Track<E> {
    fn new(mut rng: Rng, first: impl FnOnce(&mut Rng) -> f64) -> Self {
        let next_start = first(&mut rng);
        Track {
            rng,
            events: VecDeque::new(),
            next_start,
        }
    }

    /// The events that may matter at `t` (the last one started is kept even when over: it can
    /// hold a state, like a fixation). `next(rng, start, last)` makes the events beginning at
    /// `start` (after the event `last`) and says when the following ones begin.
    fn update(&mut self, t: f64, next: NextEvents<E>) -> &VecDeque<E> {
        while self.next_start <= t {
            let (events, following) = next(&mut self.rng, self.next_start, self.events.back());
            self.events.extend(events);
            self.next_start = following;
        }
        while self.events.len() > 1 && self.events[0].end() <= t && self.events[1].start() <= t {
            self.events.pop_front();
        }
        &self.events
    }
}

/// A rise, a hold and a fall, to `depth` (a blink's lid, a gesture's strength); durations in
/// seconds.
#[derive(Debug, Clone, Copy)]
struct Envelope {
    start: f64,
    rise: f64,
    hold: f64,
    fall: f64,
    depth: f64,
}

impl Timed for Envelope {
    fn start(&self) -> f64 {
        self.start
    }
    fn end(&self) -> f64 {
        self.start + self.rise + self.hold + self.fall
    }
}

impl Envelope {
    fn at(&self, t: f64) -> f64 {
        let u = t - self.start;
        let level = if u < 0.0 {
            0.0
        } else if u < self.rise {
            smoothstep(u / self.rise)
        } else if u < self.rise + self.hold {
            1.0
        } else {
            1.0 - smoothstep((u - self.rise - self.hold) / self.fall)
        };
        self.depth * level
    }
}

fn blink(rng: &mut Rng, start: f64) -> Envelope {
    let duration = rng_range(rng, 0.15, 0.25);
    Envelope {
        start,
        rise: 0.33 * duration,
        hold: 0.2 * duration,
        fall: 0.47 * duration,
        depth: if rng.f64() < 0.1 {
            rng_range(rng, 0.6, 0.85)
        } else {
            rng_range(rng, 0.97, 1.0)
        },
    }
}

fn next_blinks(rng: &mut Rng, start: f64, _: Option<&Envelope>) -> (Vec<Envelope>, f64) {
    let first = blink(rng, start);
    let mut blinks = vec![first];
    if rng.f64() < 0.125 {
        let gap = rng_range(rng, 0.05, 0.15);
        let mut second = blink(rng, first.end() + gap);
        second.depth = second.depth.max(0.9);
        blinks.push(second);
    }
    (blinks, start + rng_central(rng, 2.5, 6.0))
}

/// A gaze shift to a target, then holding it.
#[derive(Debug, Clone, Copy)]
struct Fixation {
    start: f64,
    from: [f64; 2],
    to: [f64; 2],
    /// How long the saccade takes.
    saccade: f64,
}

impl Timed for Fixation {
    fn start(&self) -> f64 {
        self.start
    }
    fn end(&self) -> f64 {
        self.start + HEAD_FOLLOW_S.max(self.saccade)
    }
}

impl Fixation {
    fn towards(&self, t: f64, duration: f64) -> [f64; 2] {
        let k = minimum_jerk((t - self.start) / duration);
        [0, 1].map(|i| self.from[i] + k * (self.to[i] - self.from[i]))
    }

    fn eyes(&self, t: f64) -> [f64; 2] {
        self.towards(t, self.saccade)
    }

    fn head(&self, t: f64) -> [f64; 2] {
        self.towards(t, HEAD_FOLLOW_S)
    }
}

fn next_fixation(rng: &mut Rng, start: f64, last: Option<&Fixation>) -> (Vec<Fixation>, f64) {
    let to = if rng.f64() < 0.35 {
        [rng_range(rng, -0.08, 0.08), rng_range(rng, -0.06, 0.06)]
    } else {
        [rng_range(rng, -0.4, 0.4), rng_range(rng, -0.25, 0.25)]
    };
    let from = last.map_or(to, |l| l.to);
    let distance = (to[0] - from[0]).hypot(to[1] - from[1]);
    let fixation = Fixation {
        start,
        from,
        to,
        // The saccadic main sequence: ~2.2 ms per degree (a gaze unit is ~27°) after ~20 ms.
        saccade: 0.021 + 0.06 * distance,
    };
    (vec![fixation], start + rng_central(rng, 1.0, 3.0))
}

/// A brow raise or a smile: rise, hold, fall; per side `[left, right]`.
#[derive(Debug, Clone, Copy)]
struct Raise {
    envelope: Envelope,
    sides: [f64; 2],
}

impl Timed for Raise {
    fn start(&self) -> f64 {
        self.envelope.start
    }
    fn end(&self) -> f64 {
        self.envelope.end()
    }
}

impl Raise {
    fn at(&self, t: f64) -> [f64; 2] {
        let level = self.envelope.at(t);
        self.sides.map(|s| s * level)
    }
}

fn sum_sides(raises: &VecDeque<Raise>, t: f64) -> [f64; 2] {
    raises.iter().fold([0.0; 2], |sum, r| {
        let [l, r] = r.at(t);
        [sum[0] + l, sum[1] + r]
    })
}

/// How a kind of gesture (a brow raise, a smile) goes: ranges in seconds, `amplitude` per
/// side, the sides differing by up to `lopsided` (a fraction).
struct Gesture {
    first: (f64, f64),
    every: (f64, f64),
    amplitude: (f64, f64),
    lopsided: f64,
    rise: (f64, f64),
    hold: (f64, f64),
    fall: (f64, f64),
}

const BROW_RAISE: Gesture = Gesture {
    first: (2.0, 6.0),
    every: (6.0, 16.0),
    amplitude: (0.15, 0.4),
    lopsided: 0.1,
    rise: (0.2, 0.35),
    hold: (0.4, 1.2),
    fall: (0.5, 0.8),
};

const SMILE: Gesture = Gesture {
    first: (4.0, 9.0),
    every: (9.0, 22.0),
    amplitude: (0.2, 0.4),
    lopsided: 0.15,
    rise: (0.5, 0.9),
    hold: (1.5, 3.5),
    fall: (0.9, 1.4),
};

impl Gesture {
    fn track(&self, rng: Rng) -> Track<Raise> {
        Track::new(rng, |rng| rng_range(rng, self.first.0, self.first.1))
    }

    fn next(&self, rng: &mut Rng, start: f64) -> (Vec<Raise>, f64) {
        let mut draw = |(low, high): (f64, f64)| rng_range(rng, low, high);
        let size = draw(self.amplitude);
        let tilt = draw((-self.lopsided, self.lopsided));
        let raise = Raise {
            envelope: Envelope {
                start,
                rise: draw(self.rise),
                hold: draw(self.hold),
                fall: draw(self.fall),
                depth: 1.0,
            },
            sides: [size * (1.0 + tilt), size * (1.0 - tilt)],
        };
        (
            vec![raise],
            start + rng_central(rng, self.every.0, self.every.1),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use kamen_protocol::Legacy;

    const SEED: u64 = DEFAULT_SEED;

    fn face(seed: u64) -> IdleFace {
        IdleFace::new(seed, RigConfig::default())
    }

    /// `(time, motion)` every `step` seconds for `seconds`.
    fn motions(seed: u64, seconds: f64, step: f64) -> Vec<(f64, Motion)> {
        let mut face = face(seed);
        (0..(seconds / step) as usize)
            .map(|i| {
                let t = i as f64 * step;
                (t, face.motion(t))
            })
            .collect()
    }

    /// Stretches where `on` holds, as `(start, end)` times.
    fn stretches(samples: &[(f64, Motion)], on: impl Fn(&Motion) -> bool) -> Vec<(f64, f64)> {
        let mut found = Vec::new();
        let mut since = None;
        for (t, m) in samples {
            match (on(m), since) {
                (true, None) => since = Some(*t),
                (false, Some(s)) => {
                    found.push((s, *t));
                    since = None;
                }
                _ => {}
            }
        }
        found
    }

    #[test]
    fn the_same_seed_gives_the_same_face_however_it_is_sampled() {
        let mut every_frame = face(SEED);
        let mut sparse = face(SEED);
        for i in 0..30 * 60 {
            let t = i as f64 / f64::from(IDLE_FPS);
            let a = every_frame.at(t);
            if i % 7 == 0 {
                assert_eq!(a, sparse.at(t), "at {t} s");
            }
        }
        let other = face(SEED + 1).at(3.0);
        assert_ne!(face(SEED).at(3.0), other);
    }

    #[test]
    fn blinks_are_paced_and_shaped_like_real_ones() {
        // Millisecond steps over ten minutes: the blink shapes and rhythm.
        let samples = motions(SEED, 600.0, 0.001);
        let blinks: Vec<(f64, f64)> = stretches(&samples, |m| m.blink > 0.1)
            .into_iter()
            .filter(|(s, e)| {
                samples[(s / 0.001) as usize..(e / 0.001) as usize]
                    .iter()
                    .any(|(_, m)| m.blink > 0.5)
            })
            .collect();
        assert!(
            blinks[0].0 < 1.3,
            "the first blink comes soon: {:?}",
            blinks[0]
        );
        // Above 0.1 for 84% of a 150–250 ms blink (a little longer when looking down).
        for (s, e) in &blinks {
            assert!((0.12..0.23).contains(&(e - s)), "a blink {s}..{e}");
        }
        // Sequences start 2.5–6 s apart; a double blink's second one follows within 0.4 s.
        let mut doubles = 0;
        let mut sequence_starts = vec![blinks[0].0];
        for pair in blinks.windows(2) {
            if pair[1].0 - pair[0].1 < 0.4 {
                doubles += 1;
            } else {
                sequence_starts.push(pair[1].0);
            }
        }
        let intervals: Vec<f64> = sequence_starts.windows(2).map(|p| p[1] - p[0]).collect();
        assert!(
            intervals.iter().all(|i| (2.5..6.05).contains(i)),
            "{intervals:?}"
        );
        let per_minute = sequence_starts.len() as f64 / 10.0;
        assert!((10.0..20.0).contains(&per_minute), "{per_minute} a minute");
        assert!((3..=30).contains(&doubles), "{doubles} double blinks");
        println!(
            "{} blinks in 10 min ({per_minute:.1} a minute), {doubles} doubles",
            blinks.len()
        );
    }

    #[test]
    fn gaze_jumps_quickly_and_holds() {
        let samples = motions(SEED, 300.0, 0.001);
        // Saccades: faster than half a gaze unit a second (the drift is ~0.03).
        let speed = |i: usize| {
            let (a, b) = (samples[i - 1].1.gaze, samples[i].1.gaze);
            (b[0] - a[0]).hypot(b[1] - a[1]) / 0.001
        };
        let moving: Vec<(f64, f64)> = {
            let with_speed: Vec<(f64, Motion)> = (1..samples.len())
                .map(|i| {
                    let mut m = samples[i].1;
                    m.blink = speed(i);
                    (samples[i].0, m)
                })
                .collect();
            stretches(&with_speed, |m| m.blink > 0.5)
        };
        assert!(moving.len() > 100, "{} saccades in 5 min", moving.len());
        for (s, e) in &moving {
            assert!(e - s < 0.1, "a saccade of {} ms", (e - s) * 1e3);
        }
        let holds: Vec<f64> = moving.windows(2).map(|p| p[1].0 - p[0].1).collect();
        // A tiny gaze shift can go unseen here, merging two holds.
        let held = holds.iter().filter(|h| (0.9..3.0).contains(*h)).count();
        assert!(held * 10 >= holds.len() * 9, "{holds:?}");
        assert!(holds.iter().all(|h| (0.9..6.0).contains(h)), "{holds:?}");
        for (_, m) in &samples {
            assert!(m.gaze[0].abs() < 0.45 && m.gaze[1].abs() < 0.3, "{m:?}");
        }
    }

    #[test]
    fn the_head_sways_a_few_degrees_slowly() {
        let samples = motions(SEED, 300.0, 1.0 / 30.0);
        let range = |f: fn(&Motion) -> f32| {
            let values = samples.iter().map(|(_, m)| f(m));
            let (low, high) = values.fold((f32::MAX, f32::MIN), |(l, h), v| (l.min(v), h.max(v)));
            high - low
        };
        for (name, f) in [
            ("yaw", (|m: &Motion| m.head.yaw) as fn(&Motion) -> f32),
            ("pitch", |m| m.head.pitch),
            ("roll", |m| m.head.roll),
        ] {
            let degrees = range(f).to_degrees();
            assert!((1.0..10.0).contains(&degrees), "{name} spans {degrees}°");
        }
        for (name, f) in [
            ("x", (|m: &Motion| m.head.x) as fn(&Motion) -> f32),
            ("y", |m| m.head.y),
            ("z", |m| m.head.z),
        ] {
            let metres = range(f);
            assert!((0.002..0.03).contains(&metres), "{name} spans {metres} m");
        }
        for pair in samples.windows(2) {
            let (a, b) = (pair[0].1.head, pair[1].1.head);
            let turn = (b.yaw - a.yaw)
                .hypot(b.pitch - a.pitch)
                .hypot(b.roll - a.roll);
            assert!(
                turn.to_degrees() * 30.0 < 15.0,
                "{}°/s",
                turn.to_degrees() * 30.0
            );
        }
    }

    #[test]
    fn brows_and_mouth_are_mostly_at_rest() {
        let samples = motions(SEED, 300.0, 1.0 / 30.0);
        let share = |on: fn(&Motion) -> bool| {
            samples.iter().filter(|(_, m)| on(m)).count() as f64 / samples.len() as f64
        };
        let raised = share(|m| m.brows[0][0] > 0.1);
        let smiling = share(|m| m.smile[0].max(m.smile[1]) > 0.05);
        assert!(
            (0.02..0.3).contains(&raised),
            "brows raised {raised} of the time"
        );
        assert!(
            (0.05..0.4).contains(&smiling),
            "smiling {smiling} of the time"
        );
        let most = |f: fn(&Motion) -> f32| samples.iter().map(|(_, m)| f(m)).fold(0.0, f32::max);
        assert!((0.15..0.5).contains(&most(|m| m.brows[0][0])));
        assert!((0.15..0.5).contains(&most(|m| m.smile[0])));
        assert!(most(|m| m.eye_wide) < 0.25);
    }

    #[test]
    fn every_frame_is_valid_and_every_group_filled_as_the_rig_does() {
        let mut face = face(SEED);
        let (mut closed, mut open) = (0, 0);
        for i in 0..30 * 120 {
            let t = i as f64 / f64::from(IDLE_FPS);
            let params = face.at(t);
            let frame = params.to_frame(i, 0, "idle");
            frame.validate().unwrap_or_else(|e| panic!("at {t} s: {e}"));
            assert!(frame.face);
            let mouth = frame.mouth.unwrap();
            assert_eq!((mouth.open, mouth.wide), (0.0, 0.0));
            assert_eq!(mouth.visemes, Default::default());
            assert_eq!(params.shapes.len(), 26);
            assert_eq!(params.shapes["eyeBlinkLeft"], params.eyes.blink_l);
            assert_eq!(params.shapes["mouthSmileRight"], mouth.smile_r);
            let legacy = params.legacy;
            if params.eyes.blink_l > 0.9 {
                closed += 1;
                assert!(legacy.blink_l < Legacy::BLINK_THRESHOLD, "{legacy:?}");
                assert!(legacy.blink_r < Legacy::BLINK_THRESHOLD, "{legacy:?}");
            } else if params.eyes.blink_l < 0.1 {
                open += 1;
                assert!(legacy.blink_l > Legacy::BLINK_THRESHOLD, "{legacy:?}");
                assert!(legacy.blink_r > Legacy::BLINK_THRESHOLD, "{legacy:?}");
                assert!(legacy.gap < 0.01, "{legacy:?}");
                for ratio in [
                    legacy.eye_l_h,
                    legacy.eye_r_h,
                    legacy.eye_l_v,
                    legacy.eye_r_v,
                ] {
                    assert!((0.2..0.8).contains(&ratio), "{legacy:?}");
                }
            }
        }
        assert!(
            closed > 10 && open > 3000,
            "{closed} closed, {open} open frames"
        );
    }
}
