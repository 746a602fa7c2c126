//! `prepare` called from rayon work while the preparation is still being made must not
//! wait on itself. `generate` runs it in a join, so a batch's subjects call it from the
//! pool's workers, and a worker that waits inside the making takes queued work, maybe
//! another subject's `prepare`. When the making held the process' lock, that worker waited
//! for its own lock: a batch of two subjects hung in CI.
//!
//! One round catches that about one time in two (it depends on which worker takes the
//! second call), and a process makes the preparation once, so the test runs eight rounds,
//! each in a process of its own.

use facerig_core::{LoadOptions, Silent, Template};
use std::io::Read;
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

const ROUNDS: usize = 8;
/// A round takes about a second; one that waits on itself never ends.
const ROUND_LIMIT: Duration = Duration::from_secs(30);

#[test]
fn prepare_from_the_pool_while_it_is_being_made_finishes() {
    let me = std::env::current_exe().expect("test binary");
    for round in 1..=ROUNDS {
        let mut child = Command::new(&me).args(["--ignored", "--exact", "one_round", "--test-threads=1"])
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("round process");
        let started = Instant::now();
        let status = loop {
            if let Some(status) = child.try_wait().expect("round status") {
                break status;
            }
            if started.elapsed() > ROUND_LIMIT {
                child.kill().ok();
                child.wait().ok();
                panic!("round {round} of {ROUNDS}: the prepare calls did not finish in {ROUND_LIMIT:?}: a worker is waiting on itself");
            }
            std::thread::sleep(Duration::from_millis(50));
        };
        let mut stderr = String::new();
        child.stderr.take().expect("piped").read_to_string(&mut stderr).ok();
        assert!(status.success(), "round {round} of {ROUNDS} failed ({status}):\n{stderr}");
    }
}

/// Calls `prepare` from a 2-thread pool, one call after another while the first makes the
/// preparation (run by the test above, in a process of its own).
#[test]
#[ignore = "one round of prepare_from_the_pool_while_it_is_being_made_finishes, which runs it"]
fn one_round() {
    let template: &'static Template = Box::leak(Box::new(Template::load(&LoadOptions::default(), &Silent).expect("ICT-FaceKit template")));
    let calls = 8;
    let (done, finished) = mpsc::channel();
    // From outside the pool, so that the calls queue in its injector, which a worker
    // waiting inside a join reads once it has nothing of its own to run.
    let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().expect("pool");
    for _ in 0..calls {
        let done = done.clone();
        pool.spawn(move || done.send(facerig_assembly::prepare(template).map_err(|e| e.to_string())).expect("test alive"));
        std::thread::sleep(Duration::from_millis(40));
    }
    for _ in 0..calls {
        finished.recv().expect("a call").expect("prepare");
    }
}
