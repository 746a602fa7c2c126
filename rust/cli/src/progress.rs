//! indicatif progress bars for the core's [`Progress`] reports. Bars draw on stderr
//! only when it is a terminal, so logs and pipes stay clean.

use facerig_core::Progress;
use indicatif::{ProgressBar, ProgressStyle};
use std::sync::Mutex;

#[derive(Default)]
pub struct Bar {
    bar: Mutex<Option<ProgressBar>>,
}

impl Progress for Bar {
    fn start(&self, what: &str, total: u64) {
        let bar = ProgressBar::new(total);
        bar.set_style(
            ProgressStyle::with_template("{msg:24} [{bar:32}] {pos}/{len} {elapsed_precise} (eta {eta})")
                .unwrap()
                .progress_chars("=> "),
        );
        bar.set_message(what.to_owned());
        *self.bar.lock().unwrap() = Some(bar);
    }

    fn advance(&self, n: u64) {
        if let Some(b) = self.bar.lock().unwrap().as_ref() {
            b.inc(n);
        }
    }

    fn finish(&self) {
        if let Some(b) = self.bar.lock().unwrap().take() {
            b.finish_and_clear();
        }
    }
}
