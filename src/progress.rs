//! Progress reports and cooperative cancellation for long calls.
//!
//! A [`Progress`] carries an optional observer `f(stage, done, total) ->
//! keep_going`. Passes call [`Progress::tick`] as they advance, from
//! whichever thread of the pool does the work; the observer is called
//! under a lock, so never twice at once, and `done` never decreases
//! within a stage. When the observer returns `false` the work is
//! *cancelled*: every pass checks [`Progress::cancelled`] between frames,
//! skips the rest cheaply, and the call returns its `Cancelled` error
//! instead of a result.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;

/// The observer: `(stage, done, total)`, returning `false` to cancel.
pub type Observer<'a> = &'a (dyn Fn(&str, usize, usize) -> bool + Sync);

/// Progress of one long call (see the module docs).
pub struct Progress<'a> {
    observer: Option<Observer<'a>>,
    cancelled: AtomicBool,
    /// Steps done in the current stage; the lock also serialises the
    /// observer's calls.
    done: Mutex<usize>,
}

impl<'a> Progress<'a> {
    /// No observer: nothing is reported and nothing cancels.
    pub fn none() -> Progress<'static> {
        Progress {
            observer: None,
            cancelled: AtomicBool::new(false),
            done: Mutex::new(0),
        }
    }

    /// Reports to `observer`.
    pub fn new(observer: Observer<'a>) -> Progress<'a> {
        Progress {
            observer: Some(observer),
            cancelled: AtomicBool::new(false),
            done: Mutex::new(0),
        }
    }

    /// Starts `stage` of `total` steps (reported at 0).
    pub fn begin(&self, stage: &str, total: usize) {
        self.step(stage, total, |_| 0);
    }

    /// One more step of `stage` done (from any thread).
    pub fn tick(&self, stage: &str, total: usize) {
        self.step(stage, total, |d| (d + 1).min(total));
    }

    /// Ends `stage` (reported at `total`).
    pub fn end(&self, stage: &str, total: usize) {
        self.step(stage, total, |_| total);
    }

    fn step(&self, stage: &str, total: usize, next: impl FnOnce(usize) -> usize) {
        let Some(f) = self.observer else { return };
        let mut done = self.done.lock().unwrap_or_else(|e| e.into_inner());
        *done = next(*done);
        if !self.cancelled() && !f(stage, *done, total) {
            self.cancelled.store(true, Ordering::Relaxed);
        }
    }

    /// True once the observer asked to stop.
    pub fn cancelled(&self) -> bool {
        self.cancelled.load(Ordering::Relaxed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reports_from_any_thread_one_at_a_time_and_cancels_when_asked() {
        let seen = Mutex::new(Vec::new());
        let f = |s: &str, d: usize, t: usize| {
            seen.lock().unwrap().push((s.to_string(), d, t));
            d < 2
        };
        let p = Progress::new(&f);
        p.begin("a", 3);
        std::thread::scope(|s| {
            s.spawn(|| p.tick("a", 3)); // from another thread
        });
        assert!(!p.cancelled());
        p.tick("a", 3); // done = 2: the observer says stop
        assert!(p.cancelled());
        p.end("a", 3); // no more reports once cancelled
        let a = |d| ("a".to_string(), d, 3);
        assert_eq!(*seen.lock().unwrap(), vec![a(0), a(1), a(2)]);
        let quiet = Progress::none();
        quiet.tick("b", 1);
        assert!(!quiet.cancelled());
    }
}
