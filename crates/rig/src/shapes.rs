//! The ARKit blendshapes, from the face parameters and the few per-side values the wire format's
//! groups do not carry. The one table for every producer of face frames: [`crate::Rig`] and
//! generated faces (the tracker's idle animation).

use std::collections::BTreeMap;

use kamen_protocol::{Eyes, Mouth};

/// What the blendshapes are computed from. Per-side pairs are `[left, right]` (the subject's).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ShapeInputs {
    /// Lids and gaze, as on the wire.
    pub eyes: Eyes,
    /// `open` and the smiles are used (`wide` and the visemes are summaries of `width`).
    pub mouth: Mouth,
    /// Signed mouth width: −1 narrow (pucker, funnel) .. 0 relaxed .. 1 wide (stretch).
    pub width: f32,
    /// How far each mouth corner is pulled down, 0..1 (clamped).
    pub frown: [f32; 2],
    /// How far each eye is open beyond its neutral opening, 0..1.
    pub eye_wide: [f32; 2],
    /// Brow raise of each side's inner and outer half, `[[inner, outer]; 2]`, −1 (down) .. 1 (up).
    pub brows: [[f32; 2]; 2],
}

/// The mean raise of a side's brow, as the wire's `brows.up_*`.
pub fn brow_up([inner, outer]: [f32; 2]) -> f32 {
    0.5 * (inner + outer)
}

/// The ARKit blendshapes kamen produces (listed in the crate docs), each one value 0..1.
pub fn arkit_shapes(inputs: &ShapeInputs) -> BTreeMap<String, f32> {
    let ShapeInputs {
        eyes,
        mouth,
        width,
        frown,
        eye_wide,
        brows,
    } = *inputs;
    let unit = |v: f32| v.clamp(0.0, 1.0);
    let [glx, gly] = eyes.gaze_l;
    let [grx, gry] = eyes.gaze_r;
    let [[li, lo], [ri, ro]] = brows;
    let narrow = (-width).max(0.0);
    let rounded = (mouth.open * 3.0).min(1.0);
    [
        ("eyeBlinkLeft", eyes.blink_l),
        ("eyeBlinkRight", eyes.blink_r),
        ("eyeWideLeft", eye_wide[0] * (1.0 - eyes.blink_l)),
        ("eyeWideRight", eye_wide[1] * (1.0 - eyes.blink_r)),
        // In = towards the nose: the left eye looks to −x, the right eye to +x.
        ("eyeLookInLeft", unit(-glx)),
        ("eyeLookOutLeft", unit(glx)),
        ("eyeLookInRight", unit(grx)),
        ("eyeLookOutRight", unit(-grx)),
        ("eyeLookUpLeft", unit(gly)),
        ("eyeLookDownLeft", unit(-gly)),
        ("eyeLookUpRight", unit(gry)),
        ("eyeLookDownRight", unit(-gry)),
        ("jawOpen", mouth.open),
        ("mouthSmileLeft", mouth.smile_l),
        ("mouthSmileRight", mouth.smile_r),
        ("mouthFrownLeft", unit(frown[0])),
        ("mouthFrownRight", unit(frown[1])),
        ("mouthFunnel", narrow * rounded),
        ("mouthPucker", narrow * (1.0 - rounded)),
        ("mouthStretchLeft", unit(width) * (1.0 - mouth.smile_l)),
        ("mouthStretchRight", unit(width) * (1.0 - mouth.smile_r)),
        ("browInnerUp", unit(0.5 * (li + ri))),
        ("browDownLeft", unit(-brow_up(brows[0]))),
        ("browDownRight", unit(-brow_up(brows[1]))),
        ("browOuterUpLeft", unit(lo)),
        ("browOuterUpRight", unit(ro)),
    ]
    .into_iter()
    .map(|(name, value)| (name.to_string(), value))
    .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sides_and_directions() {
        let shapes = arkit_shapes(&ShapeInputs {
            eyes: Eyes {
                blink_l: 0.25,
                blink_r: 0.0,
                gaze_l: [0.5, -0.4],
                gaze_r: [0.5, -0.4],
            },
            mouth: Mouth {
                open: 0.1,
                smile_l: 0.6,
                ..Mouth::default()
            },
            width: -0.5,
            frown: [0.0, 1.5],
            eye_wide: [0.4, 0.2],
            brows: [[0.6, 0.2], [-0.4, -0.2]],
        });
        assert_eq!(shapes.len(), 26);
        let s = |name: &str| shapes[name];
        // Looking to the subject's left: out for the left eye, in for the right one.
        assert_eq!((s("eyeLookOutLeft"), s("eyeLookInLeft")), (0.5, 0.0));
        assert_eq!((s("eyeLookInRight"), s("eyeLookOutRight")), (0.5, 0.0));
        assert!((s("eyeLookDownLeft") - 0.4).abs() < 1e-6 && s("eyeLookUpRight") == 0.0);
        assert!((s("eyeWideLeft") - 0.3).abs() < 1e-6 && s("eyeWideRight") == 0.2);
        assert_eq!(s("mouthFrownRight"), 1.0);
        // Narrow and nearly closed: mostly pucker, a little funnel; no stretch.
        assert!((s("mouthFunnel") - 0.15).abs() < 1e-6 && (s("mouthPucker") - 0.35).abs() < 1e-6);
        assert_eq!(s("mouthStretchLeft"), 0.0);
        assert!((s("browInnerUp") - 0.1).abs() < 1e-6);
        assert!((s("browDownRight") - 0.3).abs() < 1e-6 && s("browDownLeft") == 0.0);
        assert!((s("browOuterUpLeft") - 0.2).abs() < 1e-6 && s("browOuterUpRight") == 0.0);
        assert!(shapes.values().all(|v| (0.0..=1.0).contains(v)));
    }
}
