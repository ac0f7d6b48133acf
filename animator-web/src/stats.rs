//! The page's figures: frame rate, message rate, latency, and what each stage of a frame costs
//! the page's thread (the panel and the test hook show them; the benchmark reads them).

use kamen_avatar::face::Applied;

/// An exponential moving average (a tenth of each new value).
#[derive(Debug, Clone, Copy, Default)]
pub struct Average(pub f64);

impl Average {
    pub fn add(&mut self, value: f64) {
        self.0 += (value - self.0) * 0.1;
    }
}

/// Milliseconds of the page's thread per frame, per stage of [`crate::app::App::frame`].
#[derive(Debug, Clone, Copy, Default)]
pub struct StageTimes {
    /// Loads picked up, layout, websocket messages into the timelines.
    pub receive: Average,
    /// Poses, morph blending and the uploads of morphed vertices and joint matrices.
    pub update: Average,
    /// The panel's layout (egui), when shown.
    pub panel: Average,
    /// Drawing the avatars and the panel (the commands; the GPU runs them later).
    pub render: Average,
    /// The whole frame on the page's thread.
    pub total: Average,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Triangles {
    pub drawn: usize,
    pub full: usize,
    /// Of those drawn, the ones lit per vertex (see `gpu::Lighting`).
    pub lit_per_vertex: usize,
}

impl std::ops::AddAssign for Triangles {
    fn add_assign(&mut self, other: Triangles) {
        self.drawn += other.drawn;
        self.full += other.full;
        self.lit_per_vertex += other.lit_per_vertex;
    }
}

#[derive(Default)]
pub struct Stats {
    pub frames: u64,
    /// Animation frames not drawn because the GPU had not finished the one before the last
    /// (see `gl::FrameGate`).
    pub gated: u64,
    pub messages: u64,
    /// Messages that were neither frames nor control messages (a `?ws=` server forwards
    /// anything), and why the last one was.
    pub ignored: u64,
    pub last_ignored: Option<String>,
    pub fps: f64,
    /// Time between frames.
    pub frame_ms: Average,
    pub stages: StageTimes,
    pub message_rate: f64,
    pub latency_ms: Option<f64>,
    pub last_applied: Option<(Applied, u64)>,
    /// When the first frame with every avatar loaded was drawn (ms since navigation).
    pub first_frame_ms: Option<f64>,
    /// Triangles the last frame drew, and how many the avatars have at full detail.
    pub triangles: Triangles,
    window_start_ms: f64,
    window_frames: u64,
    window_messages: u64,
}

impl Stats {
    /// Counts a frame starting at `now_ms` (`dt` after the last) and updates the rates once a
    /// second.
    pub fn frame_started(&mut self, now_ms: f64, dt: f64) {
        self.frames += 1;
        self.frame_ms.add(dt);
        let elapsed = now_ms - self.window_start_ms;
        if elapsed >= 1000.0 {
            self.fps = (self.frames - self.window_frames) as f64 * 1000.0 / elapsed;
            self.message_rate = (self.messages - self.window_messages) as f64 * 1000.0 / elapsed;
            self.window_start_ms = now_ms;
            self.window_frames = self.frames;
            self.window_messages = self.messages;
        }
    }
}
