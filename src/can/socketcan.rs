//! The SocketCAN backend (`socketcan:IFACE`): a raw CAN socket on a Linux interface such as
//! `vcan0` or a real `can0`, through the `socketcan` crate.
//!
//! Unlike the serial and UDP backends this one needs no I/O thread: the socket is
//! non-blocking and the kernel's socket queues are the rings. `transmit` is one `write(2)`,
//! `receive` one `recvmsg(2)`; both return at once and neither allocates.
//!
//! * **Timestamps.** `SO_TIMESTAMPNS` makes the kernel stamp each frame when it enters the
//!   socket layer. That stamp is wall-clock (`CLOCK_REALTIME`) time; it is moved onto the
//!   `CLOCK_MONOTONIC` time base by its age at read time (both clocks read back to back), then
//!   made relative to the run origin, so it compares with the executor's `RealClock`.
//! * **Filters.** The kernel drops frames the controller does not need: by default the arm's
//!   ids 0x100-0x18F (commands 0x100-0x10F, status 0x180-0x18F) and the NETCANOEM sensor's
//!   `(base << 4) | opcode` ids (0x200-0x20F for the default base 0x20), standard frames
//!   only ([`Config`]).
//! * **Bus errors.** Error frames (`CAN_ERR_FLAG`) are requested from the kernel; each is
//!   counted and its controller-state bits move [`LinkStatus::bus_state`](crate::can::bridge::LinkStatus)
//!   between error active, warning, passive and bus-off. While the controller is bus-off,
//!   `receive` returns [`BusError::BusOff`] (once queued frames are taken) and so does
//!   `transmit`, until the kernel reports a restart.
//!
//! This machine's kernel has no CAN support at all (`socket(AF_CAN)` fails with
//! `EAFNOSUPPORT`); opening then fails with an error saying so and pointing at
//! `hil/vcan-vm/vm-run`, which boots a kernel with vcan under QEMU for the SocketCAN tests.

use std::io;
use std::sync::Arc;
use std::time::{Duration, SystemTime};

use firmware_sim::util::frame::CanFrame;
use firmware_sim::util::time::SimTime;
use rustix::io::Errno;
use rustix::net::{AddressFamily, Protocol, RawProtocol, SocketType, socket};
use serde::{Deserialize, Serialize};
use socketcan::{
    CanFilter, CanSocket, EmbeddedFrame, Frame as SocketCanFrameExt, Socket, SocketOptions,
};

use crate::can::BusError;
use crate::can::CanBus;
use crate::can::Received;
use crate::can::bridge::CanBusState;
use crate::can::bridge::LinkState;
use crate::can::bridge::Shared;
use crate::can::bridge::TransportError;
use crate::can::bridge::add;
use crate::runtime::clock::monotonic_ns;

/// Raw CAN sockets, protocol 1 of the `AF_CAN` family (`CAN_RAW` in linux/can.h).
const CAN_RAW: Protocol = Protocol::from_raw(match RawProtocol::new(1) {
    Some(raw) => raw,
    None => panic!("protocol numbers are non-zero"),
});
/// `can_id` flag of an extended (29-bit) frame.
const CAN_EFF_FLAG: u32 = 0x8000_0000;
/// Error-class bits of an error frame's `can_id` (linux/can/error.h).
const CAN_ERR_MASK: u32 = 0x1FFF_FFFF;
const CAN_ERR_CRTL: u32 = 0x0000_0004;
const CAN_ERR_BUSOFF: u32 = 0x0000_0040;
const CAN_ERR_RESTARTED: u32 = 0x0000_0100;
const CAN_ERR_CNT: u32 = 0x0000_0200;
/// Controller-problem bits in data byte 1 of a `CAN_ERR_CRTL` error frame.
const CAN_ERR_CRTL_RX_WARNING: u8 = 0x04;
const CAN_ERR_CRTL_TX_WARNING: u8 = 0x08;
const CAN_ERR_CRTL_RX_PASSIVE: u8 = 0x10;
const CAN_ERR_CRTL_TX_PASSIVE: u8 = 0x20;
const CAN_ERR_CRTL_ACTIVE: u8 = 0x40;

/// One receive filter on standard (11-bit) ids: a frame passes when
/// `frame_id & mask == id & mask`. Extended frames never pass.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CanIdFilter {
    /// The id to match, 0..=0x7FF.
    pub id: u16,
    /// Which id bits must match, 0..=0x7FF (0x7FF: exactly `id`; 0x7F0: 16 ids).
    pub mask: u16,
}

