//! VRM 1.0 expressions and lookAt against the reference: hand-built files with overrides
//! (block and blend of blink, lookAt and mouth), binary and custom expressions, material colour
//! and texture transform binds, lookAt of type expression and bone; each case's weights set in
//! kamen-avatar and in three-vrm (tests/vrm/expressions.mjs, in Node), every morph weight,
//! material colour, texture transform and eye rotation compared.

#[path = "common/vrm_files.rs"]
mod vrm_files;

#[path = "common/reference.rs"]
mod reference;

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use glam::Quat;
use kamen_avatar::expression::evaluate;
use kamen_avatar::look_at::LookAtKind;
use kamen_avatar::skeleton::Pose;
use kamen_avatar::vrm::ColorProperty;
use kamen_avatar::{Avatar, Face, Rig};
use reference::{ScratchFile, run_reference};
use serde_json::{Value, json};
use vrm_files::{VrmParts, bind0, morph, vrm0, vrm1};

/// A file of this test's in the temporary directory (removed when dropped).
fn scratch(name: &str) -> ScratchFile {
    ScratchFile::new("expressions", name)
}

fn expressions() -> Value {
    json!({
        "preset": {
            "happy": {"morphTargetBinds": [morph(0, 1.0)],
                "overrideBlink": "block", "overrideMouth": "blend", "overrideLookAt": "blend",
                "materialColorBinds": [
                    {"material": 0, "type": "color", "targetValue": [1.0, 0.2, 0.1, 0.5]},
                    {"material": 0, "type": "shadeColor", "targetValue": [0.1, 0.2, 0.9, 1.0]},
                    {"material": 0, "type": "emissionColor", "targetValue": [0.5, 0.5, 0.0, 1.0]}],
                "textureTransformBinds": [{"material": 1, "offset": [0.5, 0.25], "scale": [2.0, 1.0]}]},
            "sad": {"morphTargetBinds": [morph(1, 0.5)],
                "materialColorBinds": [
                    {"material": 0, "type": "rimColor", "targetValue": [0.0, 1.0, 0.0, 1.0]},
                    {"material": 0, "type": "outlineColor", "targetValue": [1.0, 1.0, 1.0, 1.0]},
                    {"material": 0, "type": "matcapColor", "targetValue": [0.0, 0.0, 1.0, 1.0]}],
                "textureTransformBinds": [{"material": 0, "offset": [0.0, 0.5], "scale": [1.0, 2.0]}]},
            "blink": {"morphTargetBinds": [morph(2, 1.0)]},
            "blinkLeft": {"morphTargetBinds": [morph(3, 1.0)], "isBinary": true},
            "aa": {"morphTargetBinds": [morph(4, 1.0)]},
            "oh": {"morphTargetBinds": [morph(5, 0.8)]},
            "surprised": {"morphTargetBinds": [morph(6, 1.0)], "isBinary": true,
                "overrideMouth": "block", "overrideBlink": "blend"},
            "lookLeft": {"morphTargetBinds": [morph(7, 1.0)]},
            "lookRight": {"morphTargetBinds": [morph(8, 1.0)]},
            "lookUp": {"morphTargetBinds": [morph(9, 1.0)]},
            "lookDown": {"morphTargetBinds": [morph(10, 1.0)]}
        },
        "custom": {
            "wink": {"morphTargetBinds": [morph(3, 1.0), morph(2, 0.25)], "isBinary": true,
                "overrideLookAt": "block"}
        }
    })
}

fn look_at(kind: &str, down: (f32, f32), up: (f32, f32)) -> Value {
    json!({
        "type": kind,
        "offsetFromHeadBone": [0, 0.06, 0.02],
        "rangeMapHorizontalInner": {"inputMaxValue": 60, "outputScale": if kind == "bone" { 8.0 } else { 0.6 }},
        "rangeMapHorizontalOuter": {"inputMaxValue": 40, "outputScale": if kind == "bone" { 12.0 } else { 0.8 }},
        "rangeMapVerticalDown": {"inputMaxValue": down.0, "outputScale": down.1},
        "rangeMapVerticalUp": {"inputMaxValue": up.0, "outputScale": up.1}
    })
}

