//! A bounded line splitter: bytes in, complete lines out, overlong lines and garbage counted.

use super::{BEL, CR, LINE_CAPACITY};

/// How a line pushed into [`LineReader`] ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LineEnd {
    /// Ended by CR; the line is in [`LineReader::line`].
    Cr,
    /// Ended by BEL (an adapter's "refused"); whatever preceded it is in
    /// [`LineReader::line`] (normally nothing).
    Bel,
    /// A line longer than [`LINE_CAPACITY`] ended; its bytes were discarded.
    Overlong,
}

/// Splits a byte stream into SLCAN lines on CR and BEL, without allocating.
///
/// Lines longer than [`LINE_CAPACITY`] are discarded up to their terminator and
/// counted. LF and NUL bytes (terminal line endings, serial noise) are skipped and counted as
/// garbage, as are the bytes of discarded lines.
#[derive(Debug, Clone)]
pub struct LineReader {
    buf: [u8; LINE_CAPACITY],
    len: usize,
    overflowed: bool,
    complete: bool,
    lines: u64,
    overlong_lines: u64,
    garbage_bytes: u64,
}

impl Default for LineReader {
    fn default() -> Self {
        Self::new()
    }
}

impl LineReader {
    /// An empty reader.
    pub const fn new() -> Self {
        LineReader {
            buf: [0; LINE_CAPACITY],
            len: 0,
            overflowed: false,
            complete: false,
            lines: 0,
            overlong_lines: 0,
            garbage_bytes: 0,
        }
    }

    /// Takes one byte; returns how the line ended when `byte` was a terminator. After
    /// `Some(Cr | Bel)` the line (terminator excluded) is in [`line`](Self::line) until the
    /// next push.
    pub fn push(&mut self, byte: u8) -> Option<LineEnd> {
        if self.complete {
            self.complete = false;
            self.len = 0;
        }
        match byte {
            CR | BEL => {
                self.lines += 1;
                if self.overflowed {
                    self.overflowed = false;
                    self.len = 0;
                    self.overlong_lines += 1;
                    self.garbage_bytes += 1;
                    return Some(LineEnd::Overlong);
                }
                self.complete = true;
                Some(if byte == CR {
                    LineEnd::Cr
                } else {
                    LineEnd::Bel
                })
            }
            b'\n' | 0 => {
                self.garbage_bytes += 1;
                None
            }
            _ if self.overflowed => {
                self.garbage_bytes += 1;
                None
            }
            _ if self.len == LINE_CAPACITY => {
                self.overflowed = true;
                self.garbage_bytes += self.len as u64 + 1;
                self.len = 0;
                None
            }
            _ => {
                self.buf[self.len] = byte;
                self.len += 1;
                None
            }
        }
    }

    /// The line completed by the last [`push`](Self::push), terminator excluded; empty when
    /// the last push did not complete a line.
    pub fn line(&self) -> &[u8] {
        if self.complete {
            &self.buf[..self.len]
        } else {
            &[]
        }
    }

    /// Bytes of the unfinished line held so far.
    pub fn pending(&self) -> usize {
        if self.complete { 0 } else { self.len }
    }

    /// True while a line has started and not ended: bytes are held, or an overlong line is
    /// being discarded up to its terminator. LF and NUL between lines start none.
    pub fn in_line(&self) -> bool {
        !self.complete && (self.len > 0 || self.overflowed)
    }

    /// Forgets the unfinished line (counters are kept).
    pub fn clear(&mut self) {
        self.len = 0;
        self.overflowed = false;
        self.complete = false;
    }

    /// Lines terminated so far, overlong ones included.
    pub fn lines(&self) -> u64 {
        self.lines
    }

    /// Lines discarded for exceeding [`LINE_CAPACITY`].
    pub fn overlong_lines(&self) -> u64 {
        self.overlong_lines
    }

    /// Bytes skipped: LF, NUL, and the bytes of discarded lines.
    pub fn garbage_bytes(&self) -> u64 {
        self.garbage_bytes
    }

    /// Feeds `bytes`, copying each completed line into a stack buffer and handing it to `f`.
    pub(super) fn feed(&mut self, bytes: &[u8], mut f: impl FnMut(LineEnd, &[u8])) {
        for &b in bytes {
            if let Some(end) = self.push(b) {
                let mut copy = [0u8; LINE_CAPACITY];
                let line = self.line();
                copy[..line.len()].copy_from_slice(line);
                f(end, &copy[..line.len()]);
            }
        }
    }
}
