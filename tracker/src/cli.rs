//! The command line, and the checked settings derived from it.

use std::net::{SocketAddr, ToSocketAddrs};
use std::path::{Path, PathBuf};

use clap::{Parser, ValueEnum};
use kamen_protocol::{MAX_NAME_LEN, valid_channel_name};

use crate::error::TrackerError;
use crate::idle::DEFAULT_SEED;
use crate::source::CameraMode;

/// Where the relay listens when `--relay` is not given.
pub const DEFAULT_RELAY: &str = "ws://127.0.0.1:8765";
/// The VMC protocol's usual receiver ("Marionette") port.
pub const DEFAULT_VMC_PORT: u16 = 39539;

#[derive(Debug, Clone, Parser)]
#[command(
    name = "kamen-tracker",
    version,
    about = "Tracks a face from a camera, video or image and publishes face frames to a kamen relay, \
             JSONL files and VMC apps.",
    after_help = "Keys in the preview: q or Esc quits, m mirrors, c calibrates the neutral face.\n\
                  Examples:\n  kamen-tracker                      camera 0 to the local relay\n  \
                  kamen-tracker clip.mp4 --no-publish --jsonl out.jsonl\n  \
                  kamen-tracker --replay out.jsonl --loop\n  \
                  kamen-tracker --idle                  a generated idle face, no camera needed\n  \
                  kamen-tracker 0 --vmc 127.0.0.1 --no-publish"
)]
pub struct Cli {
    /// Camera index (default 0), camera device (/dev/videoN), video file or stream URL, or image
    /// file (tracked once, in static mode).
    #[arg(value_name = "SOURCE", conflicts_with = "replay")]
    pub source: Option<String>,

    /// The relay's websocket URL; in kamen format `/ws/pub/{channel}` is appended unless the URL
    /// already has a `/ws/` path [default: ws://127.0.0.1:8765].
    #[arg(long, value_name = "URL")]
    pub relay: Option<String>,

    /// Camera resolution to ask for, e.g. 1280x720 (the camera's closest mode is used).
    #[arg(long, value_name = "WxH", value_parser = parse_size)]
    pub camera_size: Option<(u32, u32)>,

    /// Camera frame rate to ask for.
    #[arg(long, value_name = "FPS", value_parser = parse_fps)]
    pub camera_fps: Option<f64>,

    /// Relay channel to publish on.
    #[arg(long, default_value = "default", value_name = "NAME")]
    pub channel: String,

    /// Publish token the relay printed at start (sent as `Authorization: Bearer`).
    #[arg(long, env = "KAMEN_TOKEN", hide_env_values = true, value_name = "T")]
    pub token: Option<String>,

    /// Do not publish to a relay.
    #[arg(long)]
    pub no_publish: bool,

    /// Do not open the preview window.
    #[arg(long)]
    pub no_preview: bool,

    /// Write one recorded frame per line (landmarks and parameters, lossless) to PATH; `-` is
    /// standard output. Replay it with --replay.
    #[arg(long, value_name = "PATH")]
    pub jsonl: Option<PathBuf>,

    /// Publish a recording made with --jsonl at its original pace instead of tracking.
    #[arg(long, value_name = "FILE.jsonl")]
    pub replay: Option<PathBuf>,

    /// Publish a generated idle face (breathing, blinks, glances, the odd smile) instead of
    /// tracking: keeps avatars alive without a camera.
    #[arg(long, conflicts_with_all = ["source", "replay", "calibrate", "looping", "fast"])]
    pub idle: bool,

    /// Stop the idle face after this many seconds [default: run until Ctrl-C].
    #[arg(long, value_name = "S", requires = "idle", value_parser = parse_seconds)]
    pub idle_seconds: Option<f64>,

    /// Seed of the idle face: the same seed gives the same motion.
    #[arg(long, value_name = "N", requires = "idle", default_value_t = DEFAULT_SEED)]
    pub seed: u64,

    /// Start a video or replay again when it ends.
    #[arg(long = "loop")]
    pub looping: bool,

    /// Process videos and replays as fast as possible instead of at their own pace.
    #[arg(long)]
    pub fast: bool,

    /// Wire format: `kamen` face frames, or the thesis's flat ten-value JSON sent to the URL as
    /// given (e.g. ws://host:8765/ for a relay in --legacy mode).
    #[arg(long, value_enum, default_value_t = Format::Kamen)]
    pub format: Format,

    /// Also send the VMC protocol (OSC over UDP) to HOST[:PORT] (port 39539 by default).
    #[arg(long, value_name = "HOST[:PORT]")]
    pub vmc: Option<String>,

