//! Output transactions: every file and folder facerig-usd writes goes through here, so a
//! failure, a Ctrl-C, a `kill` or even a `kill -9` never leaves a half-written output, and
//! never leaves the destination missing.
//!
//! # The API
//!
//! * [`OutputDir`] — one command's output folder, built beside its destination and
//!   swapped in whole:
//!
//!   ```no_run
//!   # fn main() -> std::io::Result<()> {
//!   use facerig_core::fsutil::OutputDir;
//!   let out = OutputDir::create("out/rig".as_ref(), "generate")?; // .facerig-generate-<pid>-… beside out/rig
//!   std::fs::write(out.path().join("rig.usda"), "#usda 1.0\n")?;  // fill out.path()
//!   let dest = out.commit()?;                                     // out/rig is now the new folder
//!   # let _ = dest; Ok(()) }
//!   ```
//!
//!   `create` makes the parent folders, cleans stale temporaries there (below), and
//!   registers the new folder for removal on SIGINT/SIGTERM/SIGHUP. `commit` swaps it in:
//!   with `renameat2(RENAME_EXCHANGE)` where the file system has it (Linux: ext4, xfs,
//!   btrfs, tmpfs, overlayfs, f2fs …), so `dest` is the old folder or the new one at every
//!   instant; elsewhere the old folder is renamed to a sidecar, the new one renamed into
//!   place, and the old one removed — if the process dies between those two renames, the
//!   next [`clean_stale`] in that folder puts the old one back. Dropping an `OutputDir`
//!   without committing removes it (an error path leaves nothing). Whether an existing
//!   `dest` may be replaced at all (empty, an earlier output, `--force`) is the caller's
//!   policy: check it before `create`.
//! * [`Scratch`] — a registered temporary folder that is never moved into place (work
//!   files); removed on drop and on a signal.
//! * [`write_atomically`] — one file, through a registered temporary sibling and a
//!   `rename`.
//! * [`install_signal_cleanup`] — called once by the CLI's `main`: SIGINT, SIGTERM and
//!   SIGHUP remove every registered temporary, then the process dies of the signal as it
//!   would have. Libraries (the Python bindings) do not call it: their temporaries are
//!   removed by `Drop` when the host's own handling unwinds.
//! * [`clean_stale`] — removes `.facerig-*` temporaries in a folder whose owning process
//!   is gone (its name records the pid and that process's start time, so a reused pid is
//!   not mistaken for the owner); legacy names without a pid (earlier versions) once they
//!   are a day old.
//!
//! Temporaries are named `.facerig-<cmd>-<pid>-<start>-<n>` (`<start>`: the process's
//! start time in clock ticks since boot, Linux; 0 elsewhere). Folders and files are
//! created with the default modes (0o777 / 0o666) less the umask, as any other tool's
//! outputs — not `tempfile`'s private 0o700 / 0o600.

use std::ffi::OsStr;
use std::fs::{self, File, OpenOptions};
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Mutex, MutexGuard, OnceLock};
use std::time::{Duration, SystemTime};

const PREFIX: &str = ".facerig-";
/// Suffix of the old folder while the fallback replace is between its two renames.
const OLD: &str = "-old";
/// Suffix of the file that names the destination of an `-old` folder.
const DEST_NOTE: &str = ".dest";
/// Age after which a legacy temporary (no pid in its name) counts as stale.
const LEGACY_STALE: Duration = Duration::from_secs(24 * 3600);

// ---------------------------------------------------------------------------------------
// Registry of live temporaries (removed on a signal).

fn registry() -> MutexGuard<'static, Vec<PathBuf>> {
    static REG: OnceLock<Mutex<Vec<PathBuf>>> = OnceLock::new();
    REG.get_or_init(|| Mutex::new(Vec::new())).lock().unwrap_or_else(|e| e.into_inner())
}

fn unregister_in(reg: &mut Vec<PathBuf>, path: &Path) {
    if let Some(i) = reg.iter().rposition(|p| p == path) {
        reg.swap_remove(i);
    }
}

fn unregister(path: &Path) {
    unregister_in(&mut registry(), path);
}

