//! Tests of the output transactions, including processes killed (SIGKILL, SIGTERM) at
//! chosen points and at random points of a commit.

use super::*;
use std::process::{Child, Command, Stdio};

const FILES: usize = 40;

fn temps(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = fs::read_dir(dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(PREFIX))
        .collect();
    v.sort();
    v
}

/// Writes a complete output of generation `gen`: FILES files, each naming it.
fn fill(dir: &Path, gen: u64) {
    fs::create_dir_all(dir.join("sub")).unwrap();
    for i in 0..FILES {
        fs::write(dir.join("sub").join(format!("f{i}.txt")), format!("{gen}\n").repeat(200)).unwrap();
    }
    fs::write(dir.join("report.json"), format!("{{\"gen\": {gen}}}")).unwrap();
}

/// The generation of a complete output at `dir`; panics when it is missing or mixed.
fn generation(dir: &Path) -> u64 {
    let report = fs::read_to_string(dir.join("report.json")).unwrap_or_else(|e| panic!("{}: no report: {e}", dir.display()));
    let gen: u64 = report.trim_start_matches("{\"gen\": ").trim_end_matches('}').parse().unwrap();
    for i in 0..FILES {
        let body = fs::read_to_string(dir.join("sub").join(format!("f{i}.txt"))).unwrap();
        assert_eq!(body, format!("{gen}\n").repeat(200), "{}: file {i} of another generation", dir.display());
    }
    assert_eq!(fs::read_dir(dir.join("sub")).unwrap().count(), FILES, "extra files");
    gen
}

fn umask() -> u32 {
    // SAFETY: umask(2) always succeeds; set it back at once.
    unsafe {
        let m = libc::umask(0o022);
        libc::umask(m);
        m as u32
    }
}

#[test]
fn commit_to_a_new_destination() {
    let root = tempfile::tempdir().unwrap();
    let dest = root.path().join("a/b/out");
    let out = OutputDir::create(&dest, "test").unwrap();
    assert_eq!(out.path().parent().unwrap(), dest.parent().unwrap());
    let name = out.path().file_name().unwrap().to_str().unwrap().to_owned();
    assert!(name.starts_with(".facerig-test-"), "{name}");
    assert_eq!(owner_of(&name), Some(Owner { host: Some(own_host().to_owned()), pid: std::process::id(), start: own_start_time() }));
    fill(out.path(), 1);
    assert_eq!(out.commit().unwrap(), dest);
    assert_eq!(generation(&dest), 1);
    assert!(temps(&root.path().join("a/b")).is_empty());
}

#[test]
fn commit_replaces_an_existing_folder_by_exchange_and_by_fallback() {
    for exchange in [true, false] {
        let root = tempfile::tempdir().unwrap();
        let dest = root.path().join("out");
        fill(&dest, 1);
        fs::write(dest.join("stray-old-file"), "x").unwrap();
        let out = OutputDir::create(&dest, "test").unwrap();
        fill(out.path(), 2);
        out.swap(exchange).unwrap();
        // what commit does after the swap
        let _ = remove_any(&out.tmp);
        let mut out = out;
        out.committed = true;
        assert_eq!(generation(&dest), 2, "exchange={exchange}");
        assert!(!dest.join("stray-old-file").exists());
        assert!(temps(root.path()).is_empty(), "exchange={exchange}: {:?}", temps(root.path()));
    }
}

#[test]
fn commit_replaces_an_empty_folder() {
    let root = tempfile::tempdir().unwrap();
    let dest = root.path().join("out");
    fs::create_dir(&dest).unwrap();
    let out = OutputDir::create(&dest, "test").unwrap();
    fill(out.path(), 3);
    out.commit().unwrap();
    assert_eq!(generation(&dest), 3);
    assert!(temps(root.path()).is_empty());
}

