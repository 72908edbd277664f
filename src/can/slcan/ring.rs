//! The fixed-capacity queue the adapter and the client keep their bytes and frames in.

/// A fixed-capacity FIFO; `Option` slots avoid needing a filler value.
#[derive(Debug, Clone)]
pub(super) struct Ring<T: Copy, const N: usize> {
    buf: [Option<T>; N],
    head: usize,
    pub(super) len: usize,
}

impl<T: Copy, const N: usize> Ring<T, N> {
    pub(super) fn new() -> Self {
        Ring {
            buf: [None; N],
            head: 0,
            len: 0,
        }
    }

    pub(super) fn free(&self) -> usize {
        N - self.len
    }

    pub(super) fn push(&mut self, v: T) -> bool {
        if self.len == N {
            return false;
        }
        self.buf[(self.head + self.len) % N] = Some(v);
        self.len += 1;
        true
    }

    pub(super) fn pop(&mut self) -> Option<T> {
        if self.len == 0 {
            return None;
        }
        let v = self.buf[self.head].take();
        self.head = (self.head + 1) % N;
        self.len -= 1;
        v
    }

    /// Pushes all of `items` or none of them.
    pub(super) fn push_all(&mut self, items: &[T]) -> bool {
        if items.len() > self.free() {
            return false;
        }
        for &v in items {
            self.push(v);
        }
        true
    }

    pub(super) fn clear(&mut self) {
        while self.pop().is_some() {}
    }
}

impl<const N: usize> Ring<u8, N> {
    pub(super) fn drain_into(&mut self, out: &mut [u8]) -> usize {
        let mut n = 0;
        while n < out.len() {
            match self.pop() {
                Some(b) => {
                    out[n] = b;
                    n += 1;
                }
                None => break,
            }
        }
        n
    }
}
