//! The websockets avatars follow: one connection per feed, messages to the avatars' timelines,
//! and what the page says about the connections.

use kamen_protocol::{Control, Incoming, parse_incoming};

use crate::app::App;
use crate::dom;
use crate::hook::trace;
use crate::net::Connection;
use crate::params::Feed;
use crate::slots::Slot;

impl App {
    /// One connection per feed some avatar follows.
    pub(crate) fn sync_connections(&mut self) {
        let mut wanted: Vec<Feed> = self.slots.iter().map(|s| s.source.feed().clone()).collect();
        wanted.sort();
        wanted.dedup();
        self.connections.retain(|c| wanted.contains(&c.feed));
        for feed in wanted {
            if !self.connections.iter().any(|c| c.feed == feed) {
                self.connections.push(Connection::open(&feed));
            }
        }
    }

    pub(crate) fn receive(&mut self) {
        for connection in &self.connections {
            let messages: Vec<(String, u64)> =
                connection.link.borrow_mut().inbox.drain(..).collect();
            for (text, now_us) in messages {
                let feed = &connection.feed;
                match parse_incoming(&text) {
                    Ok(Incoming::Frame(frame)) => {
                        self.stats.messages += 1;
                        deliver(&mut self.slots, feed, frame.seq, frame.t_us, now_us, |t| {
                            t.push(&frame, now_us)
                        });
                    }
                    Ok(Incoming::Thesis(legacy)) => {
                        // No sequence number nor timestamp: the arrival stands for both.
                        self.stats.messages += 1;
                        let seq = self.stats.messages;
                        deliver(&mut self.slots, feed, seq, now_us, now_us, |t| {
                            t.push_thesis(&legacy, seq, now_us)
                        });
                    }
                    Ok(Incoming::Control(control)) => {
                        let publisher = match control {
                            Control::Welcome { publisher, .. } => publisher,
                            Control::PublisherGone { .. } => false,
                            Control::PublisherBack { .. } => true,
                        };
                        connection.link.borrow_mut().publisher = Some(publisher);
                    }
                    Err(e) => {
                        self.stats.ignored += 1;
                        // Logged at 1, 2, 4, 8, … so a stream of garbage cannot flood the console.
                        if self.stats.ignored.is_power_of_two() {
                            web_sys::console::warn_1(
                                &format!(
                                    "kamen: ignored a message from {} ({} so far): {e}",
                                    feed.describe(),
                                    self.stats.ignored
                                )
                                .into(),
                            );
                        }
                        self.stats.last_ignored = Some(e.to_string());
                    }
                }
            }
        }
    }

    pub(crate) fn notice(&self) -> Option<String> {
        let now = dom::now_ms();
        let mut parts = Vec::new();
        for c in &self.connections {
            let link = c.link.borrow();
            let to = match &c.feed {
                Feed::Channel(channel) => format!("the relay (channel {channel})"),
                Feed::Url(url) => url.clone(),
            };
            if link.gave_up() {
                let why = link
                    .last_close
                    .as_deref()
                    .unwrap_or("refused by the browser");
                parts.push(format!("Cannot connect to {to}: {why}"));
            } else if !link.connected {
                let retry = link
                    .retry_at_ms
                    .map(|t| {
                        format!(
                            " — reconnecting in {:.0} s",
                            ((t - now) / 1000.0).max(0.0).ceil()
                        )
                    })
                    .unwrap_or_else(|| " — connecting…".into());
                if link.ever_connected {
                    parts.push(format!(
                        "Connection to {to} lost{retry}; the avatar holds its last pose."
                    ));
                } else {
                    parts.push(format!("Not connected to {to}{retry}"));
                }
            } else if link.publisher == Some(false) {
                parts.push(format!(
                    "No tracker is publishing on {} yet.",
                    c.feed.describe()
                ));
            }
        }
        (!parts.is_empty()).then(|| parts.join("\n"))
    }
}

/// Hands a received message to every avatar following `feed` (`push` adds it to a timeline),
/// recording it in the trace when that is on.
fn deliver(
    slots: &mut [Slot],
    feed: &Feed,
    seq: u64,
    t_us: u64,
    now_us: u64,
    push: impl Fn(&mut kamen_avatar::Timeline),
) {
    let avatars = slots
        .iter_mut()
        .filter_map(|s| Some((s.source.feed(), s.avatar.as_mut()?)));
    for (i, (follows, a)) in avatars.enumerate() {
        if follows == feed {
            push(&mut a.timeline);
            if trace::enabled() {
                let mut entry = a.trace_entry(seq, t_us, now_us);
                entry["avatar"] = i.into();
                trace::record(entry);
            }
        }
    }
}