    /// Capture the neutral face at start and save it as the profile (also key `c` in the preview).
    #[arg(long)]
    pub calibrate: bool,

    /// Calibration profile to load and save [default: <config dir>/kamen/profile.json].
    #[arg(long, value_name = "FILE")]
    pub profile: Option<PathBuf>,

    /// JSON file with mesh, smoothing and VMC settings (see configs/tracker.example.json).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,

    /// The face model: landmarker (MediaPipe Face Landmarker: landmarks and 52 learned ARKit
    /// blendshapes) or facemesh (the legacy FaceMesh: landmarks only) [default: the config's
    /// mesh.model, else landmarker].
    #[arg(long, value_name = "MODEL", value_parser = parse_model)]
    pub model: Option<kamen_mesh::MeshModel>,

    /// Inference threads for the face-mesh models [default: from the config, else 1].
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u16).range(1..=64))]
    pub threads: Option<u16>,

    /// Do not reconnect: a relay that cannot be reached or drops the connection is an error when
    /// --relay was given, otherwise publishing stops with a warning.
    #[arg(long)]
    pub no_retry: bool,

    /// Also trust the certificate(s) in this PEM file for a wss:// relay (e.g. the relay's own
    /// self-signed --tls-cert); the system's trusted certificates are always used.
    #[arg(long, value_name = "FILE")]
    pub ca_cert: Option<PathBuf>,

    /// Tracker id put in every frame [default: camera-N, or the file's name].
    #[arg(long, value_name = "NAME")]
    pub source_id: Option<String>,

    /// Print the configuration in effect (the defaults, or --config merged over them) as JSON,
    /// then exit: a starting point for your own --config file.
    #[arg(long)]
    pub print_config: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Format {
    Kamen,
    Thesis,
}

/// What to track.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SourceSpec {
    /// A camera by index.
    Camera(u32),
    /// A camera device path or a network stream: live, like a camera.
    Live(String),
    /// A video or image file.
    File(PathBuf),
}

impl SourceSpec {
    pub fn parse(text: &str) -> SourceSpec {
        if !text.is_empty()
            && text.bytes().all(|b| b.is_ascii_digit())
            && let Ok(index) = text.parse()
        {
            return SourceSpec::Camera(index);
        }
        if text.starts_with("/dev/video") || text.contains("://") {
            return SourceSpec::Live(text.to_string());
        }
        SourceSpec::File(PathBuf::from(text))
    }

    /// The tracker id used when `--source-id` is not given.
    pub fn default_id(&self) -> String {
        let id = match self {
            SourceSpec::Camera(index) => format!("camera-{index}"),
            SourceSpec::Live(url) => url.rsplit('/').next().unwrap_or(url).to_string(),
            SourceSpec::File(path) => file_stem(path),
        };
        clean_id(&id)
    }
}

/// Where and how to publish.
#[derive(Debug, Clone, PartialEq)]
pub struct PublishTarget {
    /// The full websocket URL connected to.
    pub url: String,
    pub token: Option<String>,
    /// `--relay` was given (an unreachable relay is then an error with --no-retry).
    pub explicit: bool,
    pub retry: bool,
    /// Extra trusted certificates for `wss://`.
    pub ca_cert: Option<PathBuf>,
    /// This process's publisher id, sent as `?session=` on every (re)connection: a relay that
    /// still holds our connection from before a network drop lets us replace it, while any
    /// other tracker is refused. `None` for the thesis format (its URL is used as given).
    pub session: Option<String>,
}

/// Everything the command line asks for, checked.
#[derive(Debug, Clone)]
pub struct Settings {
    pub input: Input,
    pub camera: CameraMode,
    pub source_id: Option<String>,
    pub publish: Option<PublishTarget>,
    pub format: Format,
    pub preview: bool,
    pub jsonl: Option<PathBuf>,
    pub vmc: Option<SocketAddr>,
    pub looping: bool,
    pub fast: bool,
    pub calibrate: bool,
    pub profile: Option<PathBuf>,
    pub config: Option<PathBuf>,
    pub model: Option<kamen_mesh::MeshModel>,
    pub threads: Option<u16>,
    pub print_config: bool,
}

#[derive(Debug, Clone, PartialEq)]
pub enum Input {
    Track(SourceSpec),
    Replay(PathBuf),
    /// The generated idle face, for `seconds` (or until stopped).
    Idle {
        seconds: Option<f64>,
        seed: u64,
    },
}

