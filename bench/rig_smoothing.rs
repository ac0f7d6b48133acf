//! kamen-rig smoothing benchmark: jitter on a still stretch of a real clip, raw (the baseline:
//! the rig's output with smoothing off) against the same values through the default One-Euro
//! filters, and the lag of each filter on an artificial step added to that stretch. Prints JSON lines; exits non-zero when a floor is missed
//! (filtered jitter ≤ ½ raw, ≤ 1 frame to reach half of the step).
//!
//! `cargo bench -p kamen-rig --bench rig_smoothing`

#[path = "../crates/rig/tests/common/mod.rs"]
mod common;

use kamen_rig::FaceInput;
use kamen_rig::{FaceParams, OneEuro, OneEuroParams, Rig, RigConfig};
use kamen_testdata::{decode_video, grid_clip};

/// lbbc2a frames 48–74: mouth closed, eyes open, head nearly still.
const CLIP: &str = "lbbc2a";
const STILL: std::ops::Range<usize> = 48..75;
const DT: f64 = 0.04;

/// Frame-to-frame noise: the standard deviation of white noise that would give these second
/// differences (`x[t+1] − 2x[t] + x[t−1]` has variance 6σ² for white noise, and is blind to the
/// slow motion of a face that is only nearly still).
fn jitter(values: &[f64]) -> f64 {
    let second: Vec<f64> = values
        .windows(3)
        .map(|w| w[2] - 2.0 * w[1] + w[0])
        .collect();
    (second.iter().map(|d| d * d).sum::<f64>() / second.len() as f64 / 6.0).sqrt()
}

/// Frames after a step (added to the real signal at `step_at`) until the filter's output has
/// moved by `fraction` of it, relative to the filtered signal without the step; `None` if it
/// does not get there within the stretch.
fn lag(
    raw: &[f64],
    step_at: usize,
    step: f64,
    params: &OneEuroParams,
    fraction: f64,
) -> Option<usize> {
    let (mut plain, mut stepped) = (OneEuro::default(), OneEuro::default());
    let response: Vec<f64> = raw
        .iter()
        .enumerate()
        .map(|(i, v)| {
            let with_step = v + if i >= step_at { step } else { 0.0 };
            stepped.filter(with_step, DT, params) - plain.filter(*v, DT, params)
        })
        .collect();
    response[step_at..]
        .iter()
        .position(|r| r * step.signum() >= fraction * step.abs())
}

type Output = (
    &'static str,
    fn(&FaceParams) -> f32,
    fn(&RigConfig) -> OneEuroParams,
    f64,
);

fn main() {
    let clip = grid_clip(CLIP);
    let frames = decode_video(&clip.path);
    let (width, height) = (frames[0].width, frames[0].height);
    let landmarks = common::video_landmarks(&frames);
    let run = |config: RigConfig| -> Vec<FaceParams> {
        let mut rig = Rig::new(config);
        landmarks
            .iter()
            .enumerate()
            .map(|(i, l)| {
                rig.update(
                    l.as_deref().map(FaceInput::landmarks),
                    width,
                    height,
                    common::frame_time(i),
                )
            })
            .collect()
    };
    // KAMEN_RIG_CONFIG: a RigConfig JSON to measure instead of the defaults (for tuning).
    let defaults: RigConfig = match std::env::var("KAMEN_RIG_CONFIG") {
        Ok(json) => serde_json::from_str(&json).expect("KAMEN_RIG_CONFIG is a RigConfig"),
        Err(_) => RigConfig::default(),
    };
    let mut raw_config = defaults.clone();
    let s = &mut raw_config.smoothing;
    for p in [
        &mut s.head_rotation,
        &mut s.head_position,
        &mut s.blink,
        &mut s.gaze,
        &mut s.mouth,
        &mut s.brows,
        &mut s.legacy,
    ] {
        p.enabled = false;
    }
    let raw = run(raw_config);

    // (output, value, its filter parameters, step size: a quick but ordinary change in one frame)
    let outputs: [Output; 13] = [
        (
            "head.yaw",
            |p| p.head.yaw,
            |c| c.smoothing.head_rotation,
            10f64.to_radians(),
        ),
        (
            "head.pitch",
            |p| p.head.pitch,
            |c| c.smoothing.head_rotation,
            10f64.to_radians(),
        ),
        (
            "head.roll",
            |p| p.head.roll,
            |c| c.smoothing.head_rotation,
            10f64.to_radians(),
        ),
        ("head.x", |p| p.head.x, |c| c.smoothing.head_position, 0.03),
        ("head.y", |p| p.head.y, |c| c.smoothing.head_position, 0.03),
        ("head.z", |p| p.head.z, |c| c.smoothing.head_position, 0.05),
        (
            "eyes.blink_l",
            |p| p.eyes.blink_l,
            |c| c.smoothing.blink,
            1.0,
        ),
        (
            "eyes.gaze_l.x",
            |p| p.eyes.gaze_l[0],
            |c| c.smoothing.gaze,
            0.5,
        ),
        (
            "eyes.gaze_l.y",
            |p| p.eyes.gaze_l[1],
            |c| c.smoothing.gaze,
            0.5,
        ),
        ("mouth.open", |p| p.mouth.open, |c| c.smoothing.mouth, 0.5),
        ("brows.up_l", |p| p.brows.up_l, |c| c.smoothing.brows, 0.5),
        ("legacy.nod", |p| p.legacy.nod, |c| c.smoothing.legacy, 10.0),
        (
            "legacy.blinkL",
            |p| p.legacy.blink_l,
            |c| c.smoothing.legacy,
            -0.2,
        ),
    ];
    let mut all_ok = true;
    for (name, value, params, step) in outputs {
        let raw_series: Vec<f64> = raw[STILL].iter().map(|p| value(p) as f64).collect();
        let params = params(&defaults);
        // The rig's filter on the same stretch, started fresh so that both see the same input.
        let mut filter = OneEuro::default();
        let filtered_series: Vec<f64> = raw_series
            .iter()
            .map(|v| filter.filter(*v, DT, &params))
            .collect();
        let (jr, jf) = (jitter(&raw_series), jitter(&filtered_series));
        let step_at = raw_series.len() / 2;
        let lag50 = lag(&raw_series, step_at, step, &params, 0.5);
        let lag90 = lag(&raw_series, step_at, step, &params, 0.9);
        // A value pinned at its range's end (open eyes, closed mouth) has nothing to smooth.
        let pinned = raw_series
            .iter()
            .filter(|v| **v == 0.0 || **v == 1.0)
            .count();
        let measurable = pinned * 2 < raw_series.len();
        let ratio = if measurable { Some(jf / jr) } else { None };
        let ok = ratio.is_none_or(|r| r <= 0.5) && lag50.is_some_and(|l| l <= 1);
        all_ok &= ok;
        println!(
            "{}",
            serde_json::json!({
                "bench": "rig_smoothing", "clip": CLIP, "frames": format!("{}..{}", STILL.start, STILL.end),
                "output": name, "jitter_raw": jr, "jitter_filtered": jf, "jitter_ratio": ratio,
                "step": step, "lag50_frames": lag50, "lag90_frames": lag90,
                "params": { "min_cutoff": params.min_cutoff, "beta": params.beta, "d_cutoff": params.d_cutoff },
                "floor_ok": ok,
            })
        );
    }
    println!(
        "{}",
        serde_json::json!({ "bench": "rig_smoothing", "summary": true, "floor_ok": all_ok })
    );
    if !all_ok {
        std::process::exit(1);
    }
}
