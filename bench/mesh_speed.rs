//! kamen-mesh against MediaPipe FaceMesh (refine_landmarks=True, video mode) on the same
//! decoded frames of a GRID clip, in one run: passes alternate between the two (MediaPipe runs
//! in bench/mediapipe_speed.py, driven over a pipe) so machine load hits both alike. Each side
//! keeps one instance and sees the clip `passes` times as one continuing video after a short
//! untimed warm-up (model loading, the first detection), so both time video-mode tracking. Prints
//! JSON lines: per side the per-frame wall time (median, p99, mean), frames per second and
//! CPU time per frame, then the ratios of frames per second (from the median frame time,
//! which other processes' bursts on a shared machine disturb least, and from the mean) and of
//! CPU time. Exits non-zero when kamen-mesh is slower than MediaPipe (the floor: median-based
//! ratio >= 1.0).
//!
//! `cargo bench -p kamen-mesh --bench mesh_speed [-- --clip NAME --passes N --threads N --spin]`
//! (after `source scripts/env.sh`; MediaPipe comes from `$KAMEN_MEDIAPIPE_PYTHON`).

use std::io::{BufRead, BufReader, Write};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::Instant;

use kamen_mesh::{FaceMesh, ImageView, MeshConfig};
use kamen_testdata::{decode_video, grid_clip, workspace_root};
use serde::Deserialize;

const FLOOR: f64 = 1.0;

struct Args {
    clip: String,
    passes: usize,
    threads: usize,
    spin: bool,
}

fn args() -> Args {
    let mut args = Args {
        clip: "lbbc2a".into(),
        passes: 5,
        threads: 1,
        spin: false,
    };
    let mut it = std::env::args().skip(1);
    while let Some(a) = it.next() {
        let mut value = |name: &str| it.next().unwrap_or_else(|| panic!("{name} needs a value"));
        match a.as_str() {
            "--clip" => args.clip = value("--clip"),
            "--passes" => args.passes = value("--passes").parse().expect("--passes N"),
            "--threads" => args.threads = value("--threads").parse().expect("--threads N"),
            "--spin" => args.spin = true,
            "--bench" => {} // added by `cargo bench`
            other => panic!("unknown argument {other}"),
        }
    }
    args
}

/// CPU time of every thread of this process so far, in ms (`/proc/self/task/*/schedstat`).
fn process_cpu_ms() -> f64 {
    let mut ns = 0u64;
    for task in std::fs::read_dir("/proc/self/task").expect("/proc/self/task") {
        let stat = std::fs::read_to_string(task.expect("task").path().join("schedstat"))
            .unwrap_or_default();
        ns += stat
            .split_whitespace()
            .next()
            .and_then(|v| v.parse().ok())
            .unwrap_or(0);
    }
    ns as f64 / 1e6
}

#[derive(Deserialize)]
struct Pass {
    wall_ms: Vec<f64>,
    cpu_ms: f64,
    faces: usize,
}

#[derive(Default)]
struct Side {
    wall_ms: Vec<f64>,
    cpu_ms: f64,
    faces: usize,
}

impl Side {
    fn add(&mut self, pass: Pass) {
        self.wall_ms.extend(pass.wall_ms);
        self.cpu_ms += pass.cpu_ms;
        self.faces += pass.faces;
    }

    fn mean(&self) -> f64 {
        self.wall_ms.iter().sum::<f64>() / self.wall_ms.len() as f64
    }

    fn sorted(&self) -> Vec<f64> {
        let mut sorted = self.wall_ms.clone();
        sorted.sort_by(f64::total_cmp);
        sorted
    }

    fn median(&self) -> f64 {
        let sorted = self.sorted();
        sorted[sorted.len() / 2]
    }

    fn cpu_per_frame(&self) -> f64 {
        self.cpu_ms / self.wall_ms.len() as f64
    }