impl Settings {
    pub fn from_cli(cli: Cli) -> Result<Settings, TrackerError> {
        let usage = TrackerError::Usage;
        let input = match (&cli.replay, &cli.source) {
            _ if cli.idle => Input::Idle {
                seconds: cli.idle_seconds,
                seed: cli.seed,
            },
            (Some(path), _) => Input::Replay(path.clone()),
            (None, Some(text)) => Input::Track(SourceSpec::parse(text)),
            (None, None) => Input::Track(SourceSpec::Camera(0)),
        };
        if let Some(id) = &cli.source_id {
            check_id(id).map_err(|e| usage(format!("--source-id: {e}")))?;
        }
        if !valid_channel_name(&cli.channel) {
            return Err(usage(format!(
                "--channel {:?}: use 1 to {MAX_NAME_LEN} of A-Z a-z 0-9 _ - .",
                cli.channel
            )));
        }
        let publish = if cli.no_publish {
            None
        } else {
            let base = cli.relay.as_deref().unwrap_or(DEFAULT_RELAY);
            let url = match cli.format {
                Format::Kamen => publish_url(base, &cli.channel),
                Format::Thesis => check_ws_url(base).map(|u| u.to_string()),
            }
            .map_err(|e| usage(format!("--relay {base}: {e}")))?;
            Some(PublishTarget {
                url,
                token: cli.token.clone().filter(|t| !t.is_empty()),
                explicit: cli.relay.is_some(),
                retry: !cli.no_retry,
                ca_cert: cli.ca_cert.clone(),
                session: (cli.format == Format::Kamen).then(new_session_id),
            })
        };
        let vmc = cli
            .vmc
            .as_deref()
            .map(|target| resolve_vmc(target).map_err(|e| usage(format!("--vmc {target}: {e}"))))
            .transpose()?;
        if cli.replay.is_some() && cli.calibrate {
            return Err(usage(
                "--calibrate needs a camera, video or image, not a --replay".into(),
            ));
        }
        Ok(Settings {
            input,
            camera: CameraMode {
                size: cli.camera_size,
                fps: cli.camera_fps,
            },
            source_id: cli.source_id,
            publish,
            format: cli.format,
            preview: !cli.no_preview,
            jsonl: cli.jsonl,
            vmc,
            looping: cli.looping,
            fast: cli.fast,
            calibrate: cli.calibrate,
            profile: cli.profile,
            config: cli.config,
            model: cli.model,
            threads: cli.threads,
            print_config: cli.print_config,
        })
    }

    /// Whether a video plays at its own pace: when something consumes the frames live (the
    /// relay, VMC, an open preview window) and --fast was not given.
    pub fn paced(&self, preview_open: bool) -> bool {
        (self.publish.is_some() || preview_open || self.vmc.is_some()) && !self.fast
    }
}

/// 128 random bits as 32 hex digits: unique among the trackers that meet on a relay.
fn new_session_id() -> String {
    format!("{:032x}", fastrand::u128(..))
}

fn parse_seconds(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(seconds) if seconds > 0.0 && seconds < 1e9 => Ok(seconds),
        _ => Err(format!("{text:?} is not a number of seconds > 0")),
    }
}

fn parse_size(text: &str) -> Result<(u32, u32), String> {
    let parsed = text
        .split_once(['x', 'X'])
        .and_then(|(w, h)| Some((w.trim().parse().ok()?, h.trim().parse().ok()?)));
    match parsed {
        Some((w, h)) if w > 0 && h > 0 => Ok((w, h)),
        _ => Err(format!("{text:?} is not WIDTHxHEIGHT, e.g. 1280x720")),
    }
}

fn parse_model(text: &str) -> Result<kamen_mesh::MeshModel, String> {
    text.parse()
        .map_err(|e: kamen_mesh::MeshError| e.to_string())
}

fn parse_fps(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(fps) if fps > 0.0 && fps <= 1000.0 => Ok(fps),
        _ => Err(format!("{text:?} is not a frame rate (0 < FPS ≤ 1000)")),
    }
}

fn check_ws_url(text: &str) -> Result<url::Url, String> {
    let url = url::Url::parse(text).map_err(|e| format!("not a URL ({e})"))?;
    match url.scheme() {
        "ws" | "wss" => {}
        "http" | "https" => {
            return Err(format!(
                "use ws:// or wss:// (not {}://) for the relay",
                url.scheme()
            ));
        }
        other => {
            return Err(format!(
                "unsupported scheme {other}://, use ws:// or wss://"
            ));
        }
    }
    if url.host_str().is_none_or(str::is_empty) {
        return Err("the URL has no host".into());
    }
    Ok(url)
}

