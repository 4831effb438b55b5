//! Per-thread buffers reused from particle to particle (no allocation per
//! particle on the build's fast paths).

use std::cell::RefCell;
use std::thread::LocalKey;

/// Run `f` on this thread's buffers in `key`; on re-entry (not reached: the
/// per-particle solvers do not call themselves) on fresh ones, never a panic.
pub fn with<S: Default + 'static, R>(
    key: &'static LocalKey<RefCell<S>>,
    f: impl FnOnce(&mut S) -> R,
) -> R {
    key.with(|cell| match cell.try_borrow_mut() {
        Ok(mut scratch) => f(&mut scratch),
        Err(_) => f(&mut S::default()),
    })
}
