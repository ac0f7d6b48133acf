//! Capture times: `t_us` strictly increases for every source, whatever its clock does — a
//! video container whose timestamps stall or go back, a system clock stepped back by NTP, two
//! frames within one microsecond — because receivers take time standing still or going back
//! as a restarted source.

use kamen_protocol::ClockNote;

/// Keeps a source's times strictly increasing: a repeat or a step back becomes the previous
/// time + 1 µs.
#[derive(Debug, Default)]
pub struct StrictClock {
    last: Option<u64>,
}

impl StrictClock {
    /// The time to stamp for a frame captured at `t_us`, and whether it had to be moved.
    pub fn stamp(&mut self, t_us: u64) -> (u64, Option<ClockNote>) {
        let (t, note) = match self.last {
            Some(last) if t_us <= last => (last + 1, Some(ClockNote::Nudged)),
            _ => (t_us, None),
        };
        self.last = Some(t);
        (t, note)
    }
}

/// A video's frame times from its container, while they increase; the frame rate's otherwise.
#[derive(Debug)]
pub struct ContainerClock {
    interval_us: u64,
    /// The container's time of the first frame, ms (streams may start above zero).
    first_ms: Option<f64>,
    last_us: Option<u64>,
}

impl ContainerClock {
    pub fn new(fps: f64) -> ContainerClock {
        ContainerClock {
            interval_us: (1e6 / fps) as u64,
            first_ms: None,
            last_us: None,
        }
    }

    /// The frame interval from the frame rate, µs.
    pub fn interval_us(&self) -> u64 {
        self.interval_us
    }

    /// The next frame's offset from the first frame (µs), given the container's position of
    /// that frame (`CAP_PROP_POS_MSEC`), and whether the frame rate had to stand in for it.
    pub fn next(&mut self, pos_ms: f64) -> (u64, Option<ClockNote>) {
        let sane = pos_ms.is_finite() && pos_ms >= 0.0;
        let first = *self.first_ms.get_or_insert(if sane { pos_ms } else { 0.0 });
        let container_us = sane.then(|| ((pos_ms - first) * 1e3).max(0.0) as u64);
        let (t, note) = match (self.last_us, container_us) {
            (None, Some(t)) => (t, None),
            (Some(last), Some(t)) if t > last => (t, None),
            (None, None) => (0, Some(ClockNote::FrameRate)),
            (Some(last), _) => (last + self.interval_us.max(1), Some(ClockNote::FrameRate)),
        };
        self.last_us = Some(t);
        (t, note)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn repeats_and_steps_back_move_forward_by_one_microsecond() {
        let mut clock = StrictClock::default();
        assert_eq!(clock.stamp(100), (100, None));
        assert_eq!(clock.stamp(100), (101, Some(ClockNote::Nudged)));
        assert_eq!(clock.stamp(50), (102, Some(ClockNote::Nudged)));
        assert_eq!(clock.stamp(200), (200, None));
    }

    #[test]
    fn a_stalled_or_broken_container_clock_gives_way_to_the_frame_rate() {
        let mut clock = ContainerClock::new(25.0);
        // A stream starting at 1 s: the first frame is time 0.
        assert_eq!(clock.next(1000.0), (0, None));
        assert_eq!(clock.next(1040.0), (40_000, None));
        // The container repeats its timestamp, then goes back, then gives none.
        assert_eq!(clock.next(1040.0), (80_000, Some(ClockNote::FrameRate)));
        assert_eq!(clock.next(1000.0), (120_000, Some(ClockNote::FrameRate)));
        assert_eq!(clock.next(f64::NAN), (160_000, Some(ClockNote::FrameRate)));
        // Back to sane timestamps ahead of the fallback.
        assert_eq!(clock.next(1200.0), (200_000, None));
        assert_eq!(clock.next(1240.0), (240_000, None));
    }
}
