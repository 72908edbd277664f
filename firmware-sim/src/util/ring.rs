//! The one fixed-capacity FIFO of the bench: transmit queues of CAN frames and bytes, the arm's
//! command FIFO, and every other queue that must not allocate on the tick path.
//!
//! [`Ring<T, N>`] stores up to `N` values inline (no allocation, ever), first in first out. A
//! ring can be given a smaller limit at run time ([`Ring::with_limit`]) for a queue whose depth
//! is configured, like the arm's command FIFO: it is sized for the largest depth and refuses
//! values past the configured one.
//!
//! Why not `heapless::Deque`: it has no run-time limit below its capacity, no all-or-nothing
//! [`Ring::push_all`] and no [`Ring::pop_into`] for byte streams, so every user would wrap it
//! again; these hundred lines, with a property test against `VecDeque`, are the whole of it.

use crate::CanFrame;

/// A first-in first-out queue of at most `N` values (or the smaller limit it was made with),
/// stored inline.
///
/// Slots hold `Option<T>`, so `T` needs no filler value; `T: Copy` lets [`Ring::clear`] leave
/// the old values in their slots, nothing to drop.
#[derive(Debug, Clone)]
pub struct Ring<T: Copy, const N: usize> {
    buf: [Option<T>; N],
    head: usize,
    len: usize,
    limit: usize,
}

/// A transmit queue of at most `N` CAN frames.
pub type FrameQueue<const N: usize> = Ring<CanFrame, N>;

impl<T: Copy, const N: usize> Default for Ring<T, N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<T: Copy, const N: usize> Ring<T, N> {
    /// An empty ring holding up to `N` values.
    pub const fn new() -> Self {
        Self::with_limit(N)
    }

    /// An empty ring holding up to `limit` values; a limit above `N` is taken as `N`.
    pub const fn with_limit(limit: usize) -> Self {
        Ring {
            buf: [None; N],
            head: 0,
            len: 0,
            limit: if limit < N { limit } else { N },
        }
    }

    /// Values it can hold: `N`, or the limit it was made with.
    pub fn capacity(&self) -> usize {
        self.limit
    }

    /// Appends `v`; false (and `v` is not queued) when the ring is full.
    pub fn push(&mut self, v: T) -> bool {
        if self.len == self.limit {
            return false;
        }
        self.buf[(self.head + self.len) % N] = Some(v);
        self.len += 1;
        true
    }

    /// Appends all of `values`, or none of them when they do not all fit.
    pub fn push_all(&mut self, values: &[T]) -> bool {
        if values.len() > self.free() {
            return false;
        }
        for &v in values {
            self.push(v);
        }
        true
    }

    /// Removes and returns the oldest value.
    pub fn pop(&mut self) -> Option<T> {
        if self.len == 0 {
            return None;
        }
        let v = self.buf[self.head].take();
        self.head = (self.head + 1) % N;
        self.len -= 1;
        v
    }

    /// Pops values into `out` until it is full or the ring is empty; returns how many.
    pub fn pop_into(&mut self, out: &mut [T]) -> usize {
        let n = out.len().min(self.len);
        for o in &mut out[..n] {
            if let Some(v) = self.pop() {
                *o = v;
            }
        }
        n
    }

    /// The oldest value, left in place.
    pub fn peek(&self) -> Option<&T> {
        if self.len == 0 {
            return None;
        }
        self.buf[self.head].as_ref()
    }

    /// Values queued.
    pub fn len(&self) -> usize {
        self.len
    }

    /// True when nothing is queued.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// True when no value fits any more.
    pub fn is_full(&self) -> bool {
        self.len == self.limit
    }

    /// Room left.
    pub fn free(&self) -> usize {
        self.limit - self.len
    }

    /// Drops everything queued (in O(1): the slots are left as they are, out of reach).
    pub fn clear(&mut self) {
        self.head = 0;
        self.len = 0;
    }

    /// The queued values, oldest first.
    pub fn iter(&self) -> impl Iterator<Item = &T> + '_ {
        (0..self.len).filter_map(move |i| self.buf[(self.head + i) % N].as_ref())
    }
}

