//! Progress of the core's long stages: an indicatif bar when stderr is a terminal, and
//! plain log lines (every 10 %, with the elapsed time) when it is not, so farm and CI
//! logs still show how far a long job got.

use facerig_core::Progress;
use indicatif::{ProgressBar, ProgressStyle};
use std::io::IsTerminal;
use std::sync::Mutex;
use std::time::Instant;

#[derive(Default)]
pub struct Bar {
    state: Mutex<Option<State>>,
}

enum State {
    Terminal(ProgressBar),
    Log { what: String, total: u64, done: u64, next_percent: u64, started: Instant },
}

impl Bar {
    /// A line of log above the bar (or on stderr when there is none).
    pub fn println(&self, line: &str) {
        match self.state.lock().unwrap().as_ref() {
            Some(State::Terminal(b)) => b.println(line),
            _ => eprintln!("{line}"),
        }
    }
}

impl Progress for Bar {
    fn start(&self, what: &str, total: u64) {
        let state = if std::io::stderr().is_terminal() {
            let bar = ProgressBar::new(total);
            bar.set_style(
                ProgressStyle::with_template("{msg:24} [{bar:32}] {pos}/{len} {elapsed_precise} (eta {eta})")
                    .unwrap()
                    .progress_chars("=> "),
            );
            bar.set_message(what.to_owned());
            State::Terminal(bar)
        } else {
            State::Log { what: what.to_owned(), total, done: 0, next_percent: 10, started: Instant::now() }
        };
        *self.state.lock().unwrap() = Some(state);
    }

    fn advance(&self, n: u64) {
        match self.state.lock().unwrap().as_mut() {
            Some(State::Terminal(b)) => b.inc(n),
            Some(State::Log { what, total, done, next_percent, started }) => {
                *done += n;
                if *total > 0 && *done * 100 >= *next_percent * *total {
                    eprintln!("{what}: {done}/{total} ({:.0} s)", started.elapsed().as_secs_f64());
                    *next_percent = *done * 100 / *total / 10 * 10 + 10;
                }
            }
            None => {}
        }
    }

    fn finish(&self) {
        if let Some(State::Terminal(b)) = self.state.lock().unwrap().take() {
            b.finish_and_clear();
        }
    }
}