impl CanIdFilter {
    /// Whether a standard id passes this filter.
    pub fn matches(&self, id: u16) -> bool {
        id & self.mask == self.id & self.mask
    }

    fn to_kernel(self) -> CanFilter {
        CanFilter::new(u32::from(self.id), u32::from(self.mask) | CAN_EFF_FLAG)
    }
}

/// Configuration of a SocketCAN backend.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Receive every frame instead of only the protocol's ids. Default false.
    pub accept_all: bool,
    /// Base id of the NETCANOEM F/T sensor; its ids `(base << 4) | 0..=15` pass the filter.
    /// Default 0x20 (ids 0x200-0x20F); bounds 0..=0x7F.
    pub netcanoem_base: u8,
    /// Further filters, added to the protocol's. Default none; at most 16.
    pub extra_filters: Vec<CanIdFilter>,
    /// Ask the kernel for error frames and track the bus state. Default true.
    pub error_frames: bool,
    /// Also receive the frames this socket sent (`CAN_RAW_RECV_OWN_MSGS`). Default false.
    pub receive_own: bool,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            accept_all: false,
            netcanoem_base: 0x20,
            extra_filters: Vec::new(),
            error_frames: true,
            receive_own: false,
        }
    }
}

impl Config {
    /// Most entries in [`Config::extra_filters`].
    pub const MAX_EXTRA_FILTERS: usize = 16;

    /// Checks every field against its bounds.
    pub fn validate(&self) -> Result<(), TransportError> {
        if self.netcanoem_base > 0x7F {
            return Err(TransportError::InvalidConfig {
                field: "netcanoem_base",
                value: format!("{:#x}", self.netcanoem_base),
                reason: "must be 0..=0x7f so that (base << 4) | 15 is an 11-bit id",
            });
        }
        if self.extra_filters.len() > Self::MAX_EXTRA_FILTERS {
            return Err(TransportError::InvalidConfig {
                field: "extra_filters",
                value: format!("{} filters", self.extra_filters.len()),
                reason: "at most 16",
            });
        }
        for f in &self.extra_filters {
            if f.id > 0x7FF || f.mask > 0x7FF {
                return Err(TransportError::InvalidConfig {
                    field: "extra_filters",
                    value: format!("id {:#x} mask {:#x}", f.id, f.mask),
                    reason: "id and mask must be 11-bit (0..=0x7ff)",
                });
            }
        }
        Ok(())
    }

    /// The filters this configuration installs (empty when `accept_all`): arm commands and
    /// status 0x100-0x18F as 0x100/0x780 (0x100-0x17F) plus 0x180/0x7F0 (0x180-0x18F), the
    /// sensor's 16 ids, then the extra filters.
    pub fn filters(&self) -> Vec<CanIdFilter> {
        if self.accept_all {
            return Vec::new();
        }
        let mut v = vec![
            CanIdFilter {
                id: 0x100,
                mask: 0x780,
            },
            CanIdFilter {
                id: 0x180,
                mask: 0x7F0,
            },
            CanIdFilter {
                id: u16::from(self.netcanoem_base) << 4,
                mask: 0x7F0,
            },
        ];
        v.extend_from_slice(&self.extra_filters);
        v
    }
}

/// What one error frame says about the controller.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
struct ErrorReport {
    /// The state it moves the controller to, if it says.
    state: Option<CanBusState>,
    /// Transmit and receive error counters, if present.
    counters: Option<(u8, u8)>,
}

/// Decodes an error frame's class bits (`can_id`) and data (linux/can/error.h).
fn decode_error_frame(can_id: u32, data: &[u8]) -> ErrorReport {
    let class = can_id & CAN_ERR_MASK;
    let byte = |i: usize| data.get(i).copied().unwrap_or(0);
    let mut r = ErrorReport::default();
    if class & CAN_ERR_CNT != 0 {
        r.counters = Some((byte(6), byte(7)));
    }
    if class & CAN_ERR_BUSOFF != 0 {
        r.state = Some(CanBusState::BusOff);
        return r;
    }
    if class & CAN_ERR_CRTL != 0 {
        let c = byte(1);
        r.state = if c & (CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE) != 0 {
            Some(CanBusState::ErrorPassive)
        } else if c & (CAN_ERR_CRTL_RX_WARNING | CAN_ERR_CRTL_TX_WARNING) != 0 {
            Some(CanBusState::ErrorWarning)
        } else if c & CAN_ERR_CRTL_ACTIVE != 0 {
            Some(CanBusState::ErrorActive)
        } else {
            None
        };
    }
    if r.state.is_none() && class & CAN_ERR_RESTARTED != 0 {
        r.state = Some(CanBusState::ErrorActive);
    }
    r
}