fn remove_any(path: &Path) -> io::Result<()> {
    match fs::symlink_metadata(path) {
        Ok(m) if m.is_dir() => {
            // Another thread may still be writing into it: retry a few times.
            let mut last = Ok(());
            for _ in 0..4 {
                last = fs::remove_dir_all(path);
                if last.is_ok() || !path.exists() {
                    return Ok(());
                }
            }
            last
        }
        Ok(_) => fs::remove_file(path),
        Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(e),
    }
}

// ---------------------------------------------------------------------------------------
// Names.

fn own_start_time() -> u64 {
    static START: OnceLock<u64> = OnceLock::new();
    *START.get_or_init(|| start_time(std::process::id()).unwrap_or(0))
}

/// A process's start time (clock ticks since boot), from `/proc/<pid>/stat` field 22.
fn start_time(pid: u32) -> Option<u64> {
    let stat = fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The command name (field 2) is in parentheses and may hold spaces: fields after it.
    let rest = &stat[stat.rfind(')')? + 1..];
    rest.split_whitespace().nth(19)?.parse().ok()
}

/// This machine, as 16 hex digits (FNV-1a of its hostname and /etc/machine-id). Outputs
/// may sit on a file system several machines share (a batch on a cluster, docs/batch.md):
/// a pid means nothing on another machine, so a temporary is judged by its pid only on
/// the machine that made it ([`clean_stale`]).
fn own_host() -> &'static str {
    static HOST: OnceLock<String> = OnceLock::new();
    HOST.get_or_init(|| {
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        for source in ["/proc/sys/kernel/hostname", "/etc/hostname", "/etc/machine-id"] {
            for b in fs::read(source).unwrap_or_default().iter().chain(b"\n") {
                h = (h ^ u64::from(*b)).wrapping_mul(0x0100_0000_01b3);
            }
        }
        format!("{h:016x}")
    })
}

fn temp_name(cmd: &str, suffix: &str) -> String {
    static SEQ: AtomicU64 = AtomicU64::new(0);
    let nanos = SystemTime::now().duration_since(SystemTime::UNIX_EPOCH).map(|d| d.subsec_nanos()).unwrap_or(0);
    let n = (SEQ.fetch_add(1, Ordering::Relaxed) << 32) | u64::from(nanos);
    let cmd: String = cmd.chars().map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '_' { c } else { '_' }).collect();
    format!("{PREFIX}{cmd}-{}-{}-{}-{n:x}{suffix}", own_host(), std::process::id(), own_start_time())
}

/// Who made a temporary, from its name.
#[derive(Debug, PartialEq, Eq)]
struct Owner {
    /// The machine ([`own_host`]); None in names from before hosts were recorded.
    host: Option<String>,
    pid: u32,
    /// The process's start time ([`start_time`]), so a reused pid is not the owner.
    start: u64,
}

/// The owner recorded in a temporary's name, or `None` for a legacy name (no pid) or a
/// name that is not a facerig temporary at all.
fn owner_of(name: &str) -> Option<Owner> {
    let body = name.strip_prefix(PREFIX)?;
    let body = body.strip_suffix(DEST_NOTE).unwrap_or(body);
    let body = body.strip_suffix(".tmp").unwrap_or(body);
    let body = body.strip_suffix(OLD).unwrap_or(body);
    let mut parts = body.rsplitn(4, '-');
    let n = parts.next()?;
    let start = parts.next()?.parse::<u64>().ok()?;
    let pid = parts.next()?.parse::<u32>().ok()?;
    let head = parts.next()?;
    let (cmd, host) = match head.rsplit_once('-') {
        Some((cmd, h)) if !cmd.is_empty() && h.len() == 16 && h.bytes().all(|b| b.is_ascii_hexdigit()) => (cmd, Some(h.to_owned())),
        _ => (head, None),
    };
    if cmd.is_empty() || n.is_empty() || !n.bytes().all(|b| b.is_ascii_hexdigit()) {
        return None;
    }
    Some(Owner { host, pid, start })
}

/// Whether a file or folder was last modified more than `age` ago.
fn older_than(path: &Path, age: Duration) -> bool {
    fs::symlink_metadata(path).and_then(|m| m.modified()).ok().and_then(|t| t.elapsed().ok()).is_some_and(|a| a > age)
}