#[test]
fn dropped_output_leaves_nothing_and_the_old_folder_untouched() {
    let root = tempfile::tempdir().unwrap();
    let dest = root.path().join("out");
    fill(&dest, 1);
    {
        let out = OutputDir::create(&dest, "test").unwrap();
        fill(out.path(), 2);
        let inside = out.path().to_owned();
        assert!(registry().contains(&inside));
        drop(out);
        assert!(!registry().contains(&inside));
    }
    assert_eq!(generation(&dest), 1);
    assert!(temps(root.path()).is_empty());
}

#[test]
fn a_file_destination_is_refused() {
    let root = tempfile::tempdir().unwrap();
    let dest = root.path().join("out");
    fs::write(&dest, "not a folder").unwrap();
    let e = OutputDir::create(&dest, "test").unwrap_err();
    assert!(e.to_string().contains("not a folder"), "{e}");
    assert_eq!(fs::read_to_string(&dest).unwrap(), "not a folder");
    assert!(temps(root.path()).is_empty());
}

#[test]
fn a_symlinked_destination_replaces_its_target() {
    let root = tempfile::tempdir().unwrap();
    let real = root.path().join("real");
    fill(&real, 1);
    let link = root.path().join("link");
    std::os::unix::fs::symlink(&real, &link).unwrap();
    let out = OutputDir::create(&link, "test").unwrap();
    fill(out.path(), 2);
    out.commit().unwrap();
    assert!(fs::symlink_metadata(&link).unwrap().file_type().is_symlink());
    assert_eq!(generation(&real), 2);
}

#[test]
fn modes_follow_the_umask() {
    let mask = umask();
    let root = tempfile::tempdir().unwrap();
    let dest = root.path().join("out");
    let out = OutputDir::create(&dest, "test").unwrap();
    write_atomically(&out.path().join("f.bin"), |w| w.write_all(b"abc")).unwrap();
    out.commit().unwrap();
    use std::os::unix::fs::PermissionsExt;
    let dir_mode = fs::metadata(&dest).unwrap().permissions().mode() & 0o777;
    let file_mode = fs::metadata(dest.join("f.bin")).unwrap().permissions().mode() & 0o777;
    assert_eq!(dir_mode, 0o777 & !mask, "folder mode {dir_mode:o} with umask {mask:o}");
    assert_eq!(file_mode, 0o666 & !mask, "file mode {file_mode:o} with umask {mask:o}");
}

#[test]
fn write_atomically_leaves_nothing_on_error() {
    let root = tempfile::tempdir().unwrap();
    let path = root.path().join("f.txt");
    fs::write(&path, "old").unwrap();
    let e = write_atomically(&path, |w| {
        w.write_all(b"half")?;
        Err(io::Error::other("body failed"))
    })
    .unwrap_err();
    assert_eq!(e.to_string(), "body failed");
    assert_eq!(fs::read_to_string(&path).unwrap(), "old");
    assert!(temps(root.path()).is_empty());
    write_atomically(&path, |w| w.write_all(b"new")).unwrap();
    assert_eq!(fs::read_to_string(&path).unwrap(), "new");
    assert!(temps(root.path()).is_empty());
}

#[test]
fn scratch_is_removed_on_drop() {
    let root = tempfile::tempdir().unwrap();
    let s = Scratch::new_in(root.path(), "work").unwrap();
    fs::write(s.path().join("x"), "y").unwrap();
    let p = s.path().to_owned();
    drop(s);
    assert!(!p.exists());
}