    fn report(&self, name: &str, extra: &str) {
        let sorted = self.sorted();
        let pct = |p: f64| sorted[((sorted.len() - 1) as f64 * p).round() as usize];
        println!(
            "{{\"impl\":\"{name}\",{extra}\"frames\":{},\"median_ms\":{:.3},\"p99_ms\":{:.3},\"mean_ms\":{:.3},\"fps\":{:.1},\"cpu_ms_per_frame\":{:.3},\"frames_with_face\":{}}}",
            sorted.len(),
            pct(0.5),
            pct(0.99),
            self.mean(),
            1000.0 / self.mean(),
            self.cpu_per_frame(),
            self.faces
        );
    }
}

fn kamen_pass(mesh: &mut FaceMesh, frames: &[kamen_testdata::Rgb]) -> Pass {
    let mut wall_ms = Vec::with_capacity(frames.len());
    let mut faces = 0;
    let cpu0 = process_cpu_ms();
    for f in frames {
        let t0 = Instant::now();
        let found = mesh
            .process(ImageView {
                width: f.width,
                height: f.height,
                data: &f.data,
            })
            .expect("kamen-mesh runs");
        wall_ms.push(t0.elapsed().as_secs_f64() * 1000.0);
        faces += usize::from(!found.is_empty());
    }
    Pass {
        wall_ms,
        cpu_ms: process_cpu_ms() - cpu0,
        faces,
    }
}

fn main() {
    let args = args();
    let clip = grid_clip(&args.clip);
    let frames = decode_video(&clip.path);
    let python = std::env::var_os("KAMEN_MEDIAPIPE_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| workspace_root().join(".deps/venv-mediapipe/bin/python"));
    let mut child = Command::new(&python)
        .arg(workspace_root().join("bench/mediapipe_speed.py"))
        .arg(&clip.path)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap_or_else(|e| panic!("{}: {e} (run scripts/setup.sh --test)", python.display()));
    let mut to_mp = child.stdin.take().expect("stdin");
    let mut from_mp = BufReader::new(child.stdout.take().expect("stdout"));
    let mut line = String::new();
    from_mp.read_line(&mut line).expect("MediaPipe starts");
    assert!(
        line.contains("ready"),
        "MediaPipe side failed to start: {line}"
    );

    let config = MeshConfig {
        intra_threads: args.threads,
        intra_spinning: args.spin,
        ..MeshConfig::default()
    };
    let t0 = Instant::now();
    let mut mesh = FaceMesh::new(&config).expect("kamen-mesh loads");
    let load_ms = t0.elapsed().as_secs_f64() * 1000.0;
    kamen_pass(&mut mesh, &frames[..10]); // warm-up, like the Python side's

    let (mut kamen, mut mediapipe) = (Side::default(), Side::default());
    for _ in 0..args.passes {
        kamen.add(kamen_pass(&mut mesh, &frames));
        writeln!(to_mp, "pass").expect("MediaPipe side alive");
        line.clear();
        from_mp.read_line(&mut line).expect("MediaPipe pass");
        mediapipe.add(
            serde_json::from_str(&line).unwrap_or_else(|e| panic!("MediaPipe pass: {e}: {line}")),
        );
    }
    drop(to_mp);
    let _ = child.wait();

    let setup = format!(
        "\"clip\":\"{}\",\"intra_threads\":{},\"spinning\":{},\"load_ms\":{load_ms:.1},",
        args.clip, args.threads, args.spin
    );
    kamen.report("kamen-mesh", &setup);
    mediapipe.report("mediapipe-0.10.21", &format!("\"clip\":\"{}\",", args.clip));
    let ratio = mediapipe.median() / kamen.median();
    let ratio_mean = mediapipe.mean() / kamen.mean();
    let ratio_cpu = mediapipe.cpu_per_frame() / kamen.cpu_per_frame();
    let pass = ratio >= FLOOR;
    println!(
        "{{\"ratio_fps\":{ratio:.3},\"ratio_fps_mean\":{ratio_mean:.3},\"ratio_cpu\":{ratio_cpu:.3},\"floor\":{FLOOR},\"pass\":{pass}}}"
    );
    if !pass {
        std::process::exit(1);
    }
}
