//! The committed generated files are exactly what the generator writes today, and the avatar
//! passes the Khronos glTF validator.

mod support;

use std::process::Command;

use support::{avatar_path, repo_root, vrm_path};

const REGENERATE: &str =
    "regenerate with `cargo run -p kamen-avatar-gen --release` and commit the result";

#[test]
fn committed_avatar_and_backgrounds_are_regenerated_byte_for_byte() {
    let avatar = kamen_avatar_gen::build_avatar();
    let glb = kamen_avatar_gen::avatar_glb(&avatar);
    let committed = std::fs::read(avatar_path()).expect("assets/avatars/kamen.glb is committed");
    assert!(
        glb == committed,
        "assets/avatars/kamen.glb differs from the generator's output: {REGENERATE}"
    );
    let vrm = kamen_avatar_gen::avatar_vrm(&avatar);
    let committed = std::fs::read(vrm_path()).expect("assets/avatars/kamen.vrm is committed");
    assert!(
        vrm == committed,
        "assets/avatars/kamen.vrm differs from the generator's output: {REGENERATE}"
    );
    // Twice the same bytes: nothing depends on hashing or time.
    assert!(kamen_avatar_gen::avatar_vrm(&kamen_avatar_gen::build_avatar()) == vrm);

    let backgrounds = kamen_avatar_gen::backgrounds::all();
    assert!(backgrounds.len() >= 3);
    for background in backgrounds {
        let path = repo_root()
            .join("assets")
            .join(kamen_avatar_gen::BACKGROUND_DIR)
            .join(format!("{}.png", background.name));
        let committed = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        assert!(
            background.png == committed,
            "{} differs: {REGENERATE}",
            path.display()
        );
        let (w, h, _) = kamen_avatar_gen::image::decode_png(&committed).expect("8-bit RGB PNG");
        assert_eq!((w, h), (1280, 720));
        assert!(
            committed.len() < 600_000,
            "{} is {} bytes",
            path.display(),
            committed.len()
        );
    }
}

fn node(script: &str, file: &std::path::Path) -> std::process::Output {
    let root = repo_root();
    Command::new("node")
        .arg(root.join(script))
        .arg(file)
        .current_dir(root.join("tests"))
        .output()
        .expect("running node (Node.js runs the glTF validator and three-vrm)")
}

#[test]
fn avatar_passes_the_khronos_gltf_validator() {
    for path in [avatar_path(), vrm_path()] {
        validate(&path);
    }
}

#[test]
fn three_vrm_loads_kamen_vrm_with_everything() {
    let out = node("tests/vrm/summary.mjs", &vrm_path());
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON line");
    println!("three-vrm: {summary}");
    assert_eq!(summary["name"], "kamen");
    // Every required humanoid bone (three-vrm refuses a file without them) and the face's.
    assert!(summary["humanBones"].as_u64().unwrap() >= 20);
    assert_eq!(summary["presets"], 18, "every VRM 1.0 preset expression");
    let custom: Vec<&str> = summary["custom"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c.as_str().unwrap())
        .collect();
    for name in kamen_protocol::ARKIT_BLENDSHAPES {
        assert!(custom.contains(&name), "custom expression {name}");
    }
    assert_eq!(summary["lookAt"], "bone");
    // 9 fringe and 4 side locks of 4 swinging joints, the ahoge's 3, the drawstrings' 2 × 3.
    assert_eq!(summary["springJoints"], 9 * 4 + 4 * 4 + 3 + 2 * 3);
    assert_eq!(summary["colliders"], 5);
    assert_eq!(summary["mtoonPrimitives"], 12, "every primitive MToon");
    assert_eq!(
        summary["outlinedPrimitives"], 4,
        "hair, mask, hoodie and accents outlined"
    );
}

fn validate(path: &std::path::Path) {
    let root = repo_root();
    let validator = root.join("tests/node_modules/gltf-validator");
    assert!(
        validator.exists(),
        "{} is missing: run `scripts/setup.sh --test` (or `cd tests && npm ci`)",
        validator.display()
    );
    let output = node("tests/validate-gltf.mjs", path);
    let stdout = String::from_utf8_lossy(&output.stdout);
    let report: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap_or_else(|e| {
        panic!(
            "validator output is not JSON ({e}): {stdout}{}",
            String::from_utf8_lossy(&output.stderr)
        )
    });
    println!(
        "{}: glTF validator {}: {} errors, {} warnings, {} infos, {} hints",
        path.display(),
        report["validator"],
        report["errors"],
        report["warnings"],
        report["infos"],
        report["hints"]
    );
    assert_eq!(
        report["errors"], 0,
        "validator errors: {:#}",
        report["messages"]
    );
    assert!(output.status.success());
}