/// Moves a wall-clock kernel stamp onto the monotonic time base: the frame's age at read time
/// (wall clock now minus stamp, 0 if the stamp is in the future) before the monotonic now.
fn kernel_stamp_to_monotonic(stamp_real_ns: u64, real_now_ns: u64, mono_now_ns: u64) -> u64 {
    mono_now_ns.saturating_sub(real_now_ns.saturating_sub(stamp_real_ns))
}

fn realtime_ns() -> u64 {
    SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

fn system_time_ns(t: SystemTime) -> Option<u64> {
    t.duration_since(SystemTime::UNIX_EPOCH)
        .ok()
        .map(|d: Duration| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

/// Whether this kernel can make CAN sockets at all.
fn af_can_available() -> bool {
    // The descriptor, if one is made, is closed at once when dropped.
    match socket(AddressFamily::CAN, SocketType::RAW, Some(CAN_RAW)) {
        Ok(_fd) => true,
        Err(e) => e != Errno::AFNOSUPPORT,
    }
}

/// Whether `e` is the operating-system error `errno`.
fn is_errno(e: &io::Error, errno: Errno) -> bool {
    Errno::from_io_error(e) == Some(errno)
}

const HINT_NO_AF_CAN: &str = "this kernel has no CAN support (AF_CAN unavailable, e.g. a \
    container or microVM kernel); run SocketCAN on a kernel with CAN, e.g. in the QEMU VM of \
    hil/vcan-vm (hil/vcan-vm/vm-run), or use the slcan or cannelloni backends";
const HINT_NO_IFACE: &str = "no such interface; create a virtual one with `ip link add dev \
    vcan0 type vcan && ip link set up vcan0` (as root), list CAN interfaces with `ip link show \
    type can`, or use the VM in hil/vcan-vm";
const HINT_SETUP: &str = "check that the interface is a CAN interface and is up (`ip link set \
    up IFACE`)";

fn open_error(iface: &str, source: io::Error) -> TransportError {
    let hint = if is_errno(&source, Errno::AFNOSUPPORT) || !af_can_available() {
        HINT_NO_AF_CAN
    } else if is_errno(&source, Errno::NODEV) {
        HINT_NO_IFACE
    } else {
        HINT_SETUP
    };
    TransportError::SocketCan {
        iface: iface.to_owned(),
        source,
        hint,
    }
}

/// A SocketCAN interface as a [`CanBus`]; see the module docs.
#[derive(Debug)]
pub struct Bus {
    socket: CanSocket,
    shared: Arc<Shared>,
    origin_ns: u64,
    tx_queue_frames: usize,
    bus_off: bool,
    error_counters: Option<(u8, u8)>,
}

impl Bus {
    /// Opens `iface` (e.g. `vcan0`) non-blocking, with kernel receive timestamps, the
    /// configured filters and error frames. `origin_ns` is the run origin in
    /// `CLOCK_MONOTONIC` nanoseconds.
    ///
    /// A missing interface or a kernel without CAN gives [`TransportError::SocketCan`]
    /// naming the interface and saying what to do.
    pub fn open(iface: &str, config: &Config, origin_ns: u64) -> Result<Self, TransportError> {
        config.validate()?;
        let err = |e| open_error(iface, e);
        let socket = CanSocket::open(iface).map_err(err)?;
        socket.set_nonblocking(true).map_err(err)?;
        socket.set_recv_timestamp(true).map_err(err)?;
        let filters = config.filters();
        if filters.is_empty() {
            socket.set_filter_accept_all().map_err(err)?;
        } else {
            let kernel: Vec<CanFilter> = filters.iter().map(|f| f.to_kernel()).collect();
            socket.set_filters(&kernel).map_err(err)?;
        }
        if config.error_frames {
            socket.set_error_filter_accept_all().map_err(err)?;
        } else {
            socket.set_error_filter_drop_all().map_err(err)?;
        }
        socket.set_recv_own_msgs(config.receive_own).map_err(err)?;
        let tx_queue_frames =
            std::fs::read_to_string(format!("/sys/class/net/{iface}/tx_queue_len"))
                .ok()
                .and_then(|s| s.trim().parse().ok())
                .unwrap_or(0);
        let shared = Arc::new(Shared::new(format!("socketcan:{iface}"), None));
        shared.set_state(LinkState::Up);
        shared.set_bus_state(CanBusState::ErrorActive);
        add(&shared.counters.connections, 1);
        Ok(Bus {
            socket,
            shared,
            origin_ns,
            tx_queue_frames,
            bus_off: false,
            error_counters: None,
        })
    }

    crate::can::bridge::origin_and_status_methods!();

    /// The last transmit and receive error counters an error frame reported.
    pub fn error_counters(&self) -> Option<(u8, u8)> {
        self.error_counters
    }

    fn handle_error_frame(&mut self, can_id: u32, data: &[u8]) {
        add(&self.shared.counters.error_frames, 1);
        let r = decode_error_frame(can_id, data);
        if let Some(c) = r.counters {
            self.error_counters = Some(c);
        }
        if let Some(state) = r.state {
            self.bus_off = state == CanBusState::BusOff;
            self.shared.set_bus_state(state);
        }
    }

    fn to_socketcan(frame: &CanFrame) -> Option<socketcan::CanFrame> {
        if frame.is_remote() {
            <socketcan::CanFrame as EmbeddedFrame>::new_remote(frame.id(), frame.dlc())
        } else {
            <socketcan::CanFrame as EmbeddedFrame>::new(frame.id(), frame.data())
        }
    }
}

impl CanBus for Bus {
    fn transmit(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        if self.bus_off {
            return Err(BusError::BusOff);
        }
        let Some(out) = Self::to_socketcan(frame) else {
            // CanFrame only holds valid classic frames, so this cannot happen; count it.
            add(&self.shared.counters.tx_dropped, 1);
            return Ok(());
        };
        match self.socket.write_frame(&out) {
            Ok(()) => {
                add(&self.shared.counters.frames_sent, 1);
                Ok(())
            }
            Err(e) if e.kind() == io::ErrorKind::WouldBlock || is_errno(&e, Errno::NOBUFS) => {
                // The kernel's transmit queue is this backend's ring.
                add(&self.shared.counters.tx_ring_full, 1);
                Err(BusError::QueueFull {
                    capacity: self.tx_queue_frames,
                })
            }
            Err(e) => {
                add(&self.shared.counters.io_errors, 1);
                Err(BusError::Io(e))
            }
        }
    }

    fn receive(&mut self) -> Result<Option<Received>, BusError> {
        loop {
            let (frame, stamps) = match self.socket.read_frame_with_timestamps() {
                Ok(r) => r,
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => {
                    return if self.bus_off {
                        Err(BusError::BusOff)
                    } else {
                        Ok(None)
                    };
                }
                Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                Err(e) => {
                    add(&self.shared.counters.io_errors, 1);
                    return Err(BusError::Io(e));
                }
            };
            let mono_now = monotonic_ns();
            let stamp = stamps
                .socket
                .and_then(system_time_ns)
                .map_or(mono_now, |s| {
                    kernel_stamp_to_monotonic(s, realtime_ns(), mono_now)
                });
            let converted = match &frame {
                socketcan::CanFrame::Error(e) => {
                    let id = e.id_word();
                    let mut data = [0u8; 8];
                    let d = EmbeddedFrame::data(e);
                    let n = d.len().min(8);
                    data[..n].copy_from_slice(&d[..n]);
                    self.handle_error_frame(id, &data);
                    continue;
                }
                socketcan::CanFrame::Data(f) => CanFrame::new(f.id(), f.data()),
                socketcan::CanFrame::Remote(f) => CanFrame::new_remote(f.id(), f.dlc()),
            };
            let Some(frame) = converted else {
                add(&self.shared.counters.bad_lines, 1);
                continue;
            };
            add(&self.shared.counters.frames_received, 1);
            return Ok(Some(Received {
                frame,
                timestamp: SimTime::from_nanos(stamp.saturating_sub(self.origin_ns)),
            }));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn error_frames_move_the_bus_state() {
        let cases: &[(u32, [u8; 8], Option<CanBusState>)] = &[
            (CAN_ERR_BUSOFF, [0; 8], Some(CanBusState::BusOff)),
            (
                CAN_ERR_CRTL,
                [0, CAN_ERR_CRTL_TX_PASSIVE, 0, 0, 0, 0, 0, 0],
                Some(CanBusState::ErrorPassive),
            ),
            (
                CAN_ERR_CRTL,
                [0, CAN_ERR_CRTL_RX_PASSIVE, 0, 0, 0, 0, 0, 0],
                Some(CanBusState::ErrorPassive),
            ),
            (
                CAN_ERR_CRTL,
                [0, CAN_ERR_CRTL_RX_WARNING, 0, 0, 0, 0, 0, 0],
                Some(CanBusState::ErrorWarning),
            ),
            (
                CAN_ERR_CRTL,
                [0, CAN_ERR_CRTL_TX_WARNING, 0, 0, 0, 0, 0, 0],
                Some(CanBusState::ErrorWarning),
            ),
            (
                CAN_ERR_CRTL,
                [0, CAN_ERR_CRTL_ACTIVE, 0, 0, 0, 0, 0, 0],
                Some(CanBusState::ErrorActive),
            ),
            // Controller overflow only: no state change.
            (CAN_ERR_CRTL, [0, 0x01, 0, 0, 0, 0, 0, 0], None),
            (CAN_ERR_RESTARTED, [0; 8], Some(CanBusState::ErrorActive)),
            // ACK error (0x20) alone says nothing about the state.
            (0x20, [0; 8], None),
        ];
        for (class, data, want) in cases {
            let id = class | 0x2000_0000; // CAN_ERR_FLAG is masked off
            assert_eq!(
                decode_error_frame(id, data).state,
                *want,
                "class {class:#x}"
            );
        }
        let r = decode_error_frame(CAN_ERR_CRTL | CAN_ERR_CNT, &[0, 0x20, 0, 0, 0, 0, 130, 7]);
        assert_eq!(r.counters, Some((130, 7)));
        assert_eq!(
            decode_error_frame(CAN_ERR_CNT, &[0; 3]).counters,
            Some((0, 0))
        );
    }

    #[test]
    fn kernel_stamps_keep_their_age_on_the_monotonic_base() {
        // A frame stamped 250 us before the wall-clock read is 250 us old on the monotonic
        // clock too.
        assert_eq!(
            kernel_stamp_to_monotonic(1_000_000, 1_250_000, 9_000_000),
            8_750_000
        );
        // A stamp from the future (clock stepped back) is taken as "now".
        assert_eq!(
            kernel_stamp_to_monotonic(2_000_000, 1_000_000, 9_000_000),
            9_000_000
        );
        // Ages beyond the monotonic origin saturate at 0.
        assert_eq!(kernel_stamp_to_monotonic(0, u64::MAX, 5), 0);
    }

    #[test]
    fn default_filters_pass_exactly_the_protocol_ids() {
        let filters = Config::default().filters();
        for id in 0u16..=0x7FF {
            let want = (0x100..=0x18F).contains(&id) || (0x200..=0x20F).contains(&id);
            assert_eq!(filters.iter().any(|f| f.matches(id)), want, "id {id:#x}");
        }
        let moved = Config {
            netcanoem_base: 0x31,
            extra_filters: vec![CanIdFilter {
                id: 0x7E0,
                mask: 0x7FF,
            }],
            ..Config::default()
        }
        .filters();
        assert!(moved.iter().any(|f| f.matches(0x31A)));
        assert!(!moved.iter().any(|f| f.matches(0x20A)));
        assert!(moved.iter().any(|f| f.matches(0x7E0)));
        assert!(
            Config {
                accept_all: true,
                ..Config::default()
            }
            .filters()
            .is_empty()
        );
    }

    #[test]
    fn invalid_socketcan_config_names_the_field() {
        let cases: &[(Config, &str)] = &[
            (
                Config {
                    netcanoem_base: 0x80,
                    ..Config::default()
                },
                "netcanoem_base",
            ),
            (
                Config {
                    extra_filters: vec![CanIdFilter {
                        id: 0x800,
                        mask: 0x7FF,
                    }],
                    ..Config::default()
                },
                "extra_filters",
            ),
            (
                Config {
                    extra_filters: vec![CanIdFilter {
                        id: 0x100,
                        mask: 0xFFFF,
                    }],
                    ..Config::default()
                },
                "extra_filters",
            ),
            (
                Config {
                    extra_filters: vec![CanIdFilter { id: 1, mask: 1 }; 17],
                    ..Config::default()
                },
                "extra_filters",
            ),
        ];
        for (cfg, field) in cases {
            match cfg.validate() {
                Err(TransportError::InvalidConfig { field: f, .. }) => assert_eq!(f, *field),
                other => panic!("{field}: {other:?}"),
            }
        }
        assert!(Config::default().validate().is_ok());
    }
}