#[test]
fn names_parse_back_to_their_owner() {
    let name = temp_name("texture-nets", "");
    let me = Owner { host: Some(own_host().to_owned()), pid: std::process::id(), start: own_start_time() };
    assert_eq!(owner_of(&name).as_ref(), Some(&me));
    assert_eq!(owner_of(&format!("{name}-old")).as_ref(), Some(&me));
    assert_eq!(owner_of(&format!("{name}-old.dest")).as_ref(), Some(&me));
    assert_eq!(owner_of(&temp_name("write", ".tmp")).as_ref(), Some(&me));
    // A name from before hosts were recorded: the owner without a host.
    assert_eq!(owner_of(".facerig-texture-nets-12-34-ab"), Some(Owner { host: None, pid: 12, start: 34 }));
    assert_eq!(own_host().len(), 16);
    for legacy in [".facerig-generate-AbC12x", ".facerig-old-Q1w2e3", ".facerig-x.tmp", ".facerig-", "facerig-a-1-2-3", ".facerig--1-2-3"] {
        assert_eq!(owner_of(legacy), None, "{legacy}");
    }
    if cfg!(target_os = "linux") {
        assert!(own_start_time() > 0);
    }
}

/// The pid of a process that has exited.
fn dead_pid() -> u32 {
    let mut c = Command::new("true").spawn().unwrap();
    let pid = c.id();
    c.wait().unwrap();
    pid
}

#[test]
fn stale_temporaries_of_dead_processes_are_cleaned_and_live_ones_kept() {
    let root = tempfile::tempdir().unwrap();
    // Live: ours (made first: `create` itself cleans the folder).
    let ours = OutputDir::create(&root.path().join("other"), "test").unwrap();
    let dead = dead_pid();
    let dead_dir = root.path().join(format!(".facerig-generate-{dead}-12345-abc"));
    fs::create_dir(&dead_dir).unwrap();
    fs::write(dead_dir.join("half.usdc"), "x").unwrap();
    let dead_file = root.path().join(format!(".facerig-write-{dead}-12345-1f.tmp"));
    fs::write(&dead_file, "x").unwrap();
    // Our own pid but another start time: a reused pid, so stale too.
    let reused = root.path().join(format!(".facerig-generate-{}-{}-abc", std::process::id(), own_start_time() + 1));
    fs::create_dir(&reused).unwrap();
    // Live: init's (pid 1, its real start time).
    let init = root.path().join(format!(".facerig-generate-1-{}-abc", start_time(1).unwrap_or(0)));
    fs::create_dir(&init).unwrap();
    // Legacy names: a fresh one kept, a two-day-old one removed; an unrelated file kept.
    let fresh_legacy = root.path().join(".facerig-generate-Xy12Zq");
    fs::create_dir(&fresh_legacy).unwrap();
    let old_legacy = root.path().join(".facerig-register-Ab34Cd");
    fs::create_dir(&old_legacy).unwrap();
    let two_days = SystemTime::now() - Duration::from_secs(48 * 3600);
    File::open(&old_legacy).unwrap().set_modified(two_days).unwrap();
    let unrelated = root.path().join(".facerigrc");
    fs::write(&unrelated, "keep").unwrap();
    // Another machine's (a shared file system): its pid means nothing here, so a fresh one
    // is kept even with a pid dead on this machine, and one two days old is removed.
    let other_host = if own_host() == "0123456789abcdef" { "fedcba9876543210" } else { "0123456789abcdef" };
    let foreign = root.path().join(format!(".facerig-generate-{other_host}-{dead}-12345-abc"));
    fs::create_dir(&foreign).unwrap();
    let old_foreign = root.path().join(format!(".facerig-batch-{other_host}-{dead}-12345-abd"));
    fs::create_dir(&old_foreign).unwrap();
    File::open(&old_foreign).unwrap().set_modified(two_days).unwrap();
    // This machine's, with the host recorded: judged by the pid as before.
    let dead_here = root.path().join(format!(".facerig-generate-{}-{dead}-12345-abe", own_host()));
    fs::create_dir(&dead_here).unwrap();

    let mut removed = clean_stale(root.path());
    removed.sort();
    let mut want = vec![dead_dir.clone(), dead_file.clone(), reused.clone(), old_legacy.clone(), old_foreign.clone(), dead_here.clone()];
    want.sort();
    assert_eq!(removed, want);
    assert!(ours.path().exists() && init.exists() && fresh_legacy.exists() && unrelated.exists() && foreign.exists());
}

