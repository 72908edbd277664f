//! The CAN bus interface the controller talks through, whatever the backend.

pub mod bridge;
pub mod cannelloni;
pub mod serial;
pub mod slcan;
#[cfg(target_os = "linux")]
pub mod socketcan;
pub mod spec;
pub mod virtual_bus;

use firmware_sim::util::frame::CanFrame;
use firmware_sim::util::time::SimTime;

/// A frame taken off the bus, with the time it arrived.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Received {
    /// The frame.
    pub frame: CanFrame,
    /// When it was delivered to this endpoint, on the run's timeline.
    pub timestamp: SimTime,
}

/// Errors of the bus boundary.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum BusError {
    /// The transmit queue is full; the frame was not sent and is counted as rejected.
    #[error(
        "transmit queue full ({capacity} frames waiting); the frame was not sent: send fewer \
         frames per tick or raise the queue capacity"
    )]
    QueueFull {
        /// Capacity of the full queue, in frames.
        capacity: usize,
    },
    /// The controller has gone bus-off after too many errors; it must be restarted.
    #[error(
        "the CAN controller is bus-off; check wiring and termination, then restart the interface"
    )]
    BusOff,
    /// An endpoint handle that does not belong to this bus.
    #[error("endpoint {index} does not exist on this bus of {endpoints} endpoints")]
    UnknownEndpoint {
        /// The index asked for.
        index: usize,
        /// How many endpoints the bus has.
        endpoints: usize,
    },
    /// A bus configuration field is out of its bounds.
    #[error("invalid bus configuration: `{field}` = {value}: {reason}")]
    InvalidConfig {
        /// Name of the offending field, as spelled in the configuration file.
        field: &'static str,
        /// The rejected value, printed.
        value: String,
        /// What the bounds are.
        reason: &'static str,
    },
    /// An I/O error from an operating-system backend (e.g. a SocketCAN socket).
    #[error("CAN I/O error: {0}")]
    Io(#[from] std::io::Error),
}

/// A CAN interface: one frame at a time in each direction, never blocking.
///
/// Shaped after `embedded_can`'s blocking/non-blocking `Can` traits: one required method per
/// direction ([`CanBus::transmit`], [`CanBus::receive`]) and helpers with default bodies on
/// top. Neither direction blocks: `receive` returns `Ok(None)` when nothing is waiting, and
/// `transmit` returns [`BusError::QueueFull`] rather than wait for room. Each received frame
/// comes with its receive timestamp as data ([`Received`]), as socketcan's
/// `read_frame_with_timestamps` does, so the controller never reads a clock itself.
pub trait CanBus {
    /// Queue `frame` for transmission. Errors when it cannot be queued now (the frame is then
    /// not sent).
    fn transmit(&mut self, frame: &CanFrame) -> Result<(), BusError>;

    /// Take the oldest frame waiting for this endpoint, or `Ok(None)` when there is none.
    fn receive(&mut self) -> Result<Option<Received>, BusError>;

    /// Transmit `frames` in order, stopping at the first error (the frames before it were
    /// sent, the failing one and those after it were not).
    fn transmit_all(&mut self, frames: &[CanFrame]) -> Result<(), BusError> {
        frames.iter().try_for_each(|f| self.transmit(f))
    }

    /// Receive into `out` until it is full or nothing is waiting; returns how many were
    /// written to the front of `out`. Frames beyond `out.len()` stay queued.
    fn drain_into(&mut self, out: &mut [Received]) -> Result<usize, BusError> {
        let mut n = 0;
        while n < out.len() {
            match self.receive()? {
                Some(r) => {
                    out[n] = r;
                    n += 1;
                }
                None => break,
            }
        }
        Ok(n)
    }

    /// Receive everything waiting, handing each frame to `f`; returns how many there were.
    fn for_each_received<F: FnMut(Received)>(&mut self, mut f: F) -> Result<usize, BusError>
    where
        Self: Sized,
    {
        let mut n = 0;
        while let Some(r) = self.receive()? {
            f(r);
            n += 1;
        }
        Ok(n)
    }
}

impl<B: CanBus + ?Sized> CanBus for &mut B {
    fn transmit(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        (**self).transmit(frame)
    }

    fn receive(&mut self) -> Result<Option<Received>, BusError> {
        (**self).receive()
    }
}