/// Whether the process that made a temporary still runs.
fn owner_alive(pid: u32, start: u64) -> bool {
    if pid == std::process::id() {
        return start == own_start_time();
    }
    #[cfg(unix)]
    {
        let Ok(raw) = libc::pid_t::try_from(pid) else { return false };
        // SAFETY: signal 0 only checks whether the process exists.
        let r = unsafe { libc::kill(raw, 0) };
        if r != 0 && io::Error::last_os_error().raw_os_error() == Some(libc::ESRCH) {
            return false;
        }
        // It exists (or is another user's): the same process only if it started when
        // the name says.
        match start_time(pid) {
            Some(t) if start != 0 => t == start,
            _ => true,
        }
    }
    #[cfg(not(unix))]
    {
        let _ = start;
        true
    }
}

/// Removes the `.facerig-*` temporaries in `dir` whose owning process is gone (and legacy
/// ones — no pid in the name — and other machines' ones older than a day: their pid
/// cannot be checked from here). An `-old` folder left by a fallback
/// replace that died between its two renames is put back as its destination when that
/// is missing. Returns what it removed or restored; errors reading `dir` return nothing.
pub fn clean_stale(dir: &Path) -> Vec<PathBuf> {
    let mut done = Vec::new();
    let Ok(entries) = fs::read_dir(dir) else { return done };
    let mut names: Vec<String> = entries
        .filter_map(|e| e.ok())
        .filter_map(|e| e.file_name().into_string().ok())
        .filter(|n| n.starts_with(PREFIX))
        .collect();
    // `-old` folders first: they may have to be restored before anything else runs.
    names.sort_by_key(|n| !n.ends_with(OLD));
    for name in names {
        let path = dir.join(&name);
        let stale = match owner_of(&name) {
            Some(Owner { host: Some(host), .. }) if host != own_host() => older_than(&path, LEGACY_STALE),
            Some(Owner { pid, start, .. }) => !owner_alive(pid, start),
            None => {
                let legacy = ["generate-", "register-", "old-", "textures-", "texture-nets-", "package-", "tex-", "neutral-"]
                    .iter()
                    .any(|p| name[PREFIX.len()..].starts_with(p))
                    || name.ends_with(".tmp");
                legacy && older_than(&path, LEGACY_STALE)
            }
        };
        if !stale || !fs::symlink_metadata(&path).is_ok() {
            continue;
        }
        if name.ends_with(OLD) {
            let note = dir.join(format!("{name}{DEST_NOTE}"));
            if let Some(dest) = fs::read_to_string(&note).ok().map(|s| dir.join(s.trim_end_matches('\n'))) {
                if fs::symlink_metadata(&dest).is_err() && fs::rename(&path, &dest).is_ok() {
                    let _ = fs::remove_file(&note);
                    done.push(dest);
                    continue;
                }
            }
        }
        if remove_any(&path).is_ok() {
            done.push(path);
        }
    }
    done
}

fn parent_of(path: &Path) -> PathBuf {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_owned(),
        _ => PathBuf::from("."),
    }
}

/// Makes a new folder `parent/.facerig-<cmd>-…` with the umask's mode.
fn make_temp_dir(parent: &Path, cmd: &str) -> io::Result<PathBuf> {
    loop {
        let path = parent.join(temp_name(cmd, ""));
        match fs::create_dir(&path) {
            Ok(()) => return Ok(path),
            Err(e) if e.kind() == io::ErrorKind::AlreadyExists => continue,
            Err(e) => return Err(e),
        }
    }
}

// ---------------------------------------------------------------------------------------
// OutputDir.

/// One command's output folder: filled at [`OutputDir::path`] (a hidden sibling of the
/// destination), then swapped in whole by [`OutputDir::commit`]; removed if dropped
/// uncommitted. See the module documentation for the guarantees.
#[derive(Debug)]
pub struct OutputDir {
    dest: PathBuf,
    tmp: PathBuf,
    committed: bool,
}

