//! How long work reports itself: a [`Progress`] is passed into every stage that loops, and
//! the caller decides what a report becomes — the command line draws indicatif bars, a
//! service would update a job record, a test counts or ignores. Nothing in this crate writes
//! to a terminal.

/// Where a stage's progress goes.
pub trait Progress: Sync {
    /// Starts a unit of work of `len` steps (0 when not known), named `what` ("epochs").
    fn bar(&self, len: u64, what: &str) -> Box<dyn ProgressBar>;

    /// Whether the caller wants the work to stop. Training stages ask after each checkpoint
    /// (keypoint, CycleGAN and BC epochs) and then end with [`Stopped`]; their run folders are
    /// whole, so running again resumes them. A service cancels a job this way; tests stop a
    /// run mid-stage to check that it resumes.
    fn stop_requested(&self) -> bool {
        false
    }
}

/// The error of work stopped because [`Progress::stop_requested`] said so.
#[derive(Debug, Clone, Copy)]
pub struct Stopped;

impl std::fmt::Display for Stopped {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("stopped on request after a checkpoint; running again resumes")
    }
}

impl std::error::Error for Stopped {}

/// At a checkpoint: an error ([`Stopped`]) if the caller asked to stop.
pub fn stop_point(progress: &dyn Progress) -> anyhow::Result<()> {
    if progress.stop_requested() {
        return Err(Stopped.into());
    }
    Ok(())
}

/// One unit of work under way.
pub trait ProgressBar: Send + Sync {
    fn inc(&self, steps: u64);
    fn set_position(&self, steps: u64);
    /// The number of steps, once known.
    fn set_length(&self, len: u64);
    /// A short status shown beside the count ("loss 0.0123").
    fn set_detail(&self, detail: String);
    /// The work is over (successfully or not); the bar goes away.
    fn finish(&self);
}

/// Progress nobody watches: tests, and callers that only want the result.
#[derive(Debug, Clone, Copy, Default)]
pub struct NoProgress;

impl Progress for NoProgress {
    fn bar(&self, _len: u64, _what: &str) -> Box<dyn ProgressBar> {
        Box::new(NoProgress)
    }
}

impl ProgressBar for NoProgress {
    fn inc(&self, _steps: u64) {}
    fn set_position(&self, _steps: u64) {}
    fn set_length(&self, _len: u64) {}
    fn set_detail(&self, _detail: String) {}
    fn finish(&self) {}
}