#[cfg(test)]
mod tests {
    use std::collections::VecDeque;

    use proptest::prelude::*;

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
        assert!(q.is_full());
        assert!(!q.push(f(4)), "full");
        assert_eq!(q.pop(), Some(f(1)));
        assert!(!q.push_all(&[f(5), f(6)]), "only one slot free");
        assert_eq!(q.len(), 2);
        q.clear();
        assert!(q.is_empty() && q.pop().is_none());
    }

    #[test]
    fn a_limit_below_the_capacity_refuses_past_the_limit_and_one_above_is_the_capacity() {
        let mut r = Ring::<u8, 8>::with_limit(2);
        assert_eq!((r.capacity(), r.free()), (2, 2));
        assert!(r.push(1) && r.push(2));
        assert!(!r.push(3), "limit reached");
        assert!(!r.push_all(&[3]));
        assert_eq!(Ring::<u8, 8>::with_limit(100).capacity(), 8);
        assert_eq!(Ring::<u8, 8>::with_limit(0).free(), 0);
    }

    #[test]
    fn pop_into_takes_what_fits_and_peek_leaves_the_value_in_place() {
        let mut r = Ring::<u8, 4>::new();
        assert!(r.push_all(&[1, 2, 3]));
        assert_eq!(r.peek(), Some(&1));
        assert_eq!(r.len(), 3);
        let mut out = [0u8; 2];
        assert_eq!(r.pop_into(&mut out), 2);
        assert_eq!(out, [1, 2]);
        let mut out = [0u8; 4];
        assert_eq!(r.pop_into(&mut out), 1);
        assert_eq!(out, [3, 0, 0, 0]);
        assert_eq!(r.peek(), None);
    }

    #[derive(Debug, Clone)]
    enum Op {
        Push(u16),
        PushAll(Vec<u16>),
        Pop,
        PopInto(usize),
        Clear,
    }

    fn op() -> impl Strategy<Value = Op> {
        prop_oneof![
            4 => any::<u16>().prop_map(Op::Push),
            2 => prop::collection::vec(any::<u16>(), 0..7).prop_map(Op::PushAll),
            4 => Just(Op::Pop),
            1 => (0usize..7).prop_map(Op::PopInto),
            1 => Just(Op::Clear),
        ]
    }

    proptest! {
        /// Every operation gives what a `VecDeque` bounded at the same limit gives, and the two
        /// hold the same values in the same order after each step.
        #[test]
        fn behaves_like_a_bounded_vecdeque(limit in 0usize..8, ops in prop::collection::vec(op(), 0..200)) {
            let mut ring = Ring::<u16, 5>::with_limit(limit);
            let cap = limit.min(5);
            let mut model: VecDeque<u16> = VecDeque::new();
            for op in ops {
                match op {
                    Op::Push(v) => {
                        let fits = model.len() < cap;
                        if fits {
                            model.push_back(v);
                        }
                        prop_assert_eq!(ring.push(v), fits);
                    }
                    Op::PushAll(vs) => {
                        let fits = model.len() + vs.len() <= cap;
                        if fits {
                            model.extend(&vs);
                        }
                        prop_assert_eq!(ring.push_all(&vs), fits);
                    }
                    Op::Pop => prop_assert_eq!(ring.pop(), model.pop_front()),
                    Op::PopInto(n) => {
                        let mut out = vec![0u16; n];
                        let got = ring.pop_into(&mut out);
                        let want: Vec<u16> = (0..n).map_while(|_| model.pop_front()).collect();
                        prop_assert_eq!(&out[..got], &want[..]);
                    }
                    Op::Clear => {
                        ring.clear();
                        model.clear();
                    }
                }
                prop_assert_eq!(ring.len(), model.len());
                prop_assert_eq!(ring.is_empty(), model.is_empty());
                prop_assert_eq!(ring.free(), cap - model.len());
                prop_assert_eq!(ring.is_full(), model.len() == cap);
                prop_assert_eq!(ring.peek(), model.front());
                prop_assert!(ring.iter().eq(model.iter()));
            }
        }
    }
}
