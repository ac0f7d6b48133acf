//! kamen-mesh against MediaPipe on the same decoded frames of a GRID clip, in one run, for
//! either pipeline (`--model`):
//! - `landmarker` (default): kamen-mesh's Face Landmarker against MediaPipe Tasks'
//!   FaceLandmarker (VIDEO mode, one face, blendshapes and transformation matrices on);
//!   floor: 1.5x MediaPipe's frames per second;
//! - `facemesh`: kamen-mesh's FaceMesh against MediaPipe's FaceMesh(refine_landmarks=True, video
//!   mode); floor: 1.0x.
//!
//! Passes alternate between the two (MediaPipe runs in bench/mediapipe_speed.py, driven over a
//! pipe) so machine load hits both alike. Each side keeps one instance and sees the clip
//! `passes` times as one continuing video (timestamps from the clip's frame rate) after a short
//! untimed warm-up (model loading, the first detection), so both time video-mode tracking.
//! Prints JSON lines: per side the per-frame wall time (median, p99, mean), frames per second
//! and CPU time per frame; kamen's mean ms per stage (detector, landmarks, blendshapes,
//! geometry) and how often the detector ran; for the Landmarker, MediaPipe's variants on the
//! same frames (IMAGE mode, which detects on every frame; no blendshapes or matrices; the face
//! detector alone); a stall probe (the worst 1 ms sleep overshoot during the run); then the
//! start-up of each side in fresh processes (`--startup-runs`, alternating): time from spawning
//! the process to its first processed frame, its model loading and the process's peak resident
//! memory; last the ratios (frames per second from the median frame time, which other
//! processes' bursts on a shared machine disturb least, and from the mean; CPU time; start-up
//! time and peak memory). Exits non-zero below the floor.
//!
//! `cargo bench -p kamen-mesh --bench mesh_speed [-- --model M --clip NAME --passes N
//! --threads N --spin --startup-runs N]` (after `source scripts/env.sh`; MediaPipe comes from
//! `$KAMEN_MEDIAPIPE_PYTHON`, the provider from `KAMEN_MESH_PROVIDER`).

use std::io::{BufRead, BufReader, Write};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use kamen_mesh::{FaceMesh, ImageView, MeshConfig, MeshModel, StageTimes};
use kamen_testdata::{Rgb, decode_video, grid_clip, workspace_root};
use serde::Deserialize;

struct Args {
    model: MeshModel,
    clip: String,
    passes: usize,
    threads: usize,
    spin: bool,
    startup_runs: usize,
    /// Internal: be the start-up probe on a raw frame (path, width, height).
    probe: Option<(PathBuf, u32, u32)>,
}

fn args() -> Args {
    let mut args = Args {
        model: MeshModel::default(),
        clip: "lbbc2a".into(),
        passes: 5,
        threads: 1,
        spin: false,
        startup_runs: 3,
        probe: None,
    };
    let mut it = std::env::args().skip(1);
    while let Some(a) = it.next() {
        let mut value = |name: &str| it.next().unwrap_or_else(|| panic!("{name} needs a value"));
        match a.as_str() {
            "--model" => args.model = value("--model").parse().unwrap_or_else(|e| panic!("{e}")),
            "--clip" => args.clip = value("--clip"),
            "--passes" => args.passes = value("--passes").parse().expect("--passes N"),
            "--threads" => args.threads = value("--threads").parse().expect("--threads N"),
            "--spin" => args.spin = true,
            "--startup-runs" => {
                args.startup_runs = value("--startup-runs").parse().expect("--startup-runs N")
            }
            "--startup-probe" => {
                let path = PathBuf::from(value("--startup-probe"));
                let w = value("width").parse().expect("width");
                let h = value("height").parse().expect("height");
                args.probe = Some((path, w, h));
            }
            "--bench" => {} // added by `cargo bench`
            other => panic!("unknown argument {other}"),
        }
    }
    args
}

fn floor(model: MeshModel) -> f64 {
    match model {
        MeshModel::Landmarker => 1.5,
        MeshModel::FaceMesh => 1.0,
    }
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

/// This process's peak resident memory in KiB (`VmHWM`).
fn vm_hwm_kib() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .unwrap_or_default()
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.split_whitespace().next()?.parse().ok())
        .unwrap_or(0)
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

/// kamen-mesh's stage times summed over the timed frames.
#[derive(Default)]
struct Stages {
    sum: StageTimes,
    frames: usize,
    detections: usize,
}

impl Stages {
    fn add(&mut self, t: StageTimes) {
        self.sum.detector_ms += t.detector_ms;
        self.sum.landmarks_ms += t.landmarks_ms;
        self.sum.blendshapes_ms += t.blendshapes_ms;
        self.sum.geometry_ms += t.geometry_ms;
        self.frames += 1;
        self.detections += usize::from(t.detector_ms > 0.0);
    }

