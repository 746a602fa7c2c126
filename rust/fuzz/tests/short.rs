//! The CI share of the fuzzing: every reader gets a few seconds of mutated inputs (a
//! fresh seed per day, so CI covers new inputs over time) and replays every kept
//! regression input under corpus/<target>/. A panic fails the test with the input's
//! index and seed, which `facerig-fuzz` re-derives. (Aborts and hangs are the
//! supervisor's: `facerig-fuzz run`.)

use facerig_fuzz::{corpus, corpus_dir, exec, quiet_panics, run, targets};
use std::time::{Duration, Instant};

fn seconds() -> f64 {
    std::env::var("FACERIG_FUZZ_SECONDS").ok().and_then(|s| s.parse().ok()).unwrap_or(2.0)
}

#[test]
fn every_reader_survives_a_short_fuzz_run_and_its_regressions() {
    quiet_panics();
    let day = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_secs() / 86_400;
    let mut failures = Vec::new();
    for t in targets() {
        let c = corpus(&t);
        // The seeds do not panic, and most are valid input for the reader (else the
        // mutations start from nothing); grayscale images are seeds the albedo check refuses.
        let seeds = (t.seeds)();
        let accepted = seeds.iter().filter(|s| exec(&t, s) == Ok(true)).count();
        if accepted * 2 < seeds.len() {
            failures.push(format!("{}: only {accepted} of {} seeds accepted", t.name, seeds.len()));
        }
        // The kept regressions: no panic (most are refused, some accepted).
        if let Ok(rd) = std::fs::read_dir(corpus_dir(t.name)) {
            for f in rd.filter_map(|e| e.ok()).map(|e| e.path()) {
                if let Err(msg) = exec(&t, &std::fs::read(&f).unwrap()) {
                    failures.push(format!("{}: regression {} panics: {msg}", t.name, f.display()));
                }
            }
        }
        let deadline = Instant::now() + Duration::from_secs_f64(seconds());
        let s = run(&t, &c, day, 0, u64::MAX / 2, Some(deadline), |_, _, _| {}, |_| {});
        eprintln!("{}: {} execs in {:.1} s ({:.0}/s), {} accepted, seed {day}", t.name, s.execs, s.seconds, s.execs as f64 / s.seconds, s.accepted);
        for (i, msg) in s.crashes {
            failures.push(format!("{}: input {i} of seed {day} panics: {msg} (facerig-fuzz run {} --seed {day} --execs {})", t.name, t.name, i + 1));
        }
    }
    // The panics were silenced for the run; the verdict speaks.
    let _ = std::panic::take_hook();
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