impl OutputDir {
    /// Starts a new output for `dest` (written by command `cmd`, which only names the
    /// temporary): makes `dest`'s parent folders, removes stale temporaries there, and
    /// makes the empty temporary folder. `dest` may exist (it is replaced on commit) but
    /// must then be a folder (a symbolic link to one is followed: the target is replaced).
    pub fn create(dest: &Path, cmd: &str) -> io::Result<OutputDir> {
        let mut dest = dest.to_owned();
        if fs::symlink_metadata(&dest).is_ok_and(|m| m.file_type().is_symlink()) {
            dest = fs::canonicalize(&dest)?;
        }
        match fs::metadata(&dest) {
            Ok(m) if !m.is_dir() => {
                return Err(io::Error::new(io::ErrorKind::AlreadyExists, "exists and is not a folder"));
            }
            _ => {}
        }
        if dest.file_name().is_none() {
            return Err(io::Error::new(io::ErrorKind::InvalidInput, "not a folder name (ends in '..' or is a root)"));
        }
        let parent = parent_of(&dest);
        fs::create_dir_all(&parent)?;
        clean_stale(&parent);
        let mut reg = registry();
        let tmp = make_temp_dir(&parent, cmd)?;
        reg.push(tmp.clone());
        Ok(OutputDir { dest, tmp, committed: false })
    }

    /// The temporary folder to fill.
    pub fn path(&self) -> &Path {
        &self.tmp
    }

    /// Where it goes on commit.
    pub fn dest(&self) -> &Path {
        &self.dest
    }

    /// Moves the finished folder to the destination, replacing what was there; returns
    /// the destination. On an error the destination is as it was and the temporary is
    /// removed.
    pub fn commit(mut self) -> io::Result<PathBuf> {
        let result = self.swap(exchange_supported_default());
        self.committed = true;
        // After a swap `tmp` holds the old folder (or nothing): remove it either way.
        let _ = remove_any(&self.tmp);
        unregister(&self.tmp);
        result.map(|()| self.dest.clone())
    }

    /// Removes the temporary without touching the destination (as dropping it does).
    pub fn abort(self) {}

    fn swap(&self, try_exchange: bool) -> io::Result<()> {
        // Hold the registry while the renames run, so a signal's cleanup waits for them
        // to finish instead of striking between two of them.
        let reg = registry();
        test_pause("before-swap");
        match fs::rename(&self.tmp, &self.dest) {
            Ok(()) => return sync_dir(&parent_of(&self.dest)),
            // A non-empty folder is there (an empty one is replaced by the rename).
            Err(e) if is_not_empty(&e) || e.kind() == io::ErrorKind::AlreadyExists || e.kind() == io::ErrorKind::IsADirectory => {}
            Err(e) => return Err(e),
        }
        if try_exchange {
            match exchange(&self.tmp, &self.dest) {
                Ok(()) => {
                    test_pause("after-exchange");
                    return sync_dir(&parent_of(&self.dest));
                }
                Err(e) if exchange_unsupported(&e) => {}
                Err(e) => return Err(e),
            }
        }
        // Fallback: old → `<tmp>-old` (with a note naming its destination, so a death
        // between the renames is repaired by `clean_stale`), new → dest, old removed.
        let parent = parent_of(&self.dest);
        let tmp_name = self.tmp.file_name().and_then(OsStr::to_str).unwrap_or_default().to_owned();
        let old = parent.join(format!("{tmp_name}{OLD}"));
        let note = parent.join(format!("{tmp_name}{OLD}{DEST_NOTE}"));
        let dest_name = self.dest.file_name().and_then(OsStr::to_str).map(str::to_owned);
        // Neither the note nor the old folder is registered for signal cleanup: the
        // renames run under the registry's lock, and a leftover (the process killed
        // outright) is repaired by `clean_stale`.
        if let Some(n) = &dest_name {
            fs::write(&note, n)?;
        }
        let result = (|| {
            fs::rename(&self.dest, &old)?;
            test_pause("between-renames");
            if let Err(e) = fs::rename(&self.tmp, &self.dest) {
                fs::rename(&old, &self.dest)?;
                return Err(e);
            }
            sync_dir(&parent)
        })();
        drop(reg);
        if result.is_ok() {
            let _ = remove_any(&old);
        }
        if fs::symlink_metadata(&old).is_err() {
            let _ = fs::remove_file(&note);
        }
        result
    }
}

impl Drop for OutputDir {
    fn drop(&mut self) {
        if !self.committed {
            let _ = remove_any(&self.tmp);
            unregister(&self.tmp);
        }
    }
}