#[test]
fn a_fallback_replace_killed_between_its_renames_is_repaired() {
    let root = tempfile::tempdir().unwrap();
    let dead = dead_pid();
    let base = format!(".facerig-generate-{dead}-12345-abc");
    // The state after `dest → <tmp>-old`, before `<tmp> → dest`.
    let old = root.path().join(format!("{base}-old"));
    fill(&old, 1);
    fs::write(root.path().join(format!("{base}-old.dest")), "out").unwrap();
    let new = root.path().join(&base);
    fill(&new, 2);
    clean_stale(root.path());
    assert_eq!(generation(&root.path().join("out")), 1);
    assert!(temps(root.path()).is_empty(), "{:?}", temps(root.path()));

    // If the destination is there (the second rename happened), the old one just goes.
    fill(&old, 1);
    fs::write(root.path().join(format!("{base}-old.dest")), "out").unwrap();
    fs::remove_dir_all(root.path().join("out")).unwrap();
    fill(&root.path().join("out"), 2);
    clean_stale(root.path());
    assert_eq!(generation(&root.path().join("out")), 2);
    assert!(temps(root.path()).is_empty(), "{:?}", temps(root.path()));
}

// ---------------------------------------------------------------------------------------
// Killed processes. The child is this test binary running `child_writer`.

fn spawn_child(dest: &Path, env: &[(&str, String)]) -> Child {
    let mut cmd = Command::new(std::env::current_exe().unwrap());
    cmd.args(["fsutil::tests::child_writer", "--exact", "--ignored", "--nocapture", "--test-threads=1"])
        .env("FACERIG_FSUTIL_CHILD_DEST", dest)
        .stdout(Stdio::null())
        .stderr(Stdio::null());
    for (k, v) in env {
        cmd.env(k, v);
    }
    cmd.spawn().unwrap()
}

