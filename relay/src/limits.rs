//! Connection counting (overall and per address) and the publishers' rate cap.

use std::collections::HashMap;
use std::net::IpAddr;
use std::sync::{Arc, Mutex};

use tokio::time::Instant;

/// Counts open TCP connections. Loopback peers are exempt from the per-address limit (they are
/// this machine's own programs, which the overall limit still bounds).
#[derive(Debug)]
pub struct ConnectionLimiter {
    max_total: usize,
    max_per_ip: usize,
    open: Mutex<Open>,
}

#[derive(Debug, Default)]
struct Open {
    total: usize,
    per_ip: HashMap<IpAddr, usize>,
}

/// Why a connection was not admitted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    Total,
    PerIp,
}

/// One admitted connection; dropping it frees the slot. Shared by the HTTP connection and the
/// websocket it may become.
#[derive(Debug)]
pub struct ConnectionPermit {
    limiter: Arc<ConnectionLimiter>,
    ip: IpAddr,
}

impl ConnectionLimiter {
    pub fn new(max_total: usize, max_per_ip: usize) -> Arc<Self> {
        Arc::new(ConnectionLimiter {
            max_total,
            max_per_ip,
            open: Mutex::default(),
        })
    }

    pub fn try_acquire(self: &Arc<Self>, ip: IpAddr) -> Result<ConnectionPermit, Refusal> {
        let ip = ip.to_canonical();
        let mut open = self.open.lock().expect("limiter lock");
        if open.total >= self.max_total {
            return Err(Refusal::Total);
        }
        if !ip.is_loopback() {
            // Checked before inserting: a refused address must leave no entry behind (with
            // `--max-connections-per-ip 0` every address is refused).
            if open.per_ip.get(&ip).copied().unwrap_or(0) >= self.max_per_ip {
                return Err(Refusal::PerIp);
            }
            *open.per_ip.entry(ip).or_default() += 1;
        }
        open.total += 1;
        Ok(ConnectionPermit {
            limiter: self.clone(),
            ip,
        })
    }

    pub fn open_connections(&self) -> usize {
        self.open.lock().expect("limiter lock").total
    }
}

impl Drop for ConnectionPermit {
    fn drop(&mut self) {
        let mut open = self.limiter.open.lock().expect("limiter lock");
        open.total -= 1;
        if !self.ip.is_loopback()
            && let Some(n) = open.per_ip.get_mut(&self.ip)
        {
            *n -= 1;
            if *n == 0 {
                open.per_ip.remove(&self.ip);
            }
        }
    }
}

/// Token bucket: `rate` messages per second on average, bursts of a quarter second's worth.
#[derive(Debug)]
pub struct RateLimiter {
    rate: f64,
    burst: f64,
    tokens: f64,
    last: Instant,
}

impl RateLimiter {
    pub fn new(rate_per_second: u32) -> Self {
        let rate = f64::from(rate_per_second);
        let burst = (rate / 4.0).max(1.0);
        RateLimiter {
            rate,
            burst,
            tokens: burst,
            last: Instant::now(),
        }
    }

    /// Takes one token if there is one.
    pub fn try_take(&mut self) -> bool {
        self.try_take_at(Instant::now())
    }

    fn try_take_at(&mut self, now: Instant) -> bool {
        let elapsed = now.saturating_duration_since(self.last);
        self.last = now;
        self.tokens = (self.tokens + elapsed.as_secs_f64() * self.rate).min(self.burst);
        if self.tokens >= 1.0 {
            self.tokens -= 1.0;
            true
        } else {
            false
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tokio::time::Duration;

    #[test]
    fn limits_total_and_per_address_but_not_loopback() {
        let limiter = ConnectionLimiter::new(3, 2);
        let lan: IpAddr = "192.168.1.7".parse().unwrap();
        let other: IpAddr = "192.168.1.8".parse().unwrap();
        let a = limiter.try_acquire(lan).unwrap();
        let _b = limiter.try_acquire(lan).unwrap();
        assert_eq!(limiter.try_acquire(lan).unwrap_err(), Refusal::PerIp);
        // The IPv4-mapped IPv6 form is the same peer.
        let mapped: IpAddr = "::ffff:192.168.1.7".parse().unwrap();
        assert_eq!(limiter.try_acquire(mapped).unwrap_err(), Refusal::PerIp);
        let _c = limiter.try_acquire(other).unwrap();
        drop(a);
        let _d = limiter.try_acquire(lan).unwrap();
        assert_eq!(limiter.try_acquire(other).unwrap_err(), Refusal::Total);
        assert_eq!(limiter.open_connections(), 3);

        let limiter = ConnectionLimiter::new(10, 1);
        let local: Vec<_> = (0..10)
            .map(|_| limiter.try_acquire("127.0.0.1".parse().unwrap()).unwrap())
            .collect();
        assert_eq!(
            limiter.try_acquire("::1".parse().unwrap()).unwrap_err(),
            Refusal::Total
        );
        drop(local);
        assert_eq!(limiter.open_connections(), 0);
    }

    #[test]
    fn refused_addresses_leave_no_entry() {
        // 0 per address: only this machine's own programs may connect.
        let limiter = ConnectionLimiter::new(10, 0);
        for last in 1..=200u8 {
            let ip = IpAddr::from([10, 0, 0, last]);
            assert_eq!(limiter.try_acquire(ip).unwrap_err(), Refusal::PerIp);
        }
        assert!(limiter.open.lock().unwrap().per_ip.is_empty());
        let _local = limiter.try_acquire("127.0.0.1".parse().unwrap()).unwrap();

        let limiter = ConnectionLimiter::new(10, 1);
        let lan: IpAddr = "192.168.1.7".parse().unwrap();
        let held = limiter.try_acquire(lan).unwrap();
        assert!(limiter.try_acquire(lan).is_err());
        drop(held);
        assert!(limiter.open.lock().unwrap().per_ip.is_empty());
    }

    #[test]
    fn rate_limiter_allows_the_rate_and_a_short_burst() {
        let mut bucket = RateLimiter::new(240);
        let t0 = bucket.last;
        let burst = (0..100).filter(|_| bucket.try_take_at(t0)).count();
        assert_eq!(burst, 60);
        // Over 10 s at 1000 attempts per second, 240 per second get through.
        let passed = (1..=10_000)
            .filter(|i| bucket.try_take_at(t0 + Duration::from_millis(*i)))
            .count();
        assert!((2395..=2405).contains(&passed), "{passed}");
    }
}
