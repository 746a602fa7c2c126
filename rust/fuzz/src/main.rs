//! facerig-fuzz: the readers' fuzzer (see the library docs).
//!
//! ```text
//! facerig-fuzz list
//! facerig-fuzz run TARGET [--execs N] [--seconds S] [--seed X] [--crashes DIR]   supervisor: a worker process,
//!                                               restarted past an abort or a hang, whose input it saves
//! facerig-fuzz replay TARGET FILE...             run files through a reader (exit 1 on a panic)
//! ```
//! `run` prints one JSON line at the end: target, execs, seconds, execs_per_s, crashes.

use facerig_fuzz::{corpus, exec, input, quiet_panics, run, target, targets, Target};
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// An input running longer than this is a hang.
const HANG: Duration = Duration::from_secs(10);
/// Address-space limit of a worker: an allocation past it (a header's claim believed) aborts.
const MEMORY_LIMIT: u64 = 4 << 30;

fn arg<T: std::str::FromStr>(args: &[String], name: &str) -> Option<T> {
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1)).and_then(|v| v.parse().ok())
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().collect();
    let get = |i: usize| args.get(i).map(String::as_str);
    match get(1) {
        Some("list") => {
            for t in targets() {
                println!("{}", t.name);
            }
            ExitCode::SUCCESS
        }
        Some("replay") => {
            let Some(t) = get(2).and_then(target) else { return usage() };
            quiet_panics();
            let mut bad = 0;
            for f in &args[3..] {
                let b = std::fs::read(f).unwrap_or_default();
                match exec(&t, &b) {
                    Ok(ok) => println!("{f}: {}", if ok { "accepted" } else { "refused" }),
                    Err(msg) => {
                        bad += 1;
                        println!("{f}: PANIC {msg}");
                    }
                }
            }
            if bad > 0 {
                ExitCode::FAILURE
            } else {
                ExitCode::SUCCESS
            }
        }
        Some("worker") => {
            let Some(t) = get(2).and_then(target) else { return usage() };
            worker(&t, &args)
        }
        Some("run") => {
            let Some(t) = get(2).and_then(target) else { return usage() };
            supervise(&t, &args)
        }
        _ => usage(),
    }
}

fn usage() -> ExitCode {
    eprintln!("usage: facerig-fuzz list | run TARGET [--execs N] [--seconds S] [--seed X] [--crashes DIR] | replay TARGET FILE...");
    eprintln!("targets: {}", targets().iter().map(|t| t.name).collect::<Vec<_>>().join(", "));
    ExitCode::from(2)
}

/// Runs `--start`..`--start + --execs` printing `at I` checkpoints, `crash I MSG` for
/// panics (the input saved under `--crashes`), `done EXECS SECONDS CRASHES` at the end.
/// With `--save-each FILE` every input is written there before it runs (to catch the
/// input of an abort).
fn worker(t: &Target, args: &[String]) -> ExitCode {
    quiet_panics();
    #[cfg(unix)]
    // SAFETY: setrlimit with a valid struct.
    unsafe {
        let lim = libc::rlimit { rlim_cur: MEMORY_LIMIT, rlim_max: MEMORY_LIMIT };
        libc::setrlimit(libc::RLIMIT_AS, &lim);
    }
    let seed: u64 = arg(args, "--seed").unwrap_or(1);
    let start: u64 = arg(args, "--start").unwrap_or(0);
    let count: u64 = arg(args, "--execs").unwrap_or(u64::MAX / 2);
    let deadline = arg::<f64>(args, "--seconds").map(|s| Instant::now() + Duration::from_secs_f64(s));
    let crashes: PathBuf = arg(args, "--crashes").unwrap_or_else(|| PathBuf::from("fuzz-crashes"));
    let save_each: Option<PathBuf> = arg(args, "--save-each");
    let c = corpus(t);
    // Watchdog: the exec index must move within HANG.
    let current = Arc::new(AtomicU64::new(start));
    {
        let current = current.clone();
        std::thread::spawn(move || {
            let mut last = (u64::MAX, Instant::now());
            loop {
                std::thread::sleep(Duration::from_millis(500));
                let now = current.load(Ordering::Relaxed);
                if now != last.0 {
                    last = (now, Instant::now());
                } else if last.1.elapsed() > HANG {
                    println!("hang {now}");
                    let _ = std::io::stdout().flush();
                    std::process::abort();
                }
            }
        });
    }
    let out = std::io::stdout();
    let t0 = Instant::now();
    let stats = if let Some(file) = &save_each {
        let mut s = facerig_fuzz::Stats::default();
        for i in start..start + count {
            current.store(i, Ordering::Relaxed);
            let b = input(t, &c, seed, i);
            let _ = std::fs::write(file, &b);
            let _ = std::fs::write(file.with_extension("index"), i.to_string());
            if let Err(msg) = exec(t, &b) {
                save(&crashes, t.name, i, &b, &msg);
                s.crashes.push((i, msg));
            }
            s.execs += 1;
        }
        s
    } else {
        run(
            t,
            &c,
            seed,
            start,
            count,
            deadline,
            |i, b, msg| {
                save(&crashes, t.name, i, b, msg);
                let _ = writeln!(out.lock(), "crash {i} {}", msg.replace('\n', " "));
            },
            |next| {
                current.store(next, Ordering::Relaxed);
                let _ = writeln!(out.lock(), "at {next}");
            },
        )
    };
    let _ = writeln!(out.lock(), "done {} {:.3} {}", stats.execs, t0.elapsed().as_secs_f64(), stats.crashes.len());
    ExitCode::SUCCESS
}

