//! The stop signals: SIGINT (Ctrl-C), SIGTERM, SIGHUP (the terminal or SSH session went
//! away) and SIGQUIT (Ctrl-\) all ask a run to stop through its stop path (zero velocity,
//! the stop window, the recording finished), never kill it.
//!
//! `main` installs the handlers before it does anything else, so a signal that comes while
//! the arguments are parsed or the scenario is read sets the flag too, and the run that
//! follows stops at its first tick. The handlers are signal-hook's (sigaction); they only
//! store to two atomics. Before `main` runs, the signals still have their default action:
//! a parent that may signal that early can start hilbench with them blocked, and hilbench
//! unblocks them once its handlers are in place, so the pending signal arrives at the
//! handler.
//!
//! A SIGHUP that is ignored when hilbench starts (`nohup hilbench run ...`) stays ignored:
//! that is what nohup asks for.

use std::io;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use libc::c_int;

/// Set by any stop signal; the library reads it through `RunOptions::stop`.
pub static STOP: AtomicBool = AtomicBool::new(false);

/// The number of the last stop signal received (0: none).
static LAST: AtomicUsize = AtomicUsize::new(0);

/// The signals that stop a run.
const STOP_SIGNALS: [c_int; 4] = [libc::SIGINT, libc::SIGTERM, libc::SIGHUP, libc::SIGQUIT];

/// Installs the stop handlers, then unblocks the stop signals for this thread (and so for
/// every thread started from it).
pub fn install() -> io::Result<()> {
    for sig in STOP_SIGNALS {
        if sig == libc::SIGHUP && ignored(sig)? {
            continue;
        }
        // The number first, so that whoever sees the flag also sees which signal set it.
        signal_hook::flag::register_usize(sig, &LAST, sig as usize)?;
        signal_hook::flag::register(sig, &STOP)?;
    }
    unblock(&STOP_SIGNALS)
}

/// Whether `sig` is ignored (SIG_IGN) as this process found it.
fn ignored(sig: c_int) -> io::Result<bool> {
    // SAFETY: a zeroed sigaction is a valid out-parameter; with a null new action,
    // sigaction(2) only reads the current one into it.
    unsafe {
        let mut current: libc::sigaction = std::mem::zeroed();
        if libc::sigaction(sig, std::ptr::null(), &mut current) != 0 {
            return Err(io::Error::last_os_error());
        }
        Ok(current.sa_sigaction == libc::SIG_IGN)
    }
}

/// Removes `signals` from this thread's signal mask.
fn unblock(signals: &[c_int]) -> io::Result<()> {
    // SAFETY: the set is initialised by sigemptyset before use, and pthread_sigmask only
    // reads it (the old mask is not asked for).
    unsafe {
        let mut set: libc::sigset_t = std::mem::zeroed();
        libc::sigemptyset(&mut set);
        for &sig in signals {
            libc::sigaddset(&mut set, sig);
        }
        match libc::pthread_sigmask(libc::SIG_UNBLOCK, &set, std::ptr::null_mut()) {
            0 => Ok(()),
            e => Err(io::Error::from_raw_os_error(e)),
        }
    }
}

/// The name of the stop signal received, if one was.
pub fn received() -> Option<&'static str> {
    if !STOP.load(Ordering::SeqCst) {
        return None;
    }
    Some(match LAST.load(Ordering::SeqCst) as c_int {
        libc::SIGINT => "SIGINT",
        libc::SIGTERM => "SIGTERM",
        libc::SIGHUP => "SIGHUP",
        libc::SIGQUIT => "SIGQUIT",
        _ => "a signal",
    })
}

/// What ended a run, for its summary: the library says "stop requested (signal)" for any
/// stop signal; this names the one that came (the last one, if several did).
pub fn ended_by(library: &'static str) -> &'static str {
    if !library.starts_with("stop requested") {
        return library;
    }
    match received() {
        Some("SIGINT") => "stop requested (SIGINT)",
        Some("SIGTERM") => "stop requested (SIGTERM)",
        Some("SIGHUP") => "stop requested (SIGHUP)",
        Some("SIGQUIT") => "stop requested (SIGQUIT)",
        _ => library,
    }
}
