//! The library's progress reports as indicatif bars on stderr; hidden under `--quiet` and when
//! stderr is not a terminal (indicatif draws nothing there), so logs and pipes stay clean.

use indicatif::{ProgressBar, ProgressStyle};
use watchlearn_pipeline::progress::{Progress, ProgressBar as Bar};

/// Terminal progress: one bar per unit of work.
#[derive(Debug, Clone, Copy)]
pub struct Bars {
    pub quiet: bool,
}

impl Progress for Bars {
    fn bar(&self, len: u64, what: &str) -> Box<dyn Bar> {
        if self.quiet {
            return Box::new(Drawn(ProgressBar::hidden()));
        }
        let bar = ProgressBar::new(len);
        bar.set_style(
            ProgressStyle::with_template(
                "{msg:>10} [{bar:30}] {pos}/{len} {per_sec} eta {eta} {prefix}",
            )
            .expect("static template is valid")
            .progress_chars("=> "),
        );
        bar.set_message(what.to_string());
        Box::new(Drawn(bar))
    }
}

struct Drawn(ProgressBar);

impl Bar for Drawn {
    fn inc(&self, steps: u64) {
        self.0.inc(steps);
    }
    fn set_position(&self, steps: u64) {
        self.0.set_position(steps);
    }
    fn set_length(&self, len: u64) {
        self.0.set_length(len);
    }
    fn set_detail(&self, detail: String) {
        self.0.set_prefix(detail);
    }
    fn finish(&self) {
        self.0.finish_and_clear();
    }
}