fn save(dir: &Path, target: &str, i: u64, b: &[u8], msg: &str) {
    let _ = std::fs::create_dir_all(dir);
    let _ = std::fs::write(dir.join(format!("{target}-{i}")), b);
    let _ = std::fs::write(dir.join(format!("{target}-{i}.txt")), msg);
}

fn supervise(t: &Target, args: &[String]) -> ExitCode {
    let seed: u64 = arg(args, "--seed").unwrap_or(1);
    let total: u64 = arg(args, "--execs").unwrap_or(10_000_000);
    let seconds: Option<f64> = arg(args, "--seconds");
    let crashes: PathBuf = arg(args, "--crashes").unwrap_or_else(|| PathBuf::from("fuzz-crashes"));
    let exe = std::env::current_exe().expect("own path");
    let t0 = Instant::now();
    let mut next = 0u64;
    let mut execs = 0u64;
    let mut found: Vec<String> = Vec::new();
    while next < total {
        let left = seconds.map(|s| s - t0.elapsed().as_secs_f64());
        if left.is_some_and(|l| l <= 0.0) {
            break;
        }
        let mut cmd = Command::new(&exe);
        cmd.args(["worker", t.name, "--seed", &seed.to_string(), "--start", &next.to_string(), "--execs", &(total - next).to_string()]);
        cmd.args(["--crashes", &crashes.display().to_string()]);
        if let Some(l) = left {
            cmd.args(["--seconds", &l.to_string()]);
        }
        let begun = next;
        let mut child = cmd.stdout(Stdio::piped()).spawn().expect("worker starts");
        let mut checkpoint = next;
        let mut finished = false;
        for line in BufReader::new(child.stdout.take().unwrap()).lines().map_while(Result::ok) {
            let mut w = line.splitn(3, ' ');
            match (w.next(), w.next(), w.next()) {
                (Some("at"), Some(i), _) => checkpoint = i.parse().unwrap_or(checkpoint),
                (Some("crash"), Some(i), msg) => found.push(format!("{}-{i}: panic: {}", t.name, msg.unwrap_or(""))),
                (Some("done"), Some(n), _) => {
                    execs += n.parse::<u64>().unwrap_or(0);
                    finished = true;
                }
                _ => {}
            }
        }
        let status = child.wait().expect("worker waited");
        if finished && status.success() {
            break;
        }
        // An abort or a hang between `checkpoint` and the next 4096: find its input.
        execs += checkpoint - begun;
        let pending = crashes.join(format!("{}-pending", t.name));
        let _ = std::fs::create_dir_all(&crashes);
        let status2 = Command::new(&exe)
            .args(["worker", t.name, "--seed", &seed.to_string(), "--start", &checkpoint.to_string(), "--execs", "4096"])
            .args(["--crashes", &crashes.display().to_string(), "--save-each", &pending.display().to_string()])
            .stdout(Stdio::null())
            .status()
            .expect("worker starts");
        let at: u64 = std::fs::read_to_string(pending.with_extension("index")).ok().and_then(|s| s.parse().ok()).unwrap_or(checkpoint);
        if status2.success() {
            // Not reproduced alone (e.g. memory use across inputs): note it and go on.
            found.push(format!("{}: worker died ({status}) after {checkpoint}, not reproduced", t.name));
            next = checkpoint + 4096;
        } else {
            let name = format!("{}-{at}", t.name);
            let _ = std::fs::rename(&pending, crashes.join(&name));
            let _ = std::fs::write(crashes.join(format!("{name}.txt")), format!("abort or hang: {status2}"));
            found.push(format!("{name}: abort or hang ({status2})"));
            next = at + 1;
        }
        execs += next.saturating_sub(checkpoint);
    }
    let secs = t0.elapsed().as_secs_f64();
    println!(
        "{}",
        serde_json::json!({
            "target": t.name, "seed": seed, "execs": execs, "seconds": (secs * 10.0).round() / 10.0,
            "execs_per_s": (execs as f64 / secs).round(), "crashes": found,
        })
    );
    if found.is_empty() {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    }
}