fn wait_for(marker: &Path) -> String {
    for _ in 0..2000 {
        if let Ok(s) = fs::read_to_string(marker) {
            if !s.is_empty() {
                return s;
            }
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    panic!("{}: the child never got there", marker.display());
}

fn kill(child: &mut Child, sig: libc::c_int) -> std::process::ExitStatus {
    // SAFETY: signalling our own child.
    unsafe { libc::kill(child.id() as libc::pid_t, sig) };
    child.wait().unwrap()
}

/// Run by the parent tests as a separate process: replaces the output at
/// `FACERIG_FSUTIL_CHILD_DEST` with generation 2, 3, … forever (or once, pausing where
/// `FACERIG_FSUTIL_TEST_PAUSE` says).
#[test]
#[ignore = "run as a child process by the kill tests"]
fn child_writer() {
    let Some(dest) = std::env::var_os("FACERIG_FSUTIL_CHILD_DEST") else { return };
    let dest = PathBuf::from(dest);
    if std::env::var_os("FACERIG_FSUTIL_CHILD_SIGNALS").is_some() {
        install_signal_cleanup().unwrap();
    }
    let marker = std::env::var_os("FACERIG_FSUTIL_TEST_MARKER").map(PathBuf::from);
    for gen in 2.. {
        let out = OutputDir::create(&dest, "generate").unwrap();
        if std::env::var("FACERIG_FSUTIL_TEST_PAUSE").is_ok_and(|p| p == "while-writing") {
            fill(out.path(), gen);
            let _scratch_file = write_atomically(&out.path().join("big.bin"), |w| {
                w.write_all(b"partial")?;
                fs::write(marker.as_ref().unwrap(), "while-writing")?;
                loop {
                    std::thread::sleep(Duration::from_secs(1));
                }
            });
        }
        fill(out.path(), gen);
        if std::env::var_os("FACERIG_NO_RENAME_EXCHANGE").is_some() {
            out.swap(false).unwrap();
            let _ = remove_any(&out.tmp);
            let mut out = out;
            out.committed = true;
        } else {
            out.commit().unwrap();
        }
    }
}

#[test]
fn sigkill_at_each_step_of_a_commit_leaves_the_old_or_the_new_output() {
    for (point, fallback) in [("before-swap", false), ("after-exchange", false), ("before-swap", true), ("between-renames", true)] {
        let root = tempfile::tempdir().unwrap();
        let dest = root.path().join("rig");
        fill(&dest, 1);
        let marker = root.path().join("marker");
        let mut env = vec![("FACERIG_FSUTIL_TEST_PAUSE", point.to_owned()), ("FACERIG_FSUTIL_TEST_MARKER", marker.display().to_string())];
        if fallback {
            env.push(("FACERIG_NO_RENAME_EXCHANGE", "1".into()));
        }
        let mut child = spawn_child(&dest, &env);
        assert_eq!(wait_for(&marker), point);
        fs::remove_file(&marker).unwrap();
        kill(&mut child, libc::SIGKILL);
        let at_kill = fs::symlink_metadata(&dest).is_ok();
        // Exchange: never missing. Fallback: missing only between its two renames.
        assert_eq!(at_kill, point != "between-renames", "{point} fallback={fallback}");
        // The next run (any OutputDir made beside it) repairs and cleans.
        clean_stale(root.path());
        let gen = generation(&dest);
        let want = if point == "after-exchange" { 2 } else { 1 };
        assert_eq!(gen, want, "{point} fallback={fallback}");
        let next = OutputDir::create(&dest, "generate").unwrap();
        assert_eq!(temps(root.path()).len(), 1, "{point}: {:?}", temps(root.path()));
        drop(next);
        assert!(temps(root.path()).is_empty());
    }
}

#[test]
fn sigkill_at_random_moments_never_leaves_the_output_missing() {
    use rand::Rng;
    let mut rng = rand::rng();
    let root = tempfile::tempdir().unwrap();
    let dest = root.path().join("rig");
    fill(&dest, 1);
    let mut gens = std::collections::BTreeSet::new();
    for _ in 0..30 {
        let mut child = spawn_child(&dest, &[]);
        std::thread::sleep(Duration::from_micros(rng.random_range(2_000..100_000)));
        kill(&mut child, libc::SIGKILL);
        // Checked before any repair: the exchange leaves no window.
        gens.insert(generation(&dest));
        clean_stale(root.path());
        assert!(temps(root.path()).is_empty(), "{:?}", temps(root.path()));
    }
    // The child did commit in most runs (else the test tested nothing).
    assert!(gens.len() > 1, "{gens:?}");
}

#[test]
fn sigterm_removes_the_temporaries_and_keeps_the_old_output() {
    use std::os::unix::process::ExitStatusExt;
    let root = tempfile::tempdir().unwrap();
    let dest = root.path().join("rig");
    fill(&dest, 1);
    for sig in [libc::SIGTERM, libc::SIGINT] {
        let marker = root.path().join("marker");
        let mut child = spawn_child(
            &dest,
            &[
                ("FACERIG_FSUTIL_CHILD_SIGNALS", "1".into()),
                ("FACERIG_FSUTIL_TEST_PAUSE", "while-writing".into()),
                ("FACERIG_FSUTIL_TEST_MARKER", marker.display().to_string()),
            ],
        );
        wait_for(&marker);
        fs::remove_file(&marker).unwrap();
        assert_eq!(temps(root.path()).len(), 1, "the child's output is being written");
        let status = kill(&mut child, sig);
        assert_eq!(status.signal(), Some(sig), "dies of the signal: {status:?}");
        // Nothing left: not the folder, not the file being written inside it.
        assert!(temps(root.path()).is_empty(), "{:?}", temps(root.path()));
        assert_eq!(generation(&dest), 1);
    }
}
