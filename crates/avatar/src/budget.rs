//! One memory budget per avatar file: every decoded accessor, derived vertex array, morph target,
//! decoded image and GPU-side copy is charged before it is allocated, so a small hostile file
//! (a sparse accessor with no data shared by many primitives, a "PNG bomb") is refused with a
//! line naming what was too big instead of taking the page down.

use crate::LoadError;

/// How much one avatar may take, by default: far above any real avatar (VALID's 65-morph heads
/// take ~60 MiB), far below what a browser tab survives.
pub const DEFAULT_BUDGET_BYTES: u64 = 512 << 20;

/// Options of [`crate::Avatar::load_with`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LoadOptions {
    /// Most bytes the decoded avatar may take (CPU arrays, images and their GPU copies).
    pub budget_bytes: u64,
}

impl Default for LoadOptions {
    fn default() -> Self {
        LoadOptions {
            budget_bytes: DEFAULT_BUDGET_BYTES,
        }
    }
}

pub(crate) struct Budget {
    limit: u64,
    used: u64,
}

/// Bytes as the budget's error message shows them.
fn mib(bytes: u64) -> String {
    let mib = bytes as f64 / (1u64 << 20) as f64;
    if mib >= 10.0 {
        format!("{mib:.0} MiB")
    } else {
        format!("{mib:.1} MiB")
    }
}

impl Budget {
    pub fn new(limit: u64) -> Budget {
        Budget { limit, used: 0 }
    }

    /// Takes `bytes` from the budget for `what` (named in the error), or fails without taking.
    pub fn charge(&mut self, bytes: u64, what: impl FnOnce() -> String) -> Result<(), LoadError> {
        match self.used.checked_add(bytes) {
            Some(total) if total <= self.limit => {
                self.used = total;
                Ok(())
            }
            _ => Err(LoadError::TooBig(format!(
                "{} ({}) would take it past its memory budget of {} ({} already used)",
                what(),
                mib(bytes),
                mib(self.limit),
                mib(self.used)
            ))),
        }
    }

    /// Charges `count` values of `T`.
    pub fn charge_array<T>(
        &mut self,
        count: usize,
        what: impl FnOnce() -> String,
    ) -> Result<(), LoadError> {
        let bytes = (count as u64).saturating_mul(std::mem::size_of::<T>() as u64);
        self.charge(bytes, what)
    }

    /// Gives back what a temporary array took once it is freed.
    pub fn refund(&mut self, bytes: u64) {
        self.used = self.used.saturating_sub(bytes);
    }

    #[cfg(test)]
    pub fn used(&self) -> u64 {
        self.used
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn charges_add_up_and_a_refusal_takes_nothing() {
        let mut budget = Budget::new(100);
        budget.charge(60, || "a".into()).unwrap();
        let err = budget.charge(41, || "image 3 (64x64)".into()).unwrap_err();
        assert_eq!(budget.used(), 60);
        let text = err.to_string();
        assert!(text.contains("image 3 (64x64)"), "{text}");
        assert!(!text.contains('\n'), "{text}");
        budget.charge(40, || "b".into()).unwrap();
        assert_eq!(budget.used(), 100);
        assert!(
            budget
                .charge_array::<u64>(usize::MAX, || "c".into())
                .is_err()
        );
    }
}
