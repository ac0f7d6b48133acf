use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::Parser;
use kamen_avatar_gen::image::{Image, encode_png};
use kamen_avatar_gen::preview;

/// Generates kamen's default avatar (avatars/kamen.glb) and backgrounds (backgrounds/*.png).
#[derive(Parser)]
#[command(version)]
struct Args {
    /// Assets directory to write into.
    #[arg(long, default_value = concat!(env!("CARGO_MANIFEST_DIR"), "/../../assets"))]
    out: PathBuf,
    /// Also render preview sheets (portraits, every morph target, every bone) into this
    /// directory, with a built-in software renderer.
    #[arg(long, value_name = "DIR")]
    preview: Option<PathBuf>,
    /// Width and height of each image in the preview sheets.
    #[arg(long, default_value_t = 320)]
    preview_size: u32,
}

fn run(args: &Args) -> anyhow::Result<()> {
    let avatar = kamen_avatar_gen::build_avatar();
    for path in kamen_avatar_gen::write_assets(&args.out, &avatar)? {
        println!("wrote {}", path.display());
    }
    println!(
        "avatar: {} triangles, {} vertices, {} morph targets",
        avatar.triangle_count(),
        avatar.vertex_count(),
        kamen_avatar_gen::TARGET_COUNT
    );
    if let Some(dir) = &args.preview {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        for (sheet, shots) in preview::sheets() {
            let mut images = Vec::new();
            for shot in &shots {
                let size = args.preview_size;
                let image = preview::render(&avatar, &shot.pose, &shot.camera, size, size);
                write_png(&dir.join(format!("{sheet}-{}.png", shot.name)), &image)?;
                images.push(image);
            }
            write_png(
                &dir.join(format!("{sheet}.png")),
                &preview::contact_sheet(&images, 6),
            )?;
        }
    }
    Ok(())
}

fn write_png(path: &std::path::Path, image: &Image) -> anyhow::Result<()> {
    let png = encode_png(image.width, image.height, &image.to_rgb8());
    std::fs::write(path, png).with_context(|| format!("writing {}", path.display()))?;
    println!("wrote {}", path.display());
    Ok(())
}

fn main() -> ExitCode {
    let args = Args::parse();
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("kamen-avatar-gen: {e:#}");
            ExitCode::FAILURE
        }
    }
}