fn is_not_empty(e: &io::Error) -> bool {
    #[cfg(unix)]
    {
        matches!(e.raw_os_error(), Some(libc::ENOTEMPTY) | Some(libc::EEXIST))
    }
    #[cfg(not(unix))]
    {
        let _ = e;
        false
    }
}

fn exchange_supported_default() -> bool {
    cfg!(target_os = "linux") && std::env::var_os("FACERIG_NO_RENAME_EXCHANGE").is_none()
}

#[cfg(target_os = "linux")]
fn exchange(a: &Path, b: &Path) -> io::Result<()> {
    use std::os::unix::ffi::OsStrExt;
    let ca = std::ffi::CString::new(a.as_os_str().as_bytes()).map_err(|_| io::Error::from(io::ErrorKind::InvalidInput))?;
    let cb = std::ffi::CString::new(b.as_os_str().as_bytes()).map_err(|_| io::Error::from(io::ErrorKind::InvalidInput))?;
    // SAFETY: two valid NUL-terminated paths relative to the working directory.
    let r = unsafe { libc::renameat2(libc::AT_FDCWD, ca.as_ptr(), libc::AT_FDCWD, cb.as_ptr(), libc::RENAME_EXCHANGE) };
    if r == 0 {
        Ok(())
    } else {
        Err(io::Error::last_os_error())
    }
}

#[cfg(not(target_os = "linux"))]
fn exchange(_: &Path, _: &Path) -> io::Result<()> {
    Err(io::Error::from(io::ErrorKind::Unsupported))
}

fn exchange_unsupported(e: &io::Error) -> bool {
    if e.kind() == io::ErrorKind::Unsupported {
        return true;
    }
    #[cfg(unix)]
    {
        matches!(e.raw_os_error(), Some(libc::EINVAL) | Some(libc::ENOSYS) | Some(libc::EOPNOTSUPP))
    }
    #[cfg(not(unix))]
    {
        false
    }
}

/// Makes the renames in `dir` durable (best effort: some file systems refuse it).
fn sync_dir(dir: &Path) -> io::Result<()> {
    if let Ok(f) = File::open(dir) {
        let _ = f.sync_all();
    }
    Ok(())
}

#[cfg(test)]
fn test_pause(point: &str) {
    if std::env::var("FACERIG_FSUTIL_TEST_PAUSE").is_ok_and(|p| p == point) {
        if let Some(marker) = std::env::var_os("FACERIG_FSUTIL_TEST_MARKER") {
            let _ = fs::write(marker, point);
        }
        loop {
            std::thread::sleep(Duration::from_secs(1));
        }
    }
}

#[cfg(not(test))]
#[inline(always)]
fn test_pause(_: &str) {}

// ---------------------------------------------------------------------------------------
// Scratch.

/// A registered temporary folder for work files (never moved into place): removed on
/// drop and on a signal. Made in `parent` (the system's temporary folder by default).
#[derive(Debug)]
pub struct Scratch {
    path: PathBuf,
}

impl Scratch {
    /// A new empty folder `.facerig-<cmd>-…` in the system's temporary folder.
    pub fn new(cmd: &str) -> io::Result<Scratch> {
        Scratch::new_in(&std::env::temp_dir(), cmd)
    }

    /// A new empty folder `.facerig-<cmd>-…` in `parent` (stale ones there cleaned first).
    pub fn new_in(parent: &Path, cmd: &str) -> io::Result<Scratch> {
        clean_stale(parent);
        let mut reg = registry();
        let path = make_temp_dir(parent, cmd)?;
        reg.push(path.clone());
        Ok(Scratch { path })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = remove_any(&self.path);
        unregister(&self.path);
    }
}

// ---------------------------------------------------------------------------------------
// Single files.