    fn report(&self) {
        let n = self.frames.max(1) as f64;
        println!(
            "{{\"impl\":\"kamen-mesh\",\"stages_ms_per_frame\":{{\"detector\":{:.4},\"landmarks\":{:.4},\"blendshapes\":{:.4},\"geometry\":{:.4}}},\"frames\":{},\"frames_with_detection\":{}}}",
            self.sum.detector_ms / n,
            self.sum.landmarks_ms / n,
            self.sum.blendshapes_ms / n,
            self.sum.geometry_ms / n,
            self.frames,
            self.detections
        );
    }
}

fn view(f: &Rgb) -> ImageView<'_> {
    ImageView {
        width: f.width,
        height: f.height,
        data: &f.data,
    }
}

/// One pass over the clip as a continuing video, frame `first + i` at its time in the clip.
fn kamen_pass(
    mesh: &mut FaceMesh,
    frames: &[Rgb],
    first: usize,
    fps: f64,
    stages: &mut Stages,
) -> Pass {
    let mut wall_ms = Vec::with_capacity(frames.len());
    let mut faces = 0;
    let cpu0 = process_cpu_ms();
    for (i, f) in frames.iter().enumerate() {
        let t_us = (((first + i) as f64 * 1000.0 / fps) as i64) * 1000;
        let t0 = Instant::now();
        let found = mesh.process_at(view(f), t_us).expect("kamen-mesh runs");
        wall_ms.push(t0.elapsed().as_secs_f64() * 1000.0);
        stages.add(mesh.stage_times());
        faces += usize::from(!found.is_empty());
    }
    Pass {
        wall_ms,
        cpu_ms: process_cpu_ms() - cpu0,
        faces,
    }
}

fn config(args: &Args) -> MeshConfig {
    MeshConfig {
        model: args.model,
        intra_threads: args.threads,
        intra_spinning: args.spin,
        ..MeshConfig::default()
    }
}

/// The start-up probe (a fresh process): load, one frame, peak memory; one JSON line.
fn probe(args: &Args, (path, width, height): &(PathBuf, u32, u32)) {
    let t0 = Instant::now();
    let mut mesh = FaceMesh::new(&config(args)).expect("kamen-mesh loads");
    let create_ms = t0.elapsed().as_secs_f64() * 1000.0;
    let data = std::fs::read(path).expect("the probe's frame");
    let t1 = Instant::now();
    let image = ImageView {
        width: *width,
        height: *height,
        data: &data,
    };
    let faces = mesh.process_at(image, 0).expect("kamen-mesh runs");
    let first_frame_ms = t1.elapsed().as_secs_f64() * 1000.0;
    let loads: Vec<String> = mesh
        .model_loads()
        .iter()
        .map(|l| format!("\"{}\":{:.1}", l.name, l.ms))
        .collect();
    println!(
        "{{\"face\":{},\"create_ms\":{create_ms:.1},\"loads_ms\":{{{}}},\"first_frame_ms\":{first_frame_ms:.1},\"vm_hwm_kib\":{}}}",
        !faces.is_empty(),
        loads.join(","),
        vm_hwm_kib()
    );
}

