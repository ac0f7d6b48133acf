//! kamen-relay: fans one tracker's face frames out to many animators, safely enough to run on a
//! LAN host, and serves the animator page, avatars and configs.
//!
//! [`Args`] is the command line, [`Relay::start`] runs the server on the current tokio runtime
//! (integration tests start it in-process on port 0).

mod channels;
mod cluster;
mod config;
mod files;
mod host;
mod limits;
mod metrics;
mod origin;
mod routes;
mod server;
mod session;
mod state;

pub use config::{Args, Limits, NatsSettings, Settings, TlsFiles};
pub use server::Relay;