/// Writes a file through a temporary sibling (`.facerig-write-…​.tmp`, the umask's mode)
/// and renames it into place, so readers never see a half-written file and a failed
/// write leaves nothing behind.
pub fn write_atomically(path: &Path, body: impl FnOnce(&mut dyn Write) -> io::Result<()>) -> io::Result<()> {
    let dir = parent_of(path);
    let (tmp, file) = {
        let mut reg = registry();
        let (tmp, file) = loop {
            let tmp = dir.join(temp_name("write", ".tmp"));
            match OpenOptions::new().write(true).create_new(true).open(&tmp) {
                Ok(f) => break (tmp, f),
                Err(e) if e.kind() == io::ErrorKind::AlreadyExists => continue,
                Err(e) => return Err(e),
            }
        };
        reg.push(tmp.clone());
        (tmp, file)
    };
    let result = (|| {
        let mut w = BufWriter::with_capacity(1 << 20, &file);
        body(&mut w)?;
        w.flush()?;
        drop(w);
        drop(file);
        fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    unregister(&tmp);
    result
}

// ---------------------------------------------------------------------------------------
// Signals.

#[cfg(unix)]
static SIGNAL_PIPE: std::sync::atomic::AtomicI32 = std::sync::atomic::AtomicI32::new(-1);

#[cfg(unix)]
extern "C" fn on_signal(sig: libc::c_int) {
    // Only async-signal-safe work here: hand the signal number to the cleanup thread.
    let fd = SIGNAL_PIPE.load(Ordering::Relaxed);
    if fd >= 0 {
        let b = sig as u8;
        // SAFETY: write(2) is async-signal-safe; `b` lives for the call.
        unsafe { libc::write(fd, (&b as *const u8).cast(), 1) };
    }
}

/// Installs handlers for SIGINT, SIGTERM and SIGHUP that remove every registered
/// temporary ([`OutputDir`], [`Scratch`], [`write_atomically`]'s file) and then end the
/// process by the same signal (exit status as without the handler). The removal runs on
/// a dedicated thread, not in the handler; a commit in progress finishes its renames
/// first. Idempotent; a no-op off Unix.
pub fn install_signal_cleanup() -> io::Result<()> {
    #[cfg(unix)]
    {
        static INSTALLED: OnceLock<io::Result<()>> = OnceLock::new();
        let r = INSTALLED.get_or_init(|| {
            let mut fds = [0 as libc::c_int; 2];
            // SAFETY: `fds` has room for the two descriptors.
            if unsafe { libc::pipe(fds.as_mut_ptr()) } != 0 {
                return Err(io::Error::last_os_error());
            }
            for fd in fds {
                // SAFETY: plain fcntl on descriptors we own.
                unsafe { libc::fcntl(fd, libc::F_SETFD, libc::FD_CLOEXEC) };
            }
            let (read_fd, write_fd) = (fds[0], fds[1]);
            SIGNAL_PIPE.store(write_fd, Ordering::Relaxed);
            std::thread::Builder::new().name("facerig-signal-cleanup".into()).spawn(move || loop {
                let mut b = 0u8;
                // SAFETY: reading one byte into `b`.
                let n = unsafe { libc::read(read_fd, (&mut b as *mut u8).cast(), 1) };
                if n == 1 {
                    let sig = libc::c_int::from(b);
                    cleanup_now();
                    // SAFETY: restore the default action and re-raise so the process dies
                    // of the signal, as it would have without the handler.
                    unsafe {
                        libc::signal(sig, libc::SIG_DFL);
                        libc::raise(sig);
                    }
                    std::process::exit(128 + sig);
                } else if n == 0 {
                    return;
                }
            })?;
            for sig in [libc::SIGINT, libc::SIGTERM, libc::SIGHUP] {
                // SAFETY: a zeroed sigaction with our handler and an empty mask.
                unsafe {
                    let mut act: libc::sigaction = std::mem::zeroed();
                    act.sa_sigaction = on_signal as extern "C" fn(libc::c_int) as usize;
                    act.sa_flags = libc::SA_RESTART;
                    libc::sigemptyset(&mut act.sa_mask);
                    if libc::sigaction(sig, &act, std::ptr::null_mut()) != 0 {
                        return Err(io::Error::last_os_error());
                    }
                }
            }
            Ok(())
        });
        match r {
            Ok(()) => Ok(()),
            Err(e) => Err(io::Error::new(e.kind(), e.to_string())),
        }
    }
    #[cfg(not(unix))]
    {
        Ok(())
    }
}

/// Removes every registered temporary now (what a signal does before the process dies).
fn cleanup_now() {
    let reg = registry();
    for p in reg.iter() {
        let _ = remove_any(p);
    }
    // Keep the lock: nothing may register (or commit) after this.
    std::mem::forget(reg);
}

#[cfg(test)]
mod tests;
