//! Hand-over of frames between threads: either latest-wins (a live camera or the preview must
//! never wait for a slower stage, so a newer frame replaces an unread one), a short backlog
//! that drops its oldest item when full (the relay connection: a burst is not thinned out, a
//! slow relay never makes it grow), or a small blocking queue (every frame of a video file is
//! processed). The consumer may be a thread or an async task.

use std::collections::VecDeque;
use std::sync::{Condvar, Mutex, MutexGuard};
use std::time::Duration;

use tokio::sync::Notify;

pub struct Handoff<T> {
    state: Mutex<State<T>>,
    readable: Condvar,
    writable: Condvar,
    /// Wakes an async consumer.
    notify: Notify,
    capacity: usize,
    overwrite: bool,
}

struct State<T> {
    items: VecDeque<T>,
    closed: bool,
    replaced: u64,
}

/// What a timed [`Handoff::pop_timeout`] found.
#[derive(Debug, PartialEq, Eq)]
pub enum Popped<T> {
    Item(T),
    Empty,
    Closed,
}

impl<T> Handoff<T> {
    /// One slot; a push replaces an item nobody took yet.
    pub fn latest() -> Self {
        Self::new(1, true)
    }

    /// Up to `capacity` items; a push into a full backlog drops the oldest.
    pub fn backlog(capacity: usize) -> Self {
        Self::new(capacity.max(1), true)
    }

    /// Up to `capacity` items; a push waits while the queue is full.
    pub fn queue(capacity: usize) -> Self {
        Self::new(capacity.max(1), false)
    }

    fn new(capacity: usize, overwrite: bool) -> Self {
        Handoff {
            state: Mutex::new(State {
                items: VecDeque::with_capacity(capacity),
                closed: false,
                replaced: 0,
            }),
            readable: Condvar::new(),
            writable: Condvar::new(),
            notify: Notify::new(),
            capacity,
            overwrite,
        }
    }

    fn lock(&self) -> MutexGuard<'_, State<T>> {
        // A panicking holder cannot leave the queue inconsistent: keep going.
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Hands `item` over; returns false (dropping it) once the hand-off is closed.
    pub fn push(&self, item: T) -> bool {
        let mut state = self.lock();
        while !state.closed && state.items.len() >= self.capacity {
            if self.overwrite {
                state.items.pop_front();
                state.replaced += 1;
            } else {
                state = self.writable.wait(state).unwrap_or_else(|e| e.into_inner());
            }
        }
        if state.closed {
            return false;
        }
        state.items.push_back(item);
        self.readable.notify_one();
        self.notify.notify_one();
        true
    }

    /// The next item, waiting at most `timeout` for one; [`Popped::Closed`] once closed and
    /// drained. (Consumers wait in slices, so that they can notice a stop request meanwhile.)
    pub fn pop_timeout(&self, timeout: Duration) -> Popped<T> {
        let state = self.lock();
        let (mut state, _) = self
            .readable
            .wait_timeout_while(state, timeout, |s| s.items.is_empty() && !s.closed)
            .unwrap_or_else(|e| e.into_inner());
        match state.items.pop_front() {
            Some(item) => {
                self.writable.notify_one();
                Popped::Item(item)
            }
            None if state.closed => Popped::Closed,
            None => Popped::Empty,
        }
    }

    /// The next item, waiting (async) for one; `None` once closed and drained.
    pub async fn pop_async(&self) -> Option<T> {
        loop {
            // Registered before looking, so a push in between is not missed.
            let pushed = self.notify.notified();
            match self.pop_timeout(Duration::ZERO) {
                Popped::Item(item) => return Some(item),
                Popped::Closed => return None,
                Popped::Empty => pushed.await,
            }
        }
    }

    /// Waits (async) until the hand-off is closed, leaving its items alone.
    pub async fn closed(&self) {
        loop {
            let changed = self.notify.notified();
            if self.lock().closed {
                return;
            }
            changed.await;
        }
    }