/// A fresh process's one-line report and the wall time from spawning it to its exit.
fn spawn_probe(command: &mut Command) -> (serde_json::Value, f64) {
    let t0 = Instant::now();
    let output = command
        .stderr(Stdio::null())
        .output()
        .expect("start-up probe runs");
    let wall = t0.elapsed().as_secs_f64() * 1000.0;
    let text = String::from_utf8_lossy(&output.stdout);
    let line = text.lines().last().unwrap_or_default();
    let value = serde_json::from_str(line)
        .unwrap_or_else(|e| panic!("start-up probe: {e}: {text} (status {})", output.status));
    (value, wall)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Start-up of both sides in fresh processes, alternating; medians of each figure.
struct Startup {
    wall_ms: f64,
    vm_hwm_mib: f64,
}

fn startup(args: &Args, python: &PathBuf, frame: &Rgb) -> (Startup, Startup) {
    let raw = std::env::temp_dir().join(format!("kamen-mesh-speed-{}.rgb", std::process::id()));
    std::fs::write(&raw, &frame.data).expect("temporary frame");
    let (w, h) = (frame.width.to_string(), frame.height.to_string());
    let exe = std::env::current_exe().expect("this benchmark");
    let (mut kamen, mut mediapipe) = (Vec::new(), Vec::new());
    for _ in 0..args.startup_runs.max(1) {
        let mut own = Command::new(&exe);
        own.args([
            "--model",
            args.model.name(),
            "--threads",
            &args.threads.to_string(),
        ])
        .arg("--startup-probe")
        .arg(&raw)
        .args([&w, &h]);
        kamen.push(spawn_probe(&mut own));
        let mut theirs = Command::new(python);
        theirs
            .arg(workspace_root().join("bench/mediapipe_speed.py"))
            .args(["--model", args.model.name(), "--startup"])
            .arg(&raw)
            .args([&w, &h]);
        mediapipe.push(spawn_probe(&mut theirs));
    }
    let _ = std::fs::remove_file(&raw);
    let summarize = |runs: &[(serde_json::Value, f64)], name: &str| {
        let wall = median(runs.iter().map(|(_, w)| *w).collect());
        let field = |k: &str| {
            median(
                runs.iter()
                    .map(|(v, _)| v[k].as_f64().unwrap_or(0.0))
                    .collect(),
            )
        };
        let mib = field("vm_hwm_kib") / 1024.0;
        let detail = runs.last().map(|(v, _)| v.to_string()).unwrap_or_default();
        println!(
            "{{\"impl\":\"{name}\",\"startup_runs\":{},\"process_to_first_frame_ms\":{wall:.1},\"peak_rss_mib\":{mib:.1},\"last_run\":{detail}}}",
            runs.len()
        );
        Startup {
            wall_ms: wall,
            vm_hwm_mib: mib,
        }
    };
    (
        summarize(&kamen, "kamen-mesh"),
        summarize(&mediapipe, "mediapipe-0.10.21"),
    )
}

/// The stall probe: the worst overshoot of 200 sleeps of 1 ms (other processes' bursts).
fn stall_probe_ms() -> f64 {
    (0..200)
        .map(|_| {
            let t0 = Instant::now();
            std::thread::sleep(Duration::from_millis(1));
            t0.elapsed().as_secs_f64() * 1000.0 - 1.0
        })
        .fold(0.0, f64::max)
}

fn main() {
    let args = args();
    if let Some(frame) = &args.probe {
        return probe(&args, frame);
    }
    let clip = grid_clip(&args.clip);
    let fps = clip.labels.fps;
    let frames = decode_video(&clip.path);
    let python = std::env::var_os("KAMEN_MEDIAPIPE_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| workspace_root().join(".deps/venv-mediapipe/bin/python"));
    let mut child = Command::new(&python)
        .arg(workspace_root().join("bench/mediapipe_speed.py"))
        .arg(&clip.path)
        .args(["--model", args.model.name()])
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

    let t0 = Instant::now();
    let mut mesh = FaceMesh::new(&config(&args)).expect("kamen-mesh loads");
    let load_ms = t0.elapsed().as_secs_f64() * 1000.0;
    let mut warm_up = Stages::default();
    kamen_pass(&mut mesh, &frames[..10], 0, fps, &mut warm_up); // like the Python side's

    let (mut kamen, mut mediapipe, mut stages) =
        (Side::default(), Side::default(), Stages::default());
    let mut stall_ms: f64 = 0.0;
    for pass in 0..args.passes {
        let first = 10 + pass * frames.len();
        kamen.add(kamen_pass(&mut mesh, &frames, first, fps, &mut stages));
        writeln!(to_mp, "pass").expect("MediaPipe side alive");
        line.clear();
        from_mp.read_line(&mut line).expect("MediaPipe pass");
        mediapipe.add(
            serde_json::from_str(&line).unwrap_or_else(|e| panic!("MediaPipe pass: {e}: {line}")),
        );
        stall_ms = stall_ms.max(stall_probe_ms());
    }
    let breakdown = (args.model == MeshModel::Landmarker).then(|| {
        writeln!(to_mp, "breakdown").expect("MediaPipe side alive");
        line.clear();
        from_mp.read_line(&mut line).expect("MediaPipe breakdown");
        line.trim().to_string()
    });
    drop(to_mp);
    let _ = child.wait();
    drop(mesh);
    let (own_start, their_start) = startup(&args, &python, &frames[0]);

    let setup = format!(
        "\"model\":\"{}\",\"clip\":\"{}\",\"intra_threads\":{},\"spinning\":{},\"load_ms\":{load_ms:.1},",
        args.model, args.clip, args.threads, args.spin
    );
    kamen.report("kamen-mesh", &setup);
    stages.report();
    mediapipe.report(
        "mediapipe-0.10.21",
        &format!("\"model\":\"{}\",\"clip\":\"{}\",", args.model, args.clip),
    );
    if let Some(b) = breakdown {
        println!("{{\"impl\":\"mediapipe-0.10.21\",\"variants_median_ms\":{b}}}");
    }
    let ratio = mediapipe.median() / kamen.median();
    let ratio_mean = mediapipe.mean() / kamen.mean();
    let ratio_cpu = mediapipe.cpu_per_frame() / kamen.cpu_per_frame();
    let startup_ratio = their_start.wall_ms / own_start.wall_ms;
    let memory_ratio = their_start.vm_hwm_mib / own_start.vm_hwm_mib;
    let floor = floor(args.model);
    let pass = ratio >= floor;
    println!(
        "{{\"model\":\"{}\",\"ratio_fps\":{ratio:.3},\"ratio_fps_mean\":{ratio_mean:.3},\"ratio_cpu\":{ratio_cpu:.3},\"ratio_startup\":{startup_ratio:.3},\"ratio_peak_rss\":{memory_ratio:.3},\"stall_probe_max_ms\":{stall_ms:.1},\"floor\":{floor},\"pass\":{pass}}}",
        args.model
    );
    if !pass {
        std::process::exit(1);
    }
}