/// The publisher endpoint for `channel` on the relay at `base`: `/ws/pub/{channel}` is appended
/// to the base's path (a relay behind a reverse proxy may live under a prefix), unless the path
/// already names a websocket endpoint.
pub fn publish_url(base: &str, channel: &str) -> Result<String, String> {
    let mut url = check_ws_url(base)?;
    if !url.path().contains("/ws/") {
        let path = format!("{}/ws/pub/{channel}", url.path().trim_end_matches('/'));
        url.set_path(&path);
    }
    Ok(url.to_string())
}

/// `HOST[:PORT]`, `IP`, `IP:PORT` or `[IPv6]:PORT` to a socket address.
pub fn resolve_vmc(target: &str) -> Result<SocketAddr, String> {
    if let Ok(addr) = target.parse::<SocketAddr>() {
        return Ok(addr);
    }
    if let Ok(ip) = target.trim_matches(['[', ']']).parse::<std::net::IpAddr>() {
        return Ok(SocketAddr::new(ip, DEFAULT_VMC_PORT));
    }
    let (host, port) = match target.rsplit_once(':') {
        Some((host, port)) => {
            let port = port
                .parse::<u16>()
                .map_err(|_| format!("{port:?} is not a port number"))?;
            (host, port)
        }
        None => (target, DEFAULT_VMC_PORT),
    };
    if host.is_empty() {
        return Err("no host".into());
    }
    (host, port)
        .to_socket_addrs()
        .map_err(|e| format!("cannot resolve {host}: {e}"))?
        .next()
        .ok_or_else(|| format!("{host} has no address"))
}

fn check_id(id: &str) -> Result<(), String> {
    if id.is_empty() {
        return Err("must not be empty".into());
    }
    if id.len() > MAX_NAME_LEN {
        return Err(format!(
            "{} bytes, at most {MAX_NAME_LEN} allowed",
            id.len()
        ));
    }
    if id.chars().any(char::is_control) {
        return Err("contains control characters".into());
    }
    Ok(())
}

fn file_stem(path: &Path) -> String {
    path.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "video".into())
}

