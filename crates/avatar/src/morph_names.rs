//! Morph target and VRM expression names kamen drives without a config: ARKit's 52 (any case,
//! with a group or tool prefix, `_L`/`_R` sides), VALID's (Rocketbox-style) head shapes, VRM
//! presets and common viseme/blink/smile names.

use crate::face::Param;
use crate::mapping::Input;
use kamen_protocol::ARKIT_BLENDSHAPES;

/// Morph target name without its group prefix and VALID's `_h` suffix, lower case, letters
/// and digits only: `h_expressions.MouthOpen_h` → `mouthopen`.
pub fn normalize_morph_name(name: &str) -> String {
    let tail = name.rsplit(['.', ':', '|']).next().unwrap_or(name);
    let tail = tail.strip_suffix("_h").unwrap_or(tail);
    tail.chars()
        .filter(char::is_ascii_alphanumeric)
        .collect::<String>()
        .to_ascii_lowercase()
}

/// What kamen's own parameters give for an ARKit shape when a frame has no `shapes` entry.
pub(crate) fn arkit_fallback(name: &str) -> Vec<(Param, f32)> {
    use Param::*;
    match name {
        "jawOpen" => vec![(MouthOpen, 1.0)],
        "eyeBlinkLeft" => vec![(BlinkL, 1.0)],
        "eyeBlinkRight" => vec![(BlinkR, 1.0)],
        "mouthSmileLeft" => vec![(SmileL, 1.0)],
        "mouthSmileRight" => vec![(SmileR, 1.0)],
        "browInnerUp" => vec![(BrowUpL, 0.5), (BrowUpR, 0.5)],
        "browOuterUpLeft" => vec![(BrowUpL, 1.0)],
        "browOuterUpRight" => vec![(BrowUpR, 1.0)],
        "browDownLeft" => vec![(BrowUpL, -1.0)],
        "browDownRight" => vec![(BrowUpR, -1.0)],
        "mouthFunnel" => vec![(VisemeO, 1.0)],
        "mouthPucker" => vec![(VisemeU, 1.0)],
        "mouthStretchLeft" | "mouthStretchRight" => vec![(MouthWide, 1.0)],
        // Gaze x > 0 is towards the subject's left: outwards for the left eye, in for the right.
        "eyeLookOutLeft" => vec![(GazeLX, 1.0)],
        "eyeLookInLeft" => vec![(GazeLX, -1.0)],
        "eyeLookInRight" => vec![(GazeRX, 1.0)],
        "eyeLookOutRight" => vec![(GazeRX, -1.0)],
        "eyeLookUpLeft" => vec![(GazeLY, 1.0)],
        "eyeLookDownLeft" => vec![(GazeLY, -1.0)],
        "eyeLookUpRight" => vec![(GazeRY, 1.0)],
        "eyeLookDownRight" => vec![(GazeRY, -1.0)],
        _ => Vec::new(),
    }
}

/// Whether a normalized morph name is a way of saying "mouth open".
pub(crate) fn is_mouth_open(normalized: &str) -> bool {
    matches!(normalized, "jawopen" | "mouthopen" | "openmouth")
}

/// The ARKit shape a normalized morph name is: the name itself in any case, after a tool's
/// prefix (`ARKit_`, `BS_`, `blendShape_`, Character Creator's numbered `A25_Jaw_Open`), with
/// `_L`/`_R` for Left/Right.
pub fn arkit_name(normalized: &str) -> Option<&'static str> {
    let exact = |key: &str| {
        ARKIT_BLENDSHAPES
            .iter()
            .find(|a| a.eq_ignore_ascii_case(key))
            .copied()
    };
    let sided = |key: &str| {
        exact(key)
            .or_else(|| exact(&format!("{}left", key.strip_suffix('l')?)))
            .or_else(|| exact(&format!("{}right", key.strip_suffix('r')?)))
    };
    let numbered = normalized
        .strip_prefix(['a', 't'])
        .filter(|rest| rest.len() > 2 && rest.as_bytes()[..2].iter().all(u8::is_ascii_digit))
        .map(|rest| &rest[2..]);
    sided(normalized).or_else(|| {
        ["arkit", "bs", "blendshape"]
            .iter()
            .filter_map(|prefix| normalized.strip_prefix(prefix))
            .chain(numbered)
            .find_map(sided)
    })
}

