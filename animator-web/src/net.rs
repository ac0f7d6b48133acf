//! The websocket an avatar follows — the relay's `/ws/sub/{channel}` or a `?ws=` URL —
//! reconnecting with exponential backoff.

use std::cell::RefCell;
use std::collections::VecDeque;
use std::rc::Rc;

use wasm_bindgen::JsCast;
use wasm_bindgen::prelude::*;
use web_sys::{CloseEvent, Event, MessageEvent, WebSocket};

use crate::dom;
use crate::params::Feed;

const FIRST_RETRY_MS: f64 = 500.0;
const MAX_RETRY_MS: f64 = 8_000.0;

/// What the render loop reads from a connection.
#[derive(Default)]
pub struct Link {
    /// Received texts with their arrival time (µs since the epoch), drained once per frame.
    pub inbox: VecDeque<(String, u64)>,
    pub connected: bool,
    /// From the relay's control messages: whether the channel has a publisher.
    pub publisher: Option<bool>,
    /// When the next attempt starts (performance.now() ms), while disconnected.
    pub retry_at_ms: Option<f64>,
    pub ever_connected: bool,
    pub last_close: Option<String>,
    closed_for_good: bool,
    retry_ms: f64,
    socket: Option<WebSocket>,
    // Kept alive while the socket may call them.
    handlers: Vec<Box<dyn std::any::Any>>,
}

impl Link {
    /// Whether no more attempts are made (the browser refused the URL).
    pub fn gave_up(&self) -> bool {
        self.closed_for_good
    }
}

/// A subscription to one feed.
pub struct Connection {
    pub feed: Feed,
    pub link: Rc<RefCell<Link>>,
}

fn url(feed: &Feed) -> String {
    match feed {
        Feed::Channel(channel) => channel_url(channel),
        // As given: another server's tokens, if any, are in it.
        Feed::Url(url) => url.clone(),
    }
}

/// The subscription URL on the page's own host; the page's `?token=` (a relay's subscriber
/// token, needed from other machines on the LAN) is passed on.
fn channel_url(channel: &str) -> String {
    let location = dom::window().location();
    let secure = location.protocol().map(|p| p == "https:").unwrap_or(false);
    let host = location.host().unwrap_or_else(|_| "localhost".into());
    let token = location
        .search()
        .ok()
        .and_then(|search| web_sys::UrlSearchParams::new_with_str(&search).ok())
        .and_then(|params| params.get("token"))
        .map(|t| format!("?token={}", js_sys::encode_uri_component(&t)))
        .unwrap_or_default();
    format!(
        "{}://{host}/ws/sub/{}{token}",
        if secure { "wss" } else { "ws" },
        js_sys::encode_uri_component(channel)
    )
}

impl Connection {
    pub fn open(feed: &Feed) -> Connection {
        let link = Rc::new(RefCell::new(Link {
            retry_ms: FIRST_RETRY_MS,
            ..Link::default()
        }));
        connect(&link, url(feed));
        Connection {
            feed: feed.clone(),
            link,
        }
    }
}

impl Drop for Connection {
    fn drop(&mut self) {
        let mut link = self.link.borrow_mut();
        link.closed_for_good = true;
        if let Some(socket) = link.socket.take() {
            socket.set_onopen(None);
            socket.set_onmessage(None);
            socket.set_onclose(None);
            let _ = socket.close();
        }
        // The handlers hold the link: dropping them breaks the cycle (this runs from the frame
        // loop, never inside one of them).
        link.handlers.clear();
    }
}

fn connect(link: &Rc<RefCell<Link>>, url: String) {
    let socket = match WebSocket::new(&url) {
        Ok(s) => s,
        Err(e) => {
            // The browser refused to create it (a malformed URL, ws:// from an https page, a
            // forbidden port): retrying cannot help.
            let mut l = link.borrow_mut();
            l.last_close = Some(format!("cannot open {url}: {}", dom::js_error(e)));
            l.closed_for_good = true;
            return;
        }
    };
    let on_open = {
        let link = link.clone();
        Closure::<dyn FnMut(Event)>::new(move |_| {
            let mut l = link.borrow_mut();
            l.connected = true;
            l.ever_connected = true;
            l.retry_at_ms = None;
            l.retry_ms = FIRST_RETRY_MS;
        })
    };
    let on_message = {
        let link = link.clone();
        Closure::<dyn FnMut(MessageEvent)>::new(move |e: MessageEvent| {
            if let Some(text) = e.data().as_string() {
                let mut l = link.borrow_mut();
                // A page in a background tab renders nothing: keep the newest messages only.
                if l.inbox.len() >= 1024 {
                    l.inbox.pop_front();
                }
                l.inbox.push_back((text, dom::epoch_us()));
            }
        })
    };
    let on_close = {
        let link = link.clone();
        let url = url.clone();
        Closure::<dyn FnMut(CloseEvent)>::new(move |e: CloseEvent| {
            {
                let mut l = link.borrow_mut();
                l.connected = false;
                l.publisher = None;
                l.last_close = Some(if e.reason().is_empty() {
                    format!("closed (code {})", e.code())
                } else {
                    format!("closed: {} (code {})", e.reason(), e.code())
                });
                if l.closed_for_good {
                    return;
                }
            }
            schedule_retry(&link, url.clone());
        })
    };
    socket.set_onopen(Some(on_open.as_ref().unchecked_ref()));
    socket.set_onmessage(Some(on_message.as_ref().unchecked_ref()));
    socket.set_onclose(Some(on_close.as_ref().unchecked_ref()));
    let mut l = link.borrow_mut();
    if let Some(old) = l.socket.replace(socket) {
        old.set_onopen(None);
        old.set_onmessage(None);
        old.set_onclose(None);
    }
    // The previous socket's handlers are not running now (this runs from a timer or at start).
    l.handlers = vec![Box::new(on_open), Box::new(on_message), Box::new(on_close)];
}

fn schedule_retry(link: &Rc<RefCell<Link>>, url: String) {
    let delay = {
        let mut l = link.borrow_mut();
        let delay = l.retry_ms;
        l.retry_ms = (l.retry_ms * 2.0).min(MAX_RETRY_MS);
        l.retry_at_ms = Some(dom::now_ms() + delay);
        delay
    };
    let link = link.clone();
    let retry = Closure::once_into_js(move || {
        if !link.borrow().closed_for_good {
            connect(&link, url);
        }
    });
    let _ = dom::window()
        .set_timeout_with_callback_and_timeout_and_arguments_0(retry.unchecked_ref(), delay as i32);
}
