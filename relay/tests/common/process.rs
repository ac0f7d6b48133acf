//! The real programs as child processes: `kamen-relay` and `nats-server` (Debian's, started
//! on a random loopback port with JetStream in a scratch directory). Every child is killed
//! when its handle is dropped, so a failing test leaves nothing running.

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use super::{Scratch, TOKEN, WAIT, scratch_dir};

pub const RELAY: &str = env!("CARGO_BIN_EXE_kamen-relay");

/// A running `kamen-relay`; its stderr goes to a file (see [`RelayProcess::log`]).
pub struct RelayProcess {
    pub child: Child,
    pub addr: SocketAddr,
    log: PathBuf,
    _dir: Scratch,
}

impl RelayProcess {
    /// Starts the binary with the test token, port 0 and `args`, and reads its banner.
    pub fn start(args: &[&str]) -> RelayProcess {
        Self::start_logging(args, "warn")
    }

    /// As [`RelayProcess::start`], with `RUST_LOG=level`.
    pub fn start_logging(args: &[&str], level: &str) -> RelayProcess {
        let dir = scratch_dir(&format!("relay-{}", unique()));
        let log = dir.join("stderr.log");
        let mut child = Command::new(RELAY)
            .args(["--port", "0", "--token", TOKEN])
            .args(["--web-root", "/nonexistent/kamen-web-root"])
            .args(args)
            .env("RUST_LOG", level)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(std::fs::File::create(&log).unwrap())
            .spawn()
            .unwrap();
        let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
        let Some(Ok(first)) = lines.next() else {
            let _ = child.wait();
            panic!(
                "the relay printed no banner: {}",
                std::fs::read_to_string(&log).unwrap_or_default()
            );
        };
        let addr = first
            .split_once(" listening on ")
            .unwrap_or_else(|| panic!("unexpected banner {first:?}"))
            .1
            .parse()
            .unwrap();
        // Keep draining stdout so the relay can never block on it.
        std::thread::spawn(move || lines.for_each(drop));
        RelayProcess {
            child,
            addr,
            log,
            _dir: dir,
        }
    }

    /// What the relay logged so far.
    pub fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    pub fn terminate(&self) {
        signal(&self.child, "TERM");
    }

    /// SIGKILL: the relay dies without closing anything, as a crashed host would.
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    pub fn wait_for_exit(&mut self) -> ExitStatus {
        wait_for_exit(&mut self.child)
    }
}

impl super::Target for RelayProcess {
    fn addr(&self) -> SocketAddr {
        self.addr
    }
}

impl Drop for RelayProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
        // A failing test shows what each of its relays said.
        if std::thread::panicking() {
            eprintln!("--- relay {} logged:\n{}", self.addr, self.log());
        }
    }
}

pub fn signal(child: &Child, name: &str) {
    let status = Command::new("kill")
        .args([&format!("-{name}"), &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
}

pub fn wait_for_exit(child: &mut Child) -> ExitStatus {
    let deadline = Instant::now() + WAIT;
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            return status;
        }
        assert!(Instant::now() < deadline, "the process did not exit");
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Runs the relay with exactly `args` to its (quick) exit: status and stderr.
pub fn run_to_failure(args: &[&str]) -> (ExitStatus, String) {
    let mut child = Command::new(RELAY)
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let status = wait_for_exit(&mut child);
    let mut stderr = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut stderr).unwrap();
    (status, stderr)
}

/// A `nats-server` with JetStream, on loopback, its store in a scratch directory.
pub struct NatsServer {
    child: Option<Child>,
    pub port: u16,
    extra: Vec<String>,
    dir: Scratch,
}

impl NatsServer {
    /// Starts one on a port it picks itself, with `extra` arguments (e.g. `--auth T`).
    pub fn start(extra: &[&str]) -> NatsServer {
        Self::launch(None, extra)
    }

    /// Starts one on `port` (chosen by the test, e.g. one nothing listens on yet).
    pub fn start_on(port: u16, extra: &[&str]) -> NatsServer {
        Self::launch(Some(port), extra)
    }

    fn launch(port: Option<u16>, extra: &[&str]) -> NatsServer {
        let dir = scratch_dir(&format!("nats-{}", unique()));
        let extra: Vec<String> = extra.iter().map(|s| s.to_string()).collect();
        let requested = port.map_or("-1".to_owned(), |p| p.to_string());
        let child = spawn_nats(&dir, &requested, &extra);
        let port = port.unwrap_or_else(|| read_port(&dir, &child));
        let server = NatsServer {
            child: Some(child),
            port,
            extra,
            dir,
        };
        server.wait_until_up();
        server
    }

    pub fn url(&self) -> String {
        format!("nats://127.0.0.1:{}", self.port)
    }

    /// SIGKILL: the server vanishes mid-stream.
    pub fn kill(&mut self) {
        if let Some(mut child) = self.child.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }

    /// Starts it again on the same port with the same store (JetStream state survives).
    pub fn restart(&mut self) {
        self.kill();
        self.child = Some(spawn_nats(&self.dir, &self.port.to_string(), &self.extra));
        self.wait_until_up();
    }

    fn wait_until_up(&self) {
        let deadline = Instant::now() + WAIT;
        let addr = SocketAddr::from(([127, 0, 0, 1], self.port));
        while std::net::TcpStream::connect(addr).is_err() {
            assert!(Instant::now() < deadline, "nats-server did not start");
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

impl Drop for NatsServer {
    fn drop(&mut self) {
        self.kill();
    }
}

fn spawn_nats(dir: &Path, port: &str, extra: &[String]) -> Child {
    Command::new("nats-server")
        .args(["-a", "127.0.0.1", "-p", port, "-js", "-sd"])
        .arg(dir.join("store"))
        .arg("--ports_file_dir")
        .arg(dir)
        .args(extra)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(dir.join("nats.log")).unwrap())
        .spawn()
        .expect("nats-server (Debian package nats-server; scripts/setup.sh --test installs it)")
}

/// The port a server started with `-p -1` chose, from the file it writes.
fn read_port(dir: &Path, child: &Child) -> u16 {
    let file = dir.join(format!("nats-server_{}.ports", child.id()));
    let deadline = Instant::now() + WAIT;
    loop {
        if let Ok(text) = std::fs::read_to_string(&file)
            && let Ok(ports) = serde_json::from_str::<serde_json::Value>(&text)
            && let Some(url) = ports["nats"][0].as_str()
        {
            return url.rsplit(':').next().unwrap().parse().unwrap();
        }
        assert!(Instant::now() < deadline, "nats-server wrote no ports file");
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// A number no other scratch directory of this process uses.
fn unique() -> u64 {
    use std::sync::atomic::{AtomicU64, Ordering};
    static NEXT: AtomicU64 = AtomicU64::new(0);
    NEXT.fetch_add(1, Ordering::Relaxed)
}