/// VALID's head shapes that are an ARKit shape (checked on the meshes: the `L` shapes move the
/// head's +x side, its own left; `LbrowUp` lifts the inner brow and `LLbrowUp` the outer one).
fn valid_arkit_name(normalized: &str) -> Option<&'static str> {
    Some(match normalized {
        "lbrowup" | "rbrowup" => "browInnerUp",
        "llbrowup" => "browOuterUpLeft",
        "rrbrowup" => "browOuterUpRight",
        "lbrowdown" | "llbrowdown" => "browDownLeft",
        "rbrowdown" | "rrbrowdown" => "browDownRight",
        "leyeopen" => "eyeWideLeft",
        "reyeopen" => "eyeWideRight",
        "lsquint" => "eyeSquintLeft",
        "rsquint" => "eyeSquintRight",
        "ljaw" => "jawLeft",
        "rjaw" => "jawRight",
        "jawfront" => "jawForward",
        "kiss" => "mouthPucker",
        "lblow" | "rblow" => "cheekPuff",
        "lmouthsad" => "mouthFrownLeft",
        "rmouthsad" => "mouthFrownRight",
        "ldisgust" => "noseSneerLeft",
        "rdisgust" => "noseSneerRight",
        "llipup" => "mouthUpperUpLeft",
        "rlipup" => "mouthUpperUpRight",
        "llipdown" => "mouthLowerDownLeft",
        "rlipdown" => "mouthLowerDownRight",
        "llipside" => "mouthLeft",
        "rlipside" => "mouthRight",
        "llipcorner" => "mouthDimpleLeft",
        "rlipcorner" => "mouthDimpleRight",
        "mpbup" => "mouthRollUpper",
        "mpbdown" => "mouthRollLower",
        "chin" => "mouthShrugLower",
        "outmiddletg" => "tongueOut",
        _ => return None,
    })
}

/// The default input for a morph target name, if kamen knows it.
pub(crate) fn default_morph_input(name: &str, aa_from_open: bool) -> Option<Input> {
    use Param::*;
    let n = normalize_morph_name(name);
    if let Some(a) = arkit_name(&n).or_else(|| valid_arkit_name(&n)) {
        return Some(Input::shape_or(a, &arkit_fallback(a)));
    }
    let input = match n.as_str() {
        "mouthopen" | "openmouth" => Input::shape_or("jawOpen", &[(MouthOpen, 1.0)]),
        "surprised" => Input::param(MouthOpen),
        "leyeclose" | "eyeclosel" | "eyecloseleft" | "lefteyeclose" | "blinkleft" | "blinkl"
        | "fcleyeclosel" | "fcleyecloseleft" => Input::shape_or("eyeBlinkLeft", &[(BlinkL, 1.0)]),
        "reyeclose" | "eyecloser" | "eyecloseright" | "righteyeclose" | "blinkright" | "blinkr"
        | "fcleyecloser" | "fcleyecloseright" => Input::shape_or("eyeBlinkRight", &[(BlinkR, 1.0)]),
        "blink" | "eyeclose" | "eyesclosed" | "fcleyeclose" => Input {
            shape: None,
            terms: vec![(BlinkL, 0.5), (BlinkR, 0.5)],
        },
        "lsmileopen" | "smileleft" | "smilel" | "lsmile" => {
            Input::shape_or("mouthSmileLeft", &[(SmileL, 1.0)])
        }
        "rsmileopen" | "smileright" | "smiler" | "rsmile" => {
            Input::shape_or("mouthSmileRight", &[(SmileR, 1.0)])
        }
        "smile" | "happy" | "joy" | "fclalljoy" => Input {
            shape: None,
            terms: vec![(SmileL, 0.5), (SmileR, 0.5)],
        },
        "browupl" | "browupleft" => Input::shape_or("browOuterUpLeft", &[(BrowUpL, 1.0)]),
        "browupr" | "browupright" => Input::shape_or("browOuterUpRight", &[(BrowUpR, 1.0)]),
        "aa" | "a" | "aeaa" | "fclmtha" | "visemeaa" => {
            Input::param(if aa_from_open { MouthOpen } else { VisemeA })
        }
        "ih" | "i" | "tdi" | "fclmthi" | "visemeih" => Input::param(VisemeI),
        "ou" | "u" | "uwu" | "fclmthu" | "visemeou" => Input::param(VisemeU),
        "ee" | "e" | "axe" | "fclmthe" | "visemeee" => Input::param(VisemeE),
        "oh" | "o" | "aoa" | "fclmtho" | "visemeoh" => Input::param(VisemeO),
        // VRM's gaze expressions (lookAt type "expression"): the avatar's own left is the
        // subject's left, as for the head; the weight's clamp to 0..1 keeps each one-sided.
        "lookleft" => both_eyes(GazeLX, GazeRX, 1.0),
        "lookright" => both_eyes(GazeLX, GazeRX, -1.0),
        "lookup" => both_eyes(GazeLY, GazeRY, 1.0),
        "lookdown" => both_eyes(GazeLY, GazeRY, -1.0),
        _ => return None,
    };
    Some(input)
}