    /// No more pushes; consumers drain what is left, then see the end.
    pub fn close(&self) {
        self.lock().closed = true;
        self.readable.notify_all();
        self.writable.notify_all();
        self.notify.notify_waiters();
        self.notify.notify_one();
    }

    pub fn is_empty(&self) -> bool {
        self.lock().items.is_empty()
    }

    /// Items replaced before anyone took them (latest-wins drops).
    pub fn replaced(&self) -> u64 {
        self.lock().replaced
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;
    use std::thread;
    use std::time::Instant;

    /// The next item, waiting as long as it takes; `None` once closed and drained.
    fn pop<T>(handoff: &Handoff<T>) -> Option<T> {
        loop {
            match handoff.pop_timeout(Duration::from_secs(1)) {
                Popped::Item(item) => return Some(item),
                Popped::Closed => return None,
                Popped::Empty => {}
            }
        }
    }

    #[test]
    fn latest_wins_replaces_unread_items() {
        let slot = Handoff::latest();
        for i in 0..5 {
            assert!(slot.push(i));
        }
        assert_eq!(slot.replaced(), 4);
        assert_eq!(slot.pop_timeout(Duration::ZERO), Popped::Item(4));
        assert_eq!(slot.pop_timeout(Duration::from_millis(1)), Popped::Empty);
        slot.close();
        assert_eq!(pop(&slot), None);
        assert!(!slot.push(9));
    }

    #[test]
    fn a_queue_blocks_the_producer_and_loses_nothing() {
        let queue = Arc::new(Handoff::queue(2));
        let producer = {
            let queue = Arc::clone(&queue);
            thread::spawn(move || {
                for i in 0..100 {
                    assert!(queue.push(i));
                }
                queue.close();
            })
        };
        let mut got = Vec::new();
        while let Some(i) = pop(&queue) {
            got.push(i);
            if got.len() % 10 == 0 {
                thread::sleep(Duration::from_millis(1));
            }
        }
        producer.join().unwrap();
        assert_eq!(got, (0..100).collect::<Vec<_>>());
        assert_eq!(queue.replaced(), 0);
    }

    #[test]
    fn a_backlog_keeps_the_newest_items() {
        let backlog = Handoff::backlog(3);
        for i in 0..5 {
            assert!(backlog.push(i));
        }
        assert_eq!(backlog.replaced(), 2);
        let drained: Vec<_> = std::iter::from_fn(|| match backlog.pop_timeout(Duration::ZERO) {
            Popped::Item(i) => Some(i),
            _ => None,
        })
        .collect();
        assert_eq!(drained, [2, 3, 4]);
    }

    #[test]
    fn an_async_consumer_is_woken_by_pushes_and_by_the_close() {
        let backlog = Arc::new(Handoff::backlog(8));
        let producer = {
            let backlog = Arc::clone(&backlog);
            thread::spawn(move || {
                for i in 0..50 {
                    backlog.push(i);
                    thread::sleep(Duration::from_micros(200));
                }
                backlog.close();
            })
        };
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        let got = runtime.block_on(async {
            let mut got = Vec::new();
            while let Some(i) = backlog.pop_async().await {
                got.push(i);
            }
            backlog.closed().await;
            got
        });
        producer.join().unwrap();
        assert_eq!(got, (0..50).collect::<Vec<_>>());
    }

    #[test]
    fn closing_wakes_a_waiting_consumer_and_a_blocked_producer() {
        let queue = Arc::new(Handoff::<u32>::queue(1));
        assert!(queue.push(1));
        let blocked = {
            let queue = Arc::clone(&queue);
            thread::spawn(move || queue.push(2))
        };
        thread::sleep(Duration::from_millis(20));
        queue.close();
        assert!(!blocked.join().unwrap(), "a push into a closed queue fails");
        assert_eq!(pop(&queue), Some(1), "what was queued is still delivered");
        let start = Instant::now();
        assert_eq!(queue.pop_timeout(Duration::from_secs(5)), Popped::Closed);
        assert!(start.elapsed() < Duration::from_secs(1));
    }
}