/// A name made fit for the wire's `source`: no control characters, at most 64 bytes.
pub fn clean_id(id: &str) -> String {
    let mut clean = String::new();
    for c in id.chars().filter(|c| !c.is_control()) {
        if clean.len() + c.len_utf8() > MAX_NAME_LEN {
            break;
        }
        clean.push(c);
    }
    if clean.is_empty() {
        clean.push_str("tracker");
    }
    clean
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings(args: &[&str]) -> Result<Settings, TrackerError> {
        let mut argv = vec!["kamen-tracker"];
        argv.extend_from_slice(args);
        Settings::from_cli(Cli::try_parse_from(argv).expect("arguments parse"))
    }

    #[test]
    fn sources_are_told_apart() {
        assert_eq!(SourceSpec::parse("0"), SourceSpec::Camera(0));
        assert_eq!(SourceSpec::parse("12"), SourceSpec::Camera(12));
        assert_eq!(
            SourceSpec::parse("clip.mp4"),
            SourceSpec::File("clip.mp4".into())
        );
        assert_eq!(SourceSpec::parse("7.mp4"), SourceSpec::File("7.mp4".into()));
        assert_eq!(
            SourceSpec::parse("/dev/video2"),
            SourceSpec::Live("/dev/video2".into())
        );
        assert_eq!(
            SourceSpec::parse("rtsp://cam.local/stream"),
            SourceSpec::Live("rtsp://cam.local/stream".into())
        );
        assert_eq!(SourceSpec::Camera(3).default_id(), "camera-3");
        assert_eq!(
            SourceSpec::File("/videos/bbaf2n.mpg".into()).default_id(),
            "bbaf2n"
        );
    }

    #[test]
    fn defaults_publish_camera_zero_to_the_local_relay() {
        let s = settings(&[]).unwrap();
        assert_eq!(s.input, Input::Track(SourceSpec::Camera(0)));
        let publish = s.publish.unwrap();
        assert_eq!(publish.url, "ws://127.0.0.1:8765/ws/pub/default");
        assert!(!publish.explicit);
        assert!(publish.retry);
        let session = publish.session.unwrap();
        assert!(
            session.len() == 32 && session.bytes().all(|b| b.is_ascii_hexdigit()),
            "{session}"
        );
        let other = settings(&[]).unwrap().publish.unwrap().session.unwrap();
        assert_ne!(session, other, "every tracker has its own");
        assert!(s.preview);
        assert_eq!(s.format, Format::Kamen);
    }

    #[test]
    fn publish_url_appends_the_channel_endpoint() {
        assert_eq!(
            publish_url("ws://host:8765", "studio").unwrap(),
            "ws://host:8765/ws/pub/studio"
        );
        assert_eq!(
            publish_url("wss://example.org/kamen/", "a").unwrap(),
            "wss://example.org/kamen/ws/pub/a"
        );
        assert_eq!(
            publish_url("ws://host:1/ws/pub/other?takeover=1", "a").unwrap(),
            "ws://host:1/ws/pub/other?takeover=1"
        );
        assert!(
            publish_url("http://host:8765", "a")
                .unwrap_err()
                .contains("ws://")
        );
        assert!(publish_url("host:8765", "a").is_err());
    }

    #[test]
    fn thesis_format_sends_to_the_url_as_given() {
        let s = settings(&["clip.mp4", "--format", "thesis", "--relay", "ws://h:8765/"]).unwrap();
        let publish = s.publish.unwrap();
        assert_eq!(publish.url, "ws://h:8765/");
        assert!(publish.explicit);
        assert_eq!(publish.session, None, "the URL exactly as given");
    }

    #[test]
    fn bad_names_and_targets_are_usage_errors() {
        for args in [
            &["--channel", "a b"][..],
            &["--channel", ""][..],
            &["--source-id", ""][..],
            &["--relay", "ftp://x"][..],
            &["--vmc", "host:notaport"][..],
            &["--replay", "r.jsonl", "--calibrate"][..],
        ] {
            let err = settings(args).unwrap_err();
            assert!(matches!(err, TrackerError::Usage(_)), "{args:?}: {err}");
        }
    }

    #[test]
    fn idle_takes_no_source_and_its_options_need_it() {
        let s = settings(&["--idle", "--idle-seconds", "2.5", "--seed", "7"]).unwrap();
        assert_eq!(
            s.input,
            Input::Idle {
                seconds: Some(2.5),
                seed: 7
            }
        );
        assert_eq!(
            settings(&["--idle"]).unwrap().input,
            Input::Idle {
                seconds: None,
                seed: DEFAULT_SEED
            }
        );
        for args in [
            &["--idle", "0"][..],
            &["--idle", "--replay", "r.jsonl"][..],
            &["--idle", "--calibrate"][..],
            &["--idle", "--loop"][..],
            &["--idle", "--idle-seconds", "0"][..],
            &["--idle-seconds", "3"][..],
            &["--seed", "3"][..],
        ] {
            let mut argv = vec!["kamen-tracker"];
            argv.extend_from_slice(args);
            assert!(Cli::try_parse_from(argv).is_err(), "{args:?}");
        }
    }

    #[test]
    fn vmc_targets_resolve_with_the_default_port() {
        assert_eq!(
            resolve_vmc("127.0.0.1").unwrap(),
            "127.0.0.1:39539".parse().unwrap()
        );
        assert_eq!(
            resolve_vmc("127.0.0.1:9000").unwrap(),
            "127.0.0.1:9000".parse().unwrap()
        );
        assert_eq!(resolve_vmc("[::1]:7").unwrap(), "[::1]:7".parse().unwrap());
        assert_eq!(resolve_vmc("::1").unwrap(), "[::1]:39539".parse().unwrap());
        assert_eq!(resolve_vmc("localhost:5").unwrap().port(), 5);
    }

    #[test]
    fn live_outputs_decide_pacing() {
        assert!(settings(&["clip.mp4"]).unwrap().paced(false));
        assert!(!settings(&["clip.mp4", "--fast"]).unwrap().paced(true));
        let offline = settings(&["clip.mp4", "--no-publish", "--jsonl", "-"]).unwrap();
        assert!(
            !offline.paced(false),
            "nothing watches: as fast as possible"
        );
        assert!(
            offline.paced(true),
            "a preview window plays at the video's pace"
        );
        assert!(
            settings(&["clip.mp4", "--no-publish", "--vmc", "127.0.0.1"])
                .unwrap()
                .paced(false)
        );
    }

    #[test]
    fn camera_modes_parse() {
        let s = settings(&["--camera-size", "1280x720", "--camera-fps", "30"]).unwrap();
        assert_eq!(
            s.camera,
            CameraMode {
                size: Some((1280, 720)),
                fps: Some(30.0)
            }
        );
        assert!(parse_size("1280").is_err());
        assert!(parse_size("0x720").is_err());
        assert!(parse_fps("-3").is_err());
    }

    #[test]
    fn ids_are_cut_to_the_wire_limit() {
        let long = "é".repeat(40);
        let clean = clean_id(&long);
        assert!(clean.len() <= MAX_NAME_LEN);
        assert_eq!(clean_id("a\nb"), "ab");
        assert_eq!(clean_id("\n"), "tracker");
    }
}
