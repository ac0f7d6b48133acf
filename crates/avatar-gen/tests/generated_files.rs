//! The committed generated files are exactly what the generator writes today, and the avatar
//! passes the Khronos glTF validator.

mod support;

use std::process::Command;

use support::{avatar_path, repo_root};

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

#[test]
fn avatar_passes_the_khronos_gltf_validator() {
    let root = repo_root();
    let validator = root.join("tests/node_modules/gltf-validator");
    assert!(
        validator.exists(),
        "{} is missing: run `scripts/setup.sh --test` (or `cd tests && npm ci`)",
        validator.display()
    );
    let output = Command::new("node")
        .arg(root.join("tests/validate-gltf.mjs"))
        .arg(avatar_path())
        .output()
        .expect("running node (Node.js is needed for the glTF validator)");
    let stdout = String::from_utf8_lossy(&output.stdout);
    let report: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap_or_else(|e| {
        panic!(
            "validator output is not JSON ({e}): {stdout}{}",
            String::from_utf8_lossy(&output.stderr)
        )
    });
    println!(
        "glTF validator {}: {} errors, {} warnings, {} infos, {} hints",
        report["validator"], report["errors"], report["warnings"], report["infos"], report["hints"]
    );
    assert_eq!(
        report["errors"], 0,
        "validator errors: {:#}",
        report["messages"]
    );
    assert!(output.status.success());
}
