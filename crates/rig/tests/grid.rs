//! Blinks, mouth and the thesis's values on the six GRID clips (video mode, every frame), and
//! every produced frame passes the wire format's validation.

mod common;

use common::{auc, counts, f1};

use kamen_rig::FaceInput;
use std::process::{Command, Stdio};

use kamen_rig::{Rig, RigConfig};
use kamen_testdata::{decode_video, grid_clips};

#[test]
fn blinks_mouth_and_legacy_on_grid_clips() {
    let python = common::mediapipe_python();
    for clip in grid_clips() {
        let frames = decode_video(&clip.path);
        let (width, height) = (frames[0].width, frames[0].height);
        let landmarks = common::video_landmarks(&frames);
        let mut rig = Rig::new(RigConfig::default());
        let mut shut = Vec::new();
        let mut open = Vec::new();
        let mut legacy = Vec::new();
        for (i, l) in landmarks.iter().enumerate() {
            let params = rig.update(
                l.as_deref().map(FaceInput::landmarks),
                width,
                height,
                common::frame_time(i),
            );
            assert!(params.face, "{}: no face at frame {i}", clip.name);
            let frame = params.to_frame(i as u64, common::frame_time(i), "test");
            frame
                .validate()
                .unwrap_or_else(|e| panic!("{} frame {i}: {e}", clip.name));
            shut.push(params.eyes.blink_l > 0.5 && params.eyes.blink_r > 0.5);
            open.push(params.mouth.open);
            legacy.push(kamen_rig::legacy::compute(
                l.as_ref().unwrap(),
                width,
                height,
            ));
        }
        let labels = &clip.labels;
        let blink_f1 = f1(counts(&shut, &labels.eyes_closed_frames));
        let mouth_auc = auc(
            &open,
            &labels.mouth_open_frames,
            &labels.mouth_closed_frames,
        );

        // The thesis's values against OpenCV on the same landmarks.
        let input = serde_json::json!({ "width": width, "height": height,
            "frames": landmarks.iter().flatten().collect::<Vec<_>>() });
        let mut child = Command::new(&python)
            .arg(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/tests/thesis_legacy.py"
            ))
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("{python}: {e} (run scripts/setup.sh --test)"));
        serde_json::to_writer(child.stdin.take().unwrap(), &input).unwrap();
        let out = child.wait_with_output().unwrap();
        assert!(out.status.success(), "thesis_legacy.py failed");
        let reference: Vec<kamen_protocol::Legacy> = serde_json::from_slice(&out.stdout).unwrap();
        let mut worst_ratio: f64 = 0.0;
        let mut worst_angle: f64 = 0.0;
        for (ours, theirs) in legacy.iter().zip(&reference) {
            let ratios = [
                (ours.gap, theirs.gap),
                (ours.rot, theirs.rot),
                (ours.blink_l, theirs.blink_l),
                (ours.blink_r, theirs.blink_r),
                (ours.eye_l_h, theirs.eye_l_h),
                (ours.eye_r_h, theirs.eye_r_h),
                (ours.eye_l_v, theirs.eye_l_v),
                (ours.eye_r_v, theirs.eye_r_v),
            ];
            for (a, b) in ratios {
                worst_ratio = worst_ratio.max((a - b).abs() as f64);
            }
            for (a, b) in [(ours.nod, theirs.nod), (ours.turn, theirs.turn)] {
                worst_angle = worst_angle.max((a - b).abs() as f64);
            }
        }
        println!(
            "{}: blink F1 {blink_f1:.3}, mouth-open AUC {mouth_auc:.3}, legacy vs cv2: ratios ≤ {worst_ratio:.1e}, nod/turn ≤ {worst_angle:.1e}",
            clip.name
        );
        assert!(blink_f1 >= 0.9, "{}: blink F1 {blink_f1:.3}", clip.name);
        assert!(mouth_auc >= 0.95, "{}: mouth AUC {mouth_auc:.3}", clip.name);
        assert!(
            worst_ratio < 1e-4 && worst_angle < 1e-2,
            "{}: legacy differs from cv2",
            clip.name
        );
    }
}
