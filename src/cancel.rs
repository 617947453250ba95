//! Cooperative cancellation of long computations (fits, model rebuilds, evaluations).
//!
//! A [`Cancel`] is a shared flag: whoever started the work may set it ([`Cancel::cancel`]),
//! the work looks at it ([`Cancel::check`]) at its natural boundaries (per condition, per
//! output, per optimiser evaluation, per test trajectory, per calibration candidate) and
//! returns [`Cancelled`]. A check is one atomic load; none sits inside a numeric inner loop,
//! so a cancelled computation ends at its next boundary, not at once.
//!
//! Deserialisation cannot take an argument (`serde`'s `TryFrom` conversions rebuild each
//! condition's factors), so a model read runs inside [`Cancel::scope`], which makes the token
//! [`current`] on the reading thread for its duration.

use std::cell::RefCell;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// A cancellation flag shared by a computation and whoever may stop it; cheap to clone.
#[derive(Debug, Clone, Default)]
pub struct Cancel(Arc<AtomicBool>);

/// The computation was cancelled before it finished; nothing it made is kept.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("cancelled")]
pub struct Cancelled;

impl Cancel {
    /// A token nobody has cancelled yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Asks the computation to stop at its next boundary.
    pub fn cancel(&self) {
        self.0.store(true, Ordering::Relaxed);
    }

    pub fn is_cancelled(&self) -> bool {
        self.0.load(Ordering::Relaxed)
    }

    /// `Err(Cancelled)` once [`Cancel::cancel`] has been called.
    pub fn check(&self) -> Result<(), Cancelled> {
        if self.is_cancelled() {
            Err(Cancelled)
        } else {
            Ok(())
        }
    }

    /// A guard that cancels this token when it is dropped: held by an async request, so that
    /// a request dropped by its timeout or by its client going away stops its blocking work.
    pub fn cancel_on_drop(&self) -> CancelOnDrop {
        CancelOnDrop(self.clone())
    }

    /// Runs `work` with this token as [`current`] on this thread.
    pub fn scope<T>(&self, work: impl FnOnce() -> T) -> T {
        struct Restore(Option<Cancel>);
        impl Drop for Restore {
            fn drop(&mut self) {
                CURRENT.with(|c| *c.borrow_mut() = self.0.take());
            }
        }
        let _restore = Restore(CURRENT.with(|c| c.borrow_mut().replace(self.clone())));
        work()
    }
}

/// Cancels its token when dropped ([`Cancel::cancel_on_drop`]).
#[derive(Debug)]
pub struct CancelOnDrop(Cancel);

impl Drop for CancelOnDrop {
    fn drop(&mut self) {
        self.0.cancel();
    }
}

thread_local! {
    static CURRENT: RefCell<Option<Cancel>> = const { RefCell::new(None) };
}

/// The token of the innermost [`Cancel::scope`] on this thread, or one never cancelled.
pub fn current() -> Cancel {
    CURRENT.with(|c| c.borrow().clone()).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_token_is_cancelled_by_any_clone_and_by_a_dropped_guard() {
        let cancel = Cancel::new();
        assert_eq!(cancel.check(), Ok(()));
        let guard = cancel.clone().cancel_on_drop();
        assert!(!cancel.is_cancelled());
        drop(guard);
        assert_eq!(cancel.check(), Err(Cancelled));
    }

    #[test]
    fn the_scoped_token_is_current_only_inside_its_scope_and_only_on_its_thread() {
        let cancel = Cancel::new();
        cancel.cancel();
        assert!(!current().is_cancelled());
        cancel.scope(|| {
            assert!(current().is_cancelled());
            let other = std::thread::spawn(|| current().is_cancelled());
            assert!(!other.join().expect("thread"));
            Cancel::new().scope(|| assert!(!current().is_cancelled()));
            assert!(current().is_cancelled());
        });
        assert!(!current().is_cancelled());
    }
}
