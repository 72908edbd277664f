//! Everything the command line prints goes through here, and no write error panics (as
//! `print!` and `eprint!` do).
//!
//! - Standard output closed by its reader (`hilbench run --json | head -c1`): Rust programs
//!   ignore SIGPIPE, so the write fails with EPIPE. The output stops quietly; the exit status
//!   stays the command's own (the run happened and its recording is finished).
//! - Any other error on standard output (a full disk, `> /dev/full`): the output stops, the
//!   command goes on to its end (a run's stop path and recording matter more), and at exit
//!   the error is said once on standard error. The exit status is then 2, unless the command
//!   already ended with 1 (a failed verdict, which stays the more important news).
//! - An error on standard error itself: nothing is left to report it on, so it is dropped.

use std::fmt;
use std::io::{self, Write};
use std::process::ExitCode;
use std::sync::{Mutex, PoisonError};

/// The state of standard output.
#[derive(Debug)]
enum State {
    Open,
    /// The reader went away (EPIPE): nothing more is written, and that is not an error.
    Closed,
    /// Writing failed for another reason, said at exit.
    Failed(io::Error),
}

static STDOUT: Mutex<State> = Mutex::new(State::Open);

/// Writes to standard output, unless an earlier write failed.
pub fn out(args: fmt::Arguments<'_>) {
    let mut state = STDOUT.lock().unwrap_or_else(PoisonError::into_inner);
    if !matches!(*state, State::Open) {
        return;
    }
    let mut stdout = io::stdout().lock();
    if let Err(e) = stdout.write_fmt(args).and_then(|()| stdout.flush()) {
        *state = failed(e);
    }
}

/// Writes to standard error; an error there is dropped (see the module docs).
pub fn err(args: fmt::Arguments<'_>) {
    let mut stderr = io::stderr().lock();
    if stderr.write_fmt(args).is_err() {
        // Nowhere left to say it.
    }
}

/// Writes to standard error when `to_stderr`, else to standard output (the human summary
/// moves to standard error when standard output carries JSON).
pub fn human(to_stderr: bool, args: fmt::Arguments<'_>) {
    if to_stderr { err(args) } else { out(args) }
}

/// Records an error of a write to standard output made elsewhere (clap's help text).
pub fn stdout_error(e: io::Error) {
    let mut state = STDOUT.lock().unwrap_or_else(PoisonError::into_inner);
    if matches!(*state, State::Open) {
        *state = failed(e);
    }
}

fn failed(e: io::Error) -> State {
    if e.kind() == io::ErrorKind::BrokenPipe {
        State::Closed
    } else {
        State::Failed(e)
    }
}

/// The exit status for a command that ended with `code`, after flushing standard output and
/// saying, once, why it could not be written if it could not.
pub fn finish(code: u8) -> ExitCode {
    let mut state = STDOUT.lock().unwrap_or_else(PoisonError::into_inner);
    if matches!(*state, State::Open) {
        if let Err(e) = io::stdout().lock().flush() {
            *state = failed(e);
        }
    }
    match &*state {
        State::Failed(e) => {
            err(format_args!(
                "hilbench: cannot write to standard output: {e}; the printed output is \
                 incomplete (a recording, if any, is not affected)\n"
            ));
            ExitCode::from(if code == 1 { 1 } else { 2 })
        }
        State::Open | State::Closed => ExitCode::from(code),
    }
}

/// `println!` to standard output through [`out`].
macro_rules! outln {
    () => {
        $crate::output::out(format_args!("\n"))
    };
    ($($arg:tt)*) => {
        $crate::output::out(format_args!("{}\n", format_args!($($arg)*)))
    };
}

/// `eprintln!` to standard error through [`err`].
macro_rules! errln {
    () => {
        $crate::output::err(format_args!("\n"))
    };
    ($($arg:tt)*) => {
        $crate::output::err(format_args!("{}\n", format_args!($($arg)*)))
    };
}

pub(crate) use {errln, outln};

/// An error and its causes on one line, each cause once: a cause whose text the line already
/// holds (an error that prints its source and also returns it from `source()`) is left out.
/// Control characters are escaped, so a path or a key from a file never reaches the
/// terminal raw.
pub fn error_line(e: &anyhow::Error) -> String {
    let mut line = e.to_string();
    for cause in e.chain().skip(1) {
        let text = cause.to_string();
        if !line.contains(&text) {
            line.push_str(": ");
            line.push_str(&text);
        }
    }
    escape_controls(&line)
}

/// `s` with control characters but tabs and newlines escaped (`\u{1b}`).
pub fn escape_controls(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        if c.is_control() && c != '\t' && c != '\n' {
            out.extend(c.escape_default());
        } else {
            out.push(c);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_cause_is_printed_once() {
        let io = io::Error::from(io::ErrorKind::NotFound);
        let text = io.to_string();
        #[derive(Debug)]
        struct Wraps(io::Error);
        impl fmt::Display for Wraps {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                write!(f, "cannot read x: {}", self.0)
            }
        }
        impl std::error::Error for Wraps {
            fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
                Some(&self.0)
            }
        }
        let e = anyhow::Error::new(Wraps(io)).context("running x");
        assert_eq!(error_line(&e), format!("running x: cannot read x: {text}"));
        let e = anyhow::anyhow!("outer").context("a\u{1b}[31m");
        assert_eq!(error_line(&e), "a\\u{1b}[31m: outer");
    }
}