/// The default input of a VRM expression: as a morph of that name, except `surprised`, a
/// whole-face expression (often blocking the mouth) that follows wide-open eyes rather than
/// the mouth.
pub(crate) fn vrm_expression_input(name: &str, aa_from_open: bool) -> Option<Input> {
    if name == "surprised" {
        return Some(Input {
            shape: None,
            terms: vec![
                (Param::Shape("eyeWideLeft".into()), 0.5),
                (Param::Shape("eyeWideRight".into()), 0.5),
            ],
        });
    }
    default_morph_input(name, aa_from_open)
}

/// The mean of a gaze component over both eyes, times `sign`.
fn both_eyes(left: Param, right: Param, sign: f32) -> Input {
    Input {
        shape: None,
        terms: vec![(left, 0.5 * sign), (right, 0.5 * sign)],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arkit_names_are_found_whatever_their_case_prefix_or_side_suffix() {
        for (name, arkit) in [
            ("eyeBlinkLeft", Some("eyeBlinkLeft")),
            ("EyeBlinkLeft", Some("eyeBlinkLeft")),
            ("blendShape1.eyeBlinkLeft", Some("eyeBlinkLeft")),
            ("ARKit_JawOpen", Some("jawOpen")),
            ("BS_mouthSmile_L", Some("mouthSmileLeft")),
            ("browDown_R", Some("browDownRight")),
            ("A25_Jaw_Open", Some("jawOpen")),
            ("T10_Tongue_Out", Some("tongueOut")),
            ("Face.cheek_puff", Some("cheekPuff")),
            // Not ARKit's: a viseme, VALID's own open mouth, a blink of both eyes.
            ("aa", None),
            ("h_expressions.MouthOpen_h", None),
            ("Blink", None),
        ] {
            assert_eq!(arkit_name(&normalize_morph_name(name)), arkit, "{name}");
        }
    }

    #[test]
    fn valid_shapes_stand_for_the_arkit_shapes_they_move_like() {
        for (name, arkit) in [
            ("h_expressions.LLbrowUp_h", "browOuterUpLeft"),
            ("h_expressions.RbrowUp_h", "browInnerUp"),
            ("h_expressions.Rjaw_h", "jawRight"),
            ("h_expressions.Kiss_h", "mouthPucker"),
            ("h_expressions.LmouthSad_h", "mouthFrownLeft"),
            ("h_teeth.OutMiddle_tg_h", "tongueOut"),
        ] {
            let input = default_morph_input(name, false).expect(name);
            assert_eq!(input.shape.as_deref(), Some(arkit), "{name}");
        }
    }
}
