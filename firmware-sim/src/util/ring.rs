//! A fixed-capacity FIFO of CAN frames: the transmit queue of every sans-IO state machine.

use crate::CanFrame;

/// A first-in first-out queue of at most `N` frames, stored inline: no allocation, ever.
#[derive(Debug, Clone)]
pub struct FrameQueue<const N: usize> {
    buf: [Option<CanFrame>; N],
    head: usize,
    len: usize,
}

impl<const N: usize> Default for FrameQueue<N> {
    fn default() -> Self {
        FrameQueue {
            buf: [None; N],
            head: 0,
            len: 0,
        }
    }
}

impl<const N: usize> FrameQueue<N> {
    /// An empty queue.
    pub fn new() -> Self {
        Self::default()
    }

    /// Appends `f`; false (and `f` is not queued) when the queue is full.
    pub fn push(&mut self, f: CanFrame) -> bool {
        if self.len == N {
            return false;
        }
        self.buf[(self.head + self.len) % N] = Some(f);
        self.len += 1;
        true
    }

    /// Appends all of `frames`, or none of them when they do not all fit.
    pub fn push_all(&mut self, frames: &[CanFrame]) -> bool {
        if frames.len() > self.free() {
            return false;
        }
        for f in frames {
            self.push(*f);
        }
        true
    }

    /// The oldest frame.
    pub fn pop(&mut self) -> Option<CanFrame> {
        if self.len == 0 {
            return None;
        }
        let f = self.buf[self.head].take();
        self.head = (self.head + 1) % N;
        self.len -= 1;
        f
    }

    /// Frames queued.
    pub fn len(&self) -> usize {
        self.len
    }

    /// True when nothing is queued.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Room left.
    pub fn free(&self) -> usize {
        N - self.len
    }

    /// Drops everything queued.
    pub fn clear(&mut self) {
        *self = Self::new();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keeps_order_across_wrap_refuses_when_full_and_push_all_is_all_or_nothing() {
        let f = |i: u8| CanFrame::standard(0x100, &[i]).unwrap();
        let mut q = FrameQueue::<3>::new();
        for round in 0..5u8 {
            assert!(q.push(f(round)));
            assert!(q.push(f(round + 100)));
            assert_eq!(q.pop(), Some(f(round)));
            assert_eq!(q.pop(), Some(f(round + 100)));
        }
        assert!(q.push_all(&[f(1), f(2), f(3)]));
        assert!(!q.push(f(4)), "full");
        assert_eq!(q.pop(), Some(f(1)));
        assert!(!q.push_all(&[f(5), f(6)]), "only one slot free");
        assert_eq!(q.len(), 2);
        q.clear();
        assert!(q.is_empty() && q.pop().is_none());
    }
}