/// One case: weights by expression name, then the lookAt's yaw and pitch (degrees).
type Case = (Vec<(&'static str, f32)>, f32, f32);

fn cases() -> Vec<Case> {
    vec![
        // happy blocks blink and blends the mouth and lookAt away.
        (vec![("happy", 1.0), ("blink", 1.0), ("aa", 1.0)], 0.0, 0.0),
        (
            vec![("happy", 0.4), ("blink", 1.0), ("aa", 1.0), ("oh", 0.5)],
            0.0,
            0.0,
        ),
        // binary: 0.6 is on, blocking the mouth and blending blink out; 0.4 is off.
        (
            vec![("surprised", 0.6), ("aa", 1.0), ("blink", 0.7)],
            0.0,
            0.0,
        ),
        (
            vec![("surprised", 0.4), ("aa", 1.0), ("blink", 0.7)],
            0.0,
            0.0,
        ),
        // a binary blink partly overridden is off altogether.
        (
            vec![("blinkLeft", 0.7), ("surprised", 0.0), ("happy", 0.2)],
            0.0,
            0.0,
        ),
        (vec![("blinkLeft", 0.7)], 0.0, 0.0),
        // colours and texture transforms of two expressions add up.
        (vec![("sad", 0.5), ("happy", 0.5)], 0.0, 0.0),
        (vec![("sad", 1.0)], 0.0, 0.0),
        // a custom binary expression that blocks lookAt.
        (vec![("wink", 0.8)], 25.0, 10.0),
        // lookAt: yaw left and up, partly blended away by happy; right and down; beyond the maps.
        (vec![("happy", 0.3)], 20.0, -10.0),
        (vec![], -35.0, 25.0),
        (vec![], 70.0, -60.0),
    ]
}

fn three_vrm(model: &Path, cases: &Value) -> Value {
    run_reference("expressions.mjs", model, cases, "expressions")
}

fn close(a: f32, b: f64, what: &str) {
    assert!(
        (a as f64 - b).abs() < 1e-5,
        "{what}: kamen {a}, three-vrm {b}"
    );
}

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

/// Runs every case in kamen and three-vrm and compares all they apply. Returns the number of
/// values compared.
pub fn compare_with_three_vrm(model: &Path, cases: &[Case]) -> usize {
    let avatar = Avatar::load(&std::fs::read(model).unwrap(), &HashMap::new())
        .unwrap_or_else(|e| panic!("{}: {e}", model.display()));
    let look = avatar.look_at.clone().expect("a lookAt");
    let js_cases: Vec<Value> = cases
        .iter()
        .map(|(w, yaw, pitch)| {
            let weights: serde_json::Map<String, Value> =
                w.iter().map(|(n, v)| (n.to_string(), json!(v))).collect();
            json!({"weights": weights, "yaw": yaw, "pitch": pitch})
        })
        .collect();
    let reference = three_vrm(model, &Value::from(js_cases));
    let mut compared = 0;
    compared += compare_mtoon(&avatar, &reference["mtoon"]);
    let reference = &reference["cases"];
    for (case, ((weights, yaw, pitch), want)) in
        cases.iter().zip(reference.as_array().unwrap()).enumerate()
    {
        let mut w = vec![0.0; avatar.expressions.len()];
        for (name, value) in weights {
            let i = avatar
                .expressions
                .iter()
                .position(|e| e.name == *name)
                .unwrap_or_else(|| panic!("no expression {name}"));
            w[i] = *value;
        }
        let mut pose = Pose::rest(&avatar);
        if look.kind == LookAtKind::Expression {
            for (name, value) in look.expression_weights(*yaw, *pitch) {
                if let Some(i) = avatar.expressions.iter().position(|e| e.name == name) {
                    w[i] = value;
                }
            }
        }
        let result = evaluate(&avatar, &w, &mut pose.weights);
        for m in want["morphs"].as_array().unwrap() {
            let mesh = m["mesh"].as_u64().unwrap() as usize;
            for (t, expected) in floats(&m["influences"]).iter().enumerate() {
                close(
                    pose.weights[mesh][t],
                    *expected,
                    &format!("case {case}: mesh {mesh} target {t}"),
                );
                compared += 1;
            }
        }
        for m in want["materials"].as_array().unwrap() {
            let i = m["index"].as_u64().unwrap() as usize;
            let material = &avatar.materials[i];
            let shift = result.materials[i].clone().unwrap_or_default();
            let mtoon = material.mtoon.as_deref();
            let rgb = |c: [f32; 3]| [c[0], c[1], c[2], 1.0];
            let mut check = |property: ColorProperty, key: &str, initial: Option<[f32; 4]>| {
                let (Some(initial), Some(expected)) = (initial, m[key].as_array()) else {
                    return;
                };
                let got = shift.color(property, initial);
                for (k, e) in expected.iter().enumerate() {
                    close(
                        got[k],
                        e.as_f64().unwrap(),
                        &format!("case {case}: material {i} {key}[{k}]"),
                    );
                    compared += 1;
                }
            };
            check(ColorProperty::Color, "color", Some(material.base_color));
            check(
                ColorProperty::EmissionColor,
                "emissive",
                mtoon.map(|t| rgb(t.emissive)),
            );
            check(
                ColorProperty::ShadeColor,
                "shade",
                mtoon.map(|t| rgb(t.shade_color)),
            );
            check(
                ColorProperty::MatcapColor,
                "matcap",
                mtoon.map(|t| rgb(t.matcap_color)),
            );
            check(
                ColorProperty::RimColor,
                "rim",
                mtoon.map(|t| rgb(t.rim_color)),
            );
            check(
                ColorProperty::OutlineColor,
                "outline",
                mtoon.map(|t| rgb(t.outline_color)),
            );
            if let Some(map) = m["map"].as_object() {
                let t = material.base_color_transform;
                let (offset, scale) =
                    shift.texture([t.z_axis.x, t.z_axis.y], [t.x_axis.x, t.y_axis.y]);
                for (k, e) in floats(&map["offset"]).iter().enumerate() {
                    close(
                        offset[k],
                        *e,
                        &format!("case {case}: material {i} texture offset"),
                    );
                }
                for (k, e) in floats(&map["repeat"]).iter().enumerate() {
                    close(
                        scale[k],
                        *e,
                        &format!("case {case}: material {i} texture scale"),
                    );
                }
                compared += 4;
            }
        }
        if look.kind == LookAtKind::Bone {
            let eyes = look.eye_rotations(&avatar, *yaw, *pitch);
            for ((node, q), key) in eyes.into_iter().flatten().zip(["left", "right"]) {
                let e = floats(&want["eyes"][key]);
                let expected = Quat::from_xyzw(e[0] as f32, e[1] as f32, e[2] as f32, e[3] as f32);
                let angle = q.angle_between(expected);
                assert!(
                    angle < 1e-4,
                    "case {case}: {} at {q}, three-vrm {expected} ({angle} rad apart)",
                    avatar.nodes[node].name
                );
                compared += 1;
            }
        }
    }
    compared
}

/// Every MToon parameter kamen read against what three-vrm set its material up with.
fn compare_mtoon(avatar: &Avatar, reference: &Value) -> usize {
    use kamen_avatar::model::AlphaMode;
    use kamen_avatar::mtoon::OutlineWidthMode;
    let mut compared = 0;
    let references = reference.as_array().unwrap();
    let mtoon_count = avatar
        .materials
        .iter()
        .filter(|m| m.mtoon.is_some())
        .count();
    assert_eq!(
        references.len(),
        mtoon_count,
        "the same materials are MToon"
    );
    for r in references {
        let i = r["index"].as_u64().unwrap() as usize;
        let material = &avatar.materials[i];
        let t = material
            .mtoon
            .as_deref()
            .unwrap_or_else(|| panic!("material {i} is MToon"));
        let mut number = |key: &str, got: f32| {
            close(
                got,
                r[key].as_f64().unwrap_or_else(|| panic!("{key}: {r}")),
                &format!("material {i} {key}"),
            );
            compared += 1;
        };
        number("shadingShiftFactor", t.shading_shift);
        number("shadingShiftTextureScale", t.shading_shift_texture_scale);
        number("shadingToonyFactor", t.shading_toony);
        number("giEqualizationFactor", t.gi_equalization);
        number("rimLightingMixFactor", t.rim_lighting_mix);
        number("parametricRimFresnelPowerFactor", t.rim_fresnel_power);
        number("parametricRimLiftFactor", t.rim_lift);
        number("outlineWidthFactor", t.outline_width);
        number("outlineLightingMixFactor", t.outline_lighting_mix);
        number("uvAnimationScrollXSpeedFactor", t.uv_scroll_x);
        number("uvAnimationScrollYSpeedFactor", t.uv_scroll_y);
        number("uvAnimationRotationSpeedFactor", t.uv_rotation);
        if t.normal_texture.is_some() {
            number("normalScale", t.normal_scale);
        }
        let mode = match t.outline_width_mode {
            OutlineWidthMode::None => "none",
            OutlineWidthMode::World => "worldCoordinates",
            OutlineWidthMode::Screen => "screenCoordinates",
        };
        assert_eq!(r["outlineWidthMode"], mode, "material {i} outline mode");
        assert_eq!(r["outline"], t.has_outline(), "material {i} outline drawn");
        assert_eq!(
            r["renderOrder"],
            t.render_order(),
            "material {i} render order"
        );
        assert_eq!(
            r["transparent"],
            material.alpha_mode == AlphaMode::Blend,
            "material {i} blend"
        );
        let writes_depth = material.alpha_mode != AlphaMode::Blend || t.transparent_with_z_write;
        assert_eq!(r["depthWrite"], writes_depth, "material {i} depth write");
        let cutoff = r["alphaTest"].as_f64().unwrap();
        if material.alpha_mode == AlphaMode::Mask {
            close(
                material.alpha_cutoff,
                cutoff,
                &format!("material {i} cutoff"),
            );
        } else {
            assert_eq!(cutoff, 0.0, "material {i} has no cutoff");
        }
        // three.js sides: 0 front, 2 double.
        assert_eq!(
            r["side"],
            if material.double_sided { 2 } else { 0 },
            "material {i} side"
        );
        let textures = &r["textures"];
        for (key, has) in [
            ("map", material.base_color_image.is_some()),
            ("shadeMultiplyTexture", t.shade_texture.is_some()),
            ("shadingShiftTexture", t.shading_shift_texture.is_some()),
            ("matcapTexture", t.matcap_texture.is_some()),
            ("rimMultiplyTexture", t.rim_texture.is_some()),
            ("normalMap", t.normal_texture.is_some()),
            ("emissiveMap", t.emissive_texture.is_some()),
            (
                "outlineWidthMultiplyTexture",
                t.outline_width_texture.is_some(),
            ),
            (
                "uvAnimationMaskTexture",
                t.uv_animation_mask_texture.is_some(),
            ),
        ] {
            assert_eq!(textures[key], has, "material {i} {key}");
        }
        compared += 14;
    }
    compared
}

fn write(name: &str, doc: &Value) -> ScratchFile {
    let path = scratch(name);
    std::fs::write(&path, doc.to_string()).unwrap();
    path
}

#[test]
fn overrides_binary_colour_and_texture_binds_and_look_expressions_match_three_vrm() {
    let doc = vrm1(&VrmParts {
        expressions: expressions(),
        look_at: look_at("expression", (30.0, 0.9), (25.0, 0.7)),
        node_extensions: Vec::new(),
        extra_nodes: Vec::new(),
    });
    let path = write("expressions.gltf", &doc);
    let compared = compare_with_three_vrm(&path, &cases());
    println!("{compared} values equal to three-vrm's");
    assert!(compared > 500);
}

#[test]
fn bone_look_at_turns_the_eyes_as_three_vrm() {
    // Equal up and down maps: three-vrm swaps them for bones (the specification's table is
    // what kamen follows; see the next test).
    let doc = vrm1(&VrmParts {
        expressions: expressions(),
        look_at: look_at("bone", (35.0, 9.0), (35.0, 9.0)),
        node_extensions: Vec::new(),
        extra_nodes: Vec::new(),
    });
    let path = write("look_bone.gltf", &doc);
    compare_with_three_vrm(&path, &cases());
}

#[test]
fn bone_look_at_follows_the_specification_tables() {
    let doc = vrm1(&VrmParts {
        expressions: expressions(),
        look_at: look_at("bone", (30.0, 6.0), (20.0, 10.0)),
        node_extensions: Vec::new(),
        extra_nodes: Vec::new(),
    });
    let path = write("look_spec.gltf", &doc);
    let avatar = Avatar::load(&std::fs::read(&path).unwrap(), &HashMap::new()).unwrap();
    let look = avatar.look_at.clone().unwrap();
    // The eyes' turn relative to rest, in the head's frame (the head is turned 20° about Y).
    let head = glam::Quat::from_rotation_y(20f32.to_radians());
    let turn = |yaw: f32, pitch: f32| -> [(f32, f32); 2] {
        let eyes = look.eye_rotations(&avatar, yaw, pitch);
        eyes.map(|e| {
            let (node, q) = e.unwrap();
            let rest = avatar.nodes[node].rotation;
            // The normalized rotation: parent world · local · rest⁻¹ · parent world⁻¹.
            let normalized = head * q * rest.inverse() * head.inverse();
            let (y, x, _) = normalized.to_euler(glam::EulerRot::YXZ);
            (y.to_degrees(), x.to_degrees())
        })
    };
    let near = |a: f32, b: f32| (a - b).abs() < 1e-3;
    // Pitch 15° down: the down map (30° → 6°): 3° for both eyes, positive x (down).
    let [l, r] = turn(0.0, 15.0);
    assert!(near(l.1, 3.0) && near(r.1, 3.0), "down: {l:?} {r:?}");
    // Pitch 10° up: the up map (20° → 10°): 5° up (negative x).
    let [l, r] = turn(0.0, -10.0);
    assert!(near(l.1, -5.0) && near(r.1, -5.0), "up: {l:?} {r:?}");
    // Yaw 20° to the left: the left eye outwards (40° → 12°: 6°), the right inwards (60° → 8°).
    let [l, r] = turn(20.0, 0.0);
    assert!(near(l.0, 6.0) && near(r.0, 8.0 / 3.0), "left: {l:?} {r:?}");
    // Yaw 30° to the right: the right eye outwards (9°), the left inwards (4°).
    let [l, r] = turn(-30.0, 0.0);
    assert!(near(l.0, -4.0) && near(r.0, -9.0), "right: {l:?} {r:?}");
    // Beyond the input range the output stops at the scale.
    let [l, _] = turn(0.0, 80.0);
    assert!(near(l.1, 6.0), "{l:?}");
}

#[test]
fn the_mapping_drives_expressions_with_overrides_and_the_look_at_from_the_gaze() {
    let doc = vrm1(&VrmParts {
        expressions: expressions(),
        look_at: look_at("expression", (30.0, 0.9), (25.0, 0.7)),
        node_extensions: Vec::new(),
        extra_nodes: Vec::new(),
    });
    let path = write("mapping.gltf", &doc);
    let avatar = Avatar::load(&std::fs::read(&path).unwrap(), &HashMap::new()).unwrap();
    let rig = Rig::new(&avatar, None).unwrap();
    let index = |name: &str| {
        avatar
            .expressions
            .iter()
            .position(|e| e.name == name)
            .unwrap()
    };
    let mut face = Face::default();
    face.mouth.open = 0.8;
    face.eyes.blink_l = 1.0;
    face.eyes.blink_r = 1.0;
    face.eyes.gaze_l = [0.5, 0.5];
    face.eyes.gaze_r = [0.5, 0.5];
    let mut pose = Pose::rest(&avatar);
    rig.apply(&avatar, &face, &mut pose);
    let applied = |pose: &Pose, name: &str| pose.expressions.applied[index(name)];
    assert!(
        (applied(&pose, "aa") - 0.8).abs() < 1e-6,
        "{:?}",
        rig.summary
    );
    assert!(applied(&pose, "blink") > 0.99);
    // Gaze x 0.5, y 0.5: yaw 15° left, pitch 10° up through the range maps.
    let [yaw, pitch] = pose.expressions.gaze.unwrap();
    assert!((yaw - 15.0).abs() < 1e-4 && (pitch + 10.0).abs() < 1e-4);
    assert!((applied(&pose, "lookLeft") - 0.8 * 15.0 / 40.0).abs() < 1e-5);
    assert!((applied(&pose, "lookUp") - 0.7 * 10.0 / 25.0).abs() < 1e-5);
    // A smile (happy) blocks the blink and blends the mouth and lookAt away.
    face.mouth.smile_l = 0.5;
    face.mouth.smile_r = 0.5;
    rig.apply(&avatar, &face, &mut pose);
    assert!((applied(&pose, "happy") - 0.5).abs() < 1e-6);
    assert_eq!(applied(&pose, "blink"), 0.0);
    assert!((applied(&pose, "aa") - 0.4).abs() < 1e-6);
    assert!((applied(&pose, "lookLeft") - 0.5 * 0.8 * 15.0 / 40.0).abs() < 1e-5);
    // Their morph binds land in the pose: target 4 (aa), target 2 (blink) zero.
    let face_mesh = 0;
    assert!((pose.weights[face_mesh][4] - 0.4).abs() < 1e-6);
    assert_eq!(pose.weights[face_mesh][2], 0.0);
    // …and happy's colour bind moves the skin towards its target.
    let shift = pose.expressions.materials[0].as_ref().unwrap();
    let lit = shift.color(ColorProperty::Color, avatar.materials[0].base_color);
    assert!((lit[0] - (0.8 * 0.5 + 1.0 * 0.5)).abs() < 1e-6, "{lit:?}");
}

#[test]
fn vrm0_blend_shape_groups_material_values_mtoon_and_look_at_match_three_vrm() {
    let value = |property: &str, target: [f32; 4]| json!({"materialName": "Skin", "propertyName": property, "targetValue": target});
    let groups = json!([
        {"name": "Joy", "presetName": "joy", "binds": [bind0(0, 100.0)],
         "materialValues": [value("_Color", [1.0, 0.0, 0.0, 1.0]), value("_MainTex_ST", [2.0, 1.0, 0.5, 0.25])]},
        {"name": "Sorrow", "presetName": "sorrow", "binds": [bind0(1, 60.0)],
         "materialValues": [value("_ShadeColor", [0.0, 0.0, 1.0, 1.0]), value("_RimColor", [0.0, 1.0, 0.0, 1.0]),
            value("_OutlineColor", [1.0, 1.0, 1.0, 1.0]), value("_EmissionColor", [0.5, 0.5, 0.0, 1.0])]},
        {"name": "Blink", "presetName": "blink", "binds": [bind0(2, 100.0)]},
        {"name": "A", "presetName": "a", "binds": [bind0(4, 80.0)]},
        {"name": "Surprised", "presetName": "unknown", "binds": [bind0(6, 100.0)], "isBinary": true},
        {"name": "LookLeft", "presetName": "lookleft", "binds": [bind0(7, 100.0)]},
        {"name": "LookRight", "presetName": "lookright", "binds": [bind0(8, 100.0)]},
        {"name": "LookUp", "presetName": "lookup", "binds": [bind0(9, 100.0)]},
        {"name": "LookDown", "presetName": "lookdown", "binds": [bind0(10, 100.0)]}
    ]);
    let path = write("vrm0.gltf", &vrm0(groups));
    let cases = vec![
        (vec![("happy", 0.5)], 0.0, 0.0),
        (vec![("sad", 0.7), ("happy", 0.2)], 0.0, 0.0),
        (vec![("blink", 1.0), ("aa", 0.6)], 0.0, 0.0),
        (vec![("Surprised", 0.6)], 0.0, 0.0),
        (vec![("Surprised", 0.4)], 0.0, 0.0),
        (vec![], 30.0, -12.0),
        (vec![("happy", 1.0)], -50.0, 40.0),
    ];
    let compared = compare_with_three_vrm(&path, &cases);
    println!("VRM 0.x: {compared} values equal to three-vrm's");
    assert!(compared > 200);
}

#[test]
fn node_constraints_match_three_vrm() {
    let q = |axis: glam::Vec3, degrees: f32| {
        Quat::from_axis_angle(axis.normalize(), degrees.to_radians()).to_array()
    };
    let node = |name: &str, t: [f32; 3], r: [f32; 4]| json!({"name": name, "translation": t, "rotation": r});
    let constraint =
        |c: Value| json!({"VRMC_node_constraint": {"specVersion": "1.0", "constraint": c}});
    // 19 a source under the head, 20 its tip; 21–24 constrained: rotation, roll, aim, and a
    // roll reading the rotation-constrained node (so it must be evaluated after it).
    let doc = vrm1(&VrmParts {
        expressions: expressions(),
        look_at: look_at("expression", (30.0, 0.9), (25.0, 0.7)),
        extra_nodes: vec![
            (2, node("Src", [0.0, 0.1, 0.05], q(glam::Vec3::X, 5.0))),
            (19, node("SrcTip", [0.05, 0.05, 0.1], [0.0, 0.0, 0.0, 1.0])),
            (
                2,
                node(
                    "RotDst",
                    [0.02, 0.0, 0.0],
                    q(glam::Vec3::new(1.0, 1.0, 0.0), 30.0),
                ),
            ),
            (
                2,
                node("RollDst", [-0.02, 0.0, 0.0], q(glam::Vec3::Z, -20.0)),
            ),
            (1, node("AimDst", [0.0, 0.05, 0.1], q(glam::Vec3::Y, 15.0))),
            (
                21,
                node("Chained", [0.0, 0.02, 0.0], q(glam::Vec3::X, 10.0)),
            ),
        ],
        node_extensions: vec![
            (
                21,
                constraint(json!({"rotation": {"source": 19, "weight": 0.7}})),
            ),
            (
                22,
                constraint(json!({"roll": {"source": 19, "rollAxis": "Y", "weight": 1.0}})),
            ),
            (
                23,
                constraint(json!({"aim": {"source": 20, "aimAxis": "PositiveZ", "weight": 0.8}})),
            ),
            (
                24,
                constraint(json!({"roll": {"source": 21, "rollAxis": "X", "weight": 0.5}})),
            ),
        ],
    });
    let path = write("constraints.gltf", &doc);
    let avatar = Avatar::load(&std::fs::read(&path).unwrap(), &HashMap::new()).unwrap();
    assert_eq!(avatar.constraints.len(), 4);
    let source_turns = [
        q(glam::Vec3::Y, 40.0),
        q(glam::Vec3::new(1.0, 0.5, -0.3), 70.0),
        q(glam::Vec3::X, -60.0),
    ];
    let js: Vec<Value> = source_turns
        .iter()
        .map(|r| json!({"weights": {}, "yaw": 0, "pitch": 0, "rotations": {"19": r}}))
        .collect();
    let reference = three_vrm(&path, &Value::from(js));
    for (case, (turn, want)) in source_turns
        .iter()
        .zip(reference["cases"].as_array().unwrap())
        .enumerate()
    {
        let mut rotations: Vec<Quat> = avatar.nodes.iter().map(|n| n.rotation).collect();
        rotations[19] = Quat::from_array(*turn);
        kamen_avatar::constraint::apply(&avatar, &mut rotations);
        for n in 21..=24 {
            let e = floats(&want["locals"][n]);
            let expected = Quat::from_xyzw(e[0] as f32, e[1] as f32, e[2] as f32, e[3] as f32);
            let angle = rotations[n].angle_between(expected);
            assert!(
                angle < 1e-4,
                "case {case}: {} at {}, three-vrm {expected} ({angle} rad apart)",
                avatar.nodes[n].name,
                rotations[n]
            );
            assert!(
                rotations[n].angle_between(avatar.nodes[n].rotation) > 0.01,
                "case {case}: {} moves",
                avatar.nodes[n].name
            );
        }
    }
}

fn kamen_vrm() -> PathBuf {
    kamen_testdata::workspace_root().join("assets/avatars/kamen.vrm")
}

#[test]
fn kamen_vrm_expressions_and_look_at_match_three_vrm() {
    let cases: Vec<Case> = vec![
        (vec![("happy", 1.0), ("blink", 1.0), ("aa", 1.0)], 0.0, 0.0),
        (
            vec![("surprised", 0.7), ("blink", 1.0), ("oh", 1.0)],
            0.0,
            0.0,
        ),
        (
            vec![("angry", 0.5), ("sad", 0.5), ("relaxed", 0.5)],
            12.0,
            -8.0,
        ),
        (
            vec![
                ("jawOpen", 0.6),
                ("mouthSmileLeft", 0.8),
                ("eyeBlinkRight", 1.0),
                ("tongueOut", 0.5),
            ],
            -25.0,
            15.0,
        ),
        (
            vec![
                ("blinkLeft", 1.0),
                ("lookUp", 1.0),
                ("ih", 0.4),
                ("ee", 0.3),
                ("ou", 0.2),
            ],
            40.0,
            -30.0,
        ),
    ];
    let compared = compare_with_three_vrm(&kamen_vrm(), &cases);
    println!("kamen.vrm: {compared} values equal to three-vrm's");
    assert!(compared > 1000);
}

#[test]
fn kamen_vrm_is_driven_by_its_arkit_expressions_with_the_look_at_on_the_eye_bones() {
    let avatar = Avatar::load(&std::fs::read(kamen_vrm()).unwrap(), &HashMap::new()).unwrap();
    assert_eq!(avatar.format, kamen_avatar::Format::Vrm1);
    let rig = Rig::new(&avatar, None).unwrap();
    let driven: Vec<&str> = rig
        .expressions
        .iter()
        .map(|d| avatar.expressions[d.expression].name.as_str())
        .collect();
    // Perfect sync: the 52 ARKit expressions, none of the presets (which would add a second
    // smile, blink or vowel).
    for name in kamen_protocol::ARKIT_BLENDSHAPES {
        assert!(driven.contains(&name), "{name} not driven: {driven:?}");
    }
    assert!(
        driven
            .iter()
            .all(|n| !kamen_avatar::vrm::PRESETS.contains(n)),
        "{driven:?}"
    );
    let mut face = Face::default();
    face.shapes.insert("jawOpen".into(), 0.7);
    face.shapes.insert("eyeBlinkLeft".into(), 1.0);
    face.eyes.gaze_l = [1.0, 0.0];
    face.eyes.gaze_r = [1.0, 0.0];
    let mut pose = Pose::rest(&avatar);
    rig.apply(&avatar, &face, &mut pose);
    let face_mesh = avatar.meshes.iter().position(|m| m.name == "Face").unwrap();
    let target = |name: &str| {
        avatar.meshes[face_mesh]
            .target_names
            .iter()
            .position(|t| t == name)
            .unwrap()
    };
    assert!((pose.weights[face_mesh][target("jawOpen")] - 0.7).abs() < 1e-6);
    assert!((pose.weights[face_mesh][target("eyeBlinkLeft")] - 1.0).abs() < 1e-6);
    assert_eq!(
        pose.weights[face_mesh][target("aa")],
        0.0,
        "no viseme on top"
    );
    // The lookAt turns the eye bones 20° to the avatar's left at full gaze (30° in, 20° out).
    let left_eye = *avatar.humanoid.get("leftEye").unwrap();
    let (yaw, _, _) = pose.rotations[left_eye].to_euler(glam::EulerRot::YXZ);
    assert!(
        (yaw.to_degrees() - 20.0).abs() < 0.01,
        "{}",
        yaw.to_degrees()
    );
    assert_eq!(pose.expressions.gaze, Some([30.0, 0.0]));
}
