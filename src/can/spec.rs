//! Bus specifications: the one-word strings that name a CAN backend on the command line.
//!
//! | spec | backend |
//! |---|---|
//! | `virtual` | the in-process [`VirtualBus`](crate::can::virtual_bus::VirtualBus) (simulated time) |
//! | `socketcan:IFACE` | a Linux SocketCAN interface, e.g. `socketcan:vcan0`, `socketcan:can0` |
//! | `slcan:PORT[@BAUD]` | an SLCAN (Lawicel) USB-CAN adapter on a serial port, e.g. `slcan:/dev/ttyACM0@115200` |
//! | `slcan-tcp:HOST:PORT` | an SLCAN adapter behind a TCP socket (python-can's `socket://HOST:PORT`) |
//! | `cannelloni:LOCALPORT@HOST:PORT` | CAN over UDP to a cannelloni 2.x peer, e.g. `cannelloni:20000@127.0.0.1:20001` |
//!
//! `BAUD` is the serial line rate, not the CAN bit rate (that is the SLCAN `S` command, set
//! from [`BusConfig`](crate::can::slcan::transport::BusConfig)). It defaults to 115 200 baud, python-can's
//! default: USB-CDC adapters (CANable, USBtin) ignore it, and UART adapters need whatever their
//! firmware was built for. An IPv6 host is written in brackets: `slcan-tcp:[::1]:5000`.
//! `LOCALPORT` 0 picks any free port (useful in tests only: the peer must know the port).

use std::fmt;
use std::str::FromStr;

use firmware_sim::util::frame::CanFrame;
use firmware_sim::util::time::SimTime;
use serde::{Deserialize, Serialize};

use crate::can::BusError;
use crate::can::CanBus;
use crate::can::Received;
use crate::can::bridge::IoConfig;
use crate::can::bridge::LinkStatus;
use crate::can::bridge::LinkStatusHandle;
use crate::can::bridge::RingBus;
use crate::can::bridge::TransportError;
use crate::can::cannelloni;
use crate::can::slcan;
use crate::can::socketcan;

/// Default serial line rate of `slcan:PORT` without `@BAUD`, in baud.
pub const SLCAN_DEFAULT_TTY_BAUD: u32 = 115_200;

/// Lowest serial line rate accepted in `slcan:PORT@BAUD`.
pub const SLCAN_MIN_TTY_BAUD: u32 = 1_200;

/// Highest serial line rate accepted in `slcan:PORT@BAUD` (the top of `slcand -S`).
pub const SLCAN_MAX_TTY_BAUD: u32 = 4_000_000;

/// Longest Linux network interface name (`IFNAMSIZ` - 1).
pub const IFACE_NAME_MAX: usize = 15;

/// A parsed bus specification; [`fmt::Display`] writes it back in the same syntax.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum BusSpec {
    /// `virtual`: the in-process virtual bus.
    Virtual,
    /// `socketcan:IFACE`.
    SocketCan {
        /// Interface name, 1..=15 bytes, e.g. `vcan0`.
        iface: String,
    },
    /// `slcan:PORT[@BAUD]`.
    Slcan {
        /// Serial port path, e.g. `/dev/ttyACM0` or a pty such as `/dev/pts/3`.
        port: String,
        /// Serial line rate in baud; default [`SLCAN_DEFAULT_TTY_BAUD`].
        baud: u32,
    },
    /// `slcan-tcp:HOST:PORT`.
    SlcanTcp {
        /// Host name or address (without brackets for IPv6).
        host: String,
        /// TCP port, 1..=65535.
        port: u16,
    },
    /// `cannelloni:LOCALPORT@HOST:PORT`.
    Cannelloni {
        /// Local UDP port to bind; 0 for any free port.
        local_port: u16,
        /// The peer's host name or address (without brackets for IPv6).
        remote_host: String,
        /// The peer's UDP port, 1..=65535.
        remote_port: u16,
    },
}

/// A bus spec that could not be parsed: which one, what was wrong and what was expected.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("bad bus spec `{spec}`: {problem}; expected {expected}")]
#[non_exhaustive]
pub struct BusSpecError {
    /// The spec as given.
    pub spec: String,
    /// What was wrong with it.
    pub problem: String,
    /// The accepted syntax, with an example.
    pub expected: &'static str,
}

const EXPECT_ANY: &str = "one of `virtual`, `socketcan:IFACE`, `slcan:PORT[@BAUD]`, \
                          `slcan-tcp:HOST:PORT`, `cannelloni:LOCALPORT@HOST:PORT`";
const EXPECT_SOCKETCAN: &str =
    "`socketcan:IFACE` with a 1-15 character interface name, e.g. `socketcan:vcan0`";
const EXPECT_SLCAN: &str =
    "`slcan:PORT[@BAUD]`, e.g. `slcan:/dev/ttyACM0` or `slcan:/dev/ttyUSB0@921600`";
const EXPECT_SLCAN_TCP: &str = "`slcan-tcp:HOST:PORT`, e.g. `slcan-tcp:127.0.0.1:5000`";
const EXPECT_CANNELLONI: &str =
    "`cannelloni:LOCALPORT@HOST:PORT`, e.g. `cannelloni:20000@192.168.1.2:20000`";

impl BusSpec {
    /// True for `virtual` (no operating-system backend to open).
    pub fn is_virtual(&self) -> bool {
        matches!(self, BusSpec::Virtual)
    }

    /// The scheme word before the first `:` (`virtual`, `socketcan`, `slcan`, `slcan-tcp`,
    /// `cannelloni`).
    pub fn scheme(&self) -> &'static str {
        match self {
            BusSpec::Virtual => "virtual",
            BusSpec::SocketCan { .. } => "socketcan",
            BusSpec::Slcan { .. } => "slcan",
            BusSpec::SlcanTcp { .. } => "slcan-tcp",
            BusSpec::Cannelloni { .. } => "cannelloni",
        }
    }
}

fn err(spec: &str, problem: impl Into<String>, expected: &'static str) -> BusSpecError {
    BusSpecError {
        spec: spec.to_owned(),
        problem: problem.into(),
        expected,
    }
}

/// Splits `HOST:PORT` at the last colon; an IPv6 host must be bracketed.
fn host_port<'a>(
    spec: &str,
    s: &'a str,
    expected: &'static str,
    what: &str,
) -> Result<(&'a str, u16), BusSpecError> {
    let (host, port) = if let Some(rest) = s.strip_prefix('[') {
        let Some((host, after)) = rest.split_once(']') else {
            return Err(err(
                spec,
                format!("{what} `{s}` opens `[` without `]`"),
                expected,
            ));
        };
        let Some(port) = after.strip_prefix(':') else {
            return Err(err(
                spec,
                format!("{what} `{s}` has no `:PORT` after `]`"),
                expected,
            ));
        };
        (host, port)
    } else {
        let Some((host, port)) = s.rsplit_once(':') else {
            return Err(err(spec, format!("{what} `{s}` has no `:PORT`"), expected));
        };
        if host.contains(':') {
            return Err(err(
                spec,
                format!("{what} host `{host}` contains `:`; write an IPv6 address in brackets"),
                expected,
            ));
        }
        (host, port)
    };
    if host.is_empty() {
        return Err(err(spec, format!("{what} has an empty host"), expected));
    }
    if host.chars().any(char::is_whitespace) {
        return Err(err(
            spec,
            format!("{what} host `{host}` contains whitespace"),
            expected,
        ));
    }
    let port = parse_port(spec, port, expected, what)?;
    if port == 0 {
        return Err(err(
            spec,
            format!("{what} port is 0; it must be 1..=65535"),
            expected,
        ));
    }
    Ok((host, port))
}

fn parse_port(
    spec: &str,
    s: &str,
    expected: &'static str,
    what: &str,
) -> Result<u16, BusSpecError> {
    if s.is_empty() || !s.bytes().all(|b| b.is_ascii_digit()) {
        return Err(err(
            spec,
            format!("{what} port `{s}` is not a number 0..=65535"),
            expected,
        ));
    }
    s.parse::<u16>()
        .map_err(|_| err(spec, format!("{what} port `{s}` is above 65535"), expected))
}

impl FromStr for BusSpec {
    type Err = BusSpecError;

    fn from_str(spec: &str) -> Result<Self, Self::Err> {
        if spec == "virtual" {
            return Ok(BusSpec::Virtual);
        }
        let Some((scheme, rest)) = spec.split_once(':') else {
            return Err(err(spec, "unknown backend", EXPECT_ANY));
        };
        match scheme {
            "socketcan" => parse_socketcan(spec, rest),
            "slcan" => parse_slcan(spec, rest),
            "slcan-tcp" => {
                let (host, port) = host_port(spec, rest, EXPECT_SLCAN_TCP, "address")?;
                Ok(BusSpec::SlcanTcp {
                    host: host.to_owned(),
                    port,
                })
            }
            "cannelloni" => parse_cannelloni(spec, rest),
            other => Err(err(spec, format!("unknown backend `{other}`"), EXPECT_ANY)),
        }
    }
}

/// `socketcan:IFACE`, `iface` being what follows the colon of `spec`.
fn parse_socketcan(spec: &str, iface: &str) -> Result<BusSpec, BusSpecError> {
    if iface.is_empty() || iface.len() > IFACE_NAME_MAX {
        return Err(err(
            spec,
            format!("interface name is {} bytes long", iface.len()),
            EXPECT_SOCKETCAN,
        ));
    }
    if iface == "."
        || iface == ".."
        || !iface
            .bytes()
            .all(|b| b.is_ascii_graphic() && b != b'/' && b != b':')
    {
        return Err(err(
            spec,
            format!("`{iface}` is not a valid interface name (no `/`, `:` or spaces)"),
            EXPECT_SOCKETCAN,
        ));
    }
    Ok(BusSpec::SocketCan {
        iface: iface.to_owned(),
    })
}

/// `slcan:PORT[@BAUD]`, `rest` being what follows the colon of `spec`.
fn parse_slcan(spec: &str, rest: &str) -> Result<BusSpec, BusSpecError> {
    let (port, baud) = match rest.rsplit_once('@') {
        Some((port, baud)) => {
            let value = baud
                .parse::<u32>()
                .ok()
                .filter(|b| (SLCAN_MIN_TTY_BAUD..=SLCAN_MAX_TTY_BAUD).contains(b));
            let Some(value) = value else {
                return Err(err(
                    spec,
                    format!("baud `{baud}` is not a number 1200..=4000000"),
                    EXPECT_SLCAN,
                ));
            };
            (port, value)
        }
        None => (rest, SLCAN_DEFAULT_TTY_BAUD),
    };
    if port.is_empty() {
        return Err(err(spec, "the serial port is missing", EXPECT_SLCAN));
    }
    if port.chars().any(|c| c.is_whitespace() || c.is_control()) {
        return Err(err(
            spec,
            format!("serial port `{port}` contains whitespace"),
            EXPECT_SLCAN,
        ));
    }
    Ok(BusSpec::Slcan {
        port: port.to_owned(),
        baud,
    })
}

/// `cannelloni:LOCALPORT@HOST:PORT`, `rest` being what follows the colon of `spec`.
fn parse_cannelloni(spec: &str, rest: &str) -> Result<BusSpec, BusSpecError> {
    let Some((local, remote)) = rest.split_once('@') else {
        return Err(err(
            spec,
            "no `@` between the local port and the peer",
            EXPECT_CANNELLONI,
        ));
    };
    let local_port = parse_port(spec, local, EXPECT_CANNELLONI, "local")?;
    let (host, remote_port) = host_port(spec, remote, EXPECT_CANNELLONI, "peer")?;
    Ok(BusSpec::Cannelloni {
        local_port,
        remote_host: host.to_owned(),
        remote_port,
    })
}

fn write_host(f: &mut fmt::Formatter<'_>, host: &str) -> fmt::Result {
    if host.contains(':') {
        write!(f, "[{host}]")
    } else {
        f.write_str(host)
    }
}

impl fmt::Display for BusSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            BusSpec::Virtual => f.write_str("virtual"),
            BusSpec::SocketCan { iface } => write!(f, "socketcan:{iface}"),
            BusSpec::Slcan { port, baud } => write!(f, "slcan:{port}@{baud}"),
            BusSpec::SlcanTcp { host, port } => {
                f.write_str("slcan-tcp:")?;
                write_host(f, host)?;
                write!(f, ":{port}")
            }
            BusSpec::Cannelloni {
                local_port,
                remote_host,
                remote_port,
            } => {
                write!(f, "cannelloni:{local_port}@")?;
                write_host(f, remote_host)?;
                write!(f, ":{remote_port}")
            }
        }
    }
}

/// Settings of every real backend, for [`open_bus`]; each backend reads its own part.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BusOptions {
    /// The I/O thread and rings of the SLCAN and cannelloni backends.
    pub io: IoConfig,
    /// The SLCAN client (`slcan:`, `slcan-tcp:`).
    pub slcan: slcan::transport::BusConfig,
    /// The cannelloni endpoint (`cannelloni:`).
    pub cannelloni: cannelloni::transport::BusConfig,
    /// The SocketCAN socket (`socketcan:`).
    pub socketcan: socketcan::Config,
}

impl BusOptions {
    /// Checks every part.
    pub fn validate(&self) -> Result<(), TransportError> {
        self.io.validate()?;
        self.slcan.validate()?;
        self.cannelloni.validate()?;
        self.socketcan.validate()
    }
}

/// An opened real backend: whichever [`open_bus`] made, behind one [`CanBus`].
#[derive(Debug)]
#[non_exhaustive]
pub enum RealBus {
    /// A SocketCAN socket, read and written on the calling thread (non-blocking).
    SocketCan(socketcan::Bus),
    /// A serial, TCP or UDP transport behind the ring bridge.
    Bridged(RingBus),
}

impl RealBus {
    /// The backend's status.
    pub fn status(&self) -> LinkStatus {
        match self {
            RealBus::SocketCan(b) => b.status(),
            RealBus::Bridged(b) => b.status(),
        }
    }

    /// At the end of a run: waits up to `timeout` for a bridged backend's I/O thread to take
    /// every queued frame (see [`RingBus::drain_tx`]); SocketCAN writes on the calling thread
    /// and has nothing queued. True when nothing is left.
    pub fn drain_tx(&self, timeout: std::time::Duration) -> bool {
        match self {
            RealBus::SocketCan(_) => true,
            RealBus::Bridged(b) => b.drain_tx(timeout),
        }
    }

    /// A handle a supervisor thread can read the status through.
    pub fn status_handle(&self) -> LinkStatusHandle {
        match self {
            RealBus::SocketCan(b) => b.status_handle(),
            RealBus::Bridged(b) => b.status_handle(),
        }
    }

    /// Sets the run origin (`CLOCK_MONOTONIC` ns) receive timestamps count from.
    pub fn set_origin_ns(&mut self, origin_ns: u64) {
        match self {
            RealBus::SocketCan(b) => b.set_origin_ns(origin_ns),
            RealBus::Bridged(b) => b.set_origin_ns(origin_ns),
        }
    }

    /// Sets the run origin so that this instant is `now` on the run's timeline.
    pub fn align_to(&mut self, now: SimTime) {
        match self {
            RealBus::SocketCan(b) => b.align_to(now),
            RealBus::Bridged(b) => b.align_to(now),
        }
    }
}

impl CanBus for RealBus {
    fn transmit(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        match self {
            RealBus::SocketCan(b) => b.transmit(frame),
            RealBus::Bridged(b) => b.transmit(frame),
        }
    }

    fn receive(&mut self) -> Result<Option<Received>, BusError> {
        match self {
            RealBus::SocketCan(b) => b.receive(),
            RealBus::Bridged(b) => b.receive(),
        }
    }
}

/// Opens the backend `spec` names, as the bench side (the controller's end of the bus).
///
/// `origin_ns` is the run origin in `CLOCK_MONOTONIC` nanoseconds ([`monotonic_ns`](crate::runtime::clock::monotonic_ns)
/// at run start); receive timestamps count from it (see [`RealBus::align_to`] to line it up
/// with the executor clock later). The device (emulator) side of the same bus opens the mirror
/// spec: the same `socketcan:IFACE`, `cannelloni:` with the ports swapped, or an
/// [`SlcanServer`](crate::can::slcan::transport::Server) for the SLCAN specs. `virtual` has no backend:
/// [`TransportError::NotABackend`].
pub fn open_bus(
    spec: &BusSpec,
    options: &BusOptions,
    origin_ns: u64,
) -> Result<RealBus, TransportError> {
    options.validate()?;
    match spec {
        BusSpec::Virtual => Err(TransportError::NotABackend),
        BusSpec::SocketCan { iface } => {
            socketcan::Bus::open(iface, &options.socketcan, origin_ns).map(RealBus::SocketCan)
        }
        BusSpec::Slcan { port, baud } => {
            slcan::transport::open_serial(port, *baud, &options.slcan, &options.io, origin_ns)
                .map(RealBus::Bridged)
        }
        BusSpec::SlcanTcp { host, port } => {
            slcan::transport::open_tcp(host, *port, &options.slcan, &options.io, origin_ns)
                .map(RealBus::Bridged)
        }
        BusSpec::Cannelloni {
            local_port,
            remote_host,
            remote_port,
        } => cannelloni::transport::open(
            *local_port,
            remote_host,
            *remote_port,
            &options.cannelloni,
            &options.io,
            origin_ns,
        )
        .map(|(bus, _local)| RealBus::Bridged(bus)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(s: &str) -> Result<BusSpec, BusSpecError> {
        s.parse()
    }

    #[test]
    fn parses_every_scheme() {
        let cases: &[(&str, BusSpec)] = &[
            ("virtual", BusSpec::Virtual),
            (
                "socketcan:vcan0",
                BusSpec::SocketCan {
                    iface: "vcan0".into(),
                },
            ),
            (
                "slcan:/dev/ttyACM0",
                BusSpec::Slcan {
                    port: "/dev/ttyACM0".into(),
                    baud: 115_200,
                },
            ),
            (
                "slcan:/dev/ttyUSB0@921600",
                BusSpec::Slcan {
                    port: "/dev/ttyUSB0".into(),
                    baud: 921_600,
                },
            ),
            (
                "slcan-tcp:127.0.0.1:5000",
                BusSpec::SlcanTcp {
                    host: "127.0.0.1".into(),
                    port: 5000,
                },
            ),
            (
                "slcan-tcp:[::1]:5000",
                BusSpec::SlcanTcp {
                    host: "::1".into(),
                    port: 5000,
                },
            ),
            (
                "slcan-tcp:bench-pi.local:7",
                BusSpec::SlcanTcp {
                    host: "bench-pi.local".into(),
                    port: 7,
                },
            ),
            (
                "cannelloni:20000@192.168.1.2:20001",
                BusSpec::Cannelloni {
                    local_port: 20000,
                    remote_host: "192.168.1.2".into(),
                    remote_port: 20001,
                },
            ),
            (
                "cannelloni:0@[fe80::1]:20000",
                BusSpec::Cannelloni {
                    local_port: 0,
                    remote_host: "fe80::1".into(),
                    remote_port: 20000,
                },
            ),
        ];
        for (s, want) in cases {
            assert_eq!(parse(s).as_ref(), Ok(want), "{s}");
        }
    }

    #[test]
    fn display_round_trips() {
        for s in [
            "virtual",
            "socketcan:can0",
            "slcan:/dev/pts/4@115200",
            "slcan-tcp:[::1]:5000",
            "slcan-tcp:localhost:5000",
            "cannelloni:20000@[::1]:20001",
            "cannelloni:1@10.0.0.1:2",
        ] {
            let spec = parse(s).unwrap();
            assert_eq!(spec.to_string(), s);
            assert_eq!(parse(&spec.to_string()), Ok(spec));
        }
    }

    #[test]
    fn bad_specs_name_the_spec_and_the_expected_syntax() {
        // (spec, words the problem must mention, expected-syntax marker)
        let cases: &[(&str, &str, &str)] = &[
            ("", "unknown backend", "one of"),
            ("vcan0", "unknown backend", "one of"),
            ("can:vcan0", "unknown backend `can`", "one of"),
            ("Virtual", "unknown backend", "one of"),
            ("virtual:", "unknown backend `virtual`", "one of"),
            ("socketcan:", "0 bytes", "socketcan:IFACE"),
            ("socketcan:abcdefghijklmnop", "16 bytes", "socketcan:IFACE"),
            (
                "socketcan:vcan/0",
                "not a valid interface name",
                "socketcan:IFACE",
            ),
            (
                "socketcan:v can",
                "not a valid interface name",
                "socketcan:IFACE",
            ),
            (
                "socketcan:..",
                "not a valid interface name",
                "socketcan:IFACE",
            ),
            ("slcan:", "serial port is missing", "slcan:PORT[@BAUD]"),
            (
                "slcan:@115200",
                "serial port is missing",
                "slcan:PORT[@BAUD]",
            ),
            ("slcan:/dev/ttyACM0@", "baud ``", "slcan:PORT[@BAUD]"),
            (
                "slcan:/dev/ttyACM0@fast",
                "baud `fast`",
                "slcan:PORT[@BAUD]",
            ),
            ("slcan:/dev/ttyACM0@300", "baud `300`", "slcan:PORT[@BAUD]"),
            (
                "slcan:/dev/ttyACM0@9000000",
                "baud `9000000`",
                "slcan:PORT[@BAUD]",
            ),
            ("slcan:/dev/tty ACM0", "whitespace", "slcan:PORT[@BAUD]"),
            ("slcan-tcp:", "has no `:PORT`", "slcan-tcp:HOST:PORT"),
            (
                "slcan-tcp:localhost",
                "has no `:PORT`",
                "slcan-tcp:HOST:PORT",
            ),
            ("slcan-tcp::5000", "empty host", "slcan-tcp:HOST:PORT"),
            ("slcan-tcp:host:0", "port is 0", "slcan-tcp:HOST:PORT"),
            ("slcan-tcp:host:70000", "above 65535", "slcan-tcp:HOST:PORT"),
            ("slcan-tcp:host:-1", "not a number", "slcan-tcp:HOST:PORT"),
            ("slcan-tcp:::1:5000", "brackets", "slcan-tcp:HOST:PORT"),
            ("slcan-tcp:[::1:5000", "without `]`", "slcan-tcp:HOST:PORT"),
            (
                "slcan-tcp:[::1]5000",
                "no `:PORT` after",
                "slcan-tcp:HOST:PORT",
            ),
            (
                "cannelloni:20000",
                "no `@`",
                "cannelloni:LOCALPORT@HOST:PORT",
            ),
            (
                "cannelloni:x@h:1",
                "local port `x`",
                "cannelloni:LOCALPORT@HOST:PORT",
            ),
            (
                "cannelloni:@h:1",
                "local port ``",
                "cannelloni:LOCALPORT@HOST:PORT",
            ),
            (
                "cannelloni:1@h",
                "peer `h` has no `:PORT`",
                "cannelloni:LOCALPORT@HOST:PORT",
            ),
            (
                "cannelloni:1@h:0",
                "peer port is 0",
                "cannelloni:LOCALPORT@HOST:PORT",
            ),
            (
                "cannelloni:99999@h:1",
                "above 65535",
                "cannelloni:LOCALPORT@HOST:PORT",
            ),
        ];
        for (spec, problem, expected) in cases {
            let e = parse(spec).expect_err(spec);
            let msg = e.to_string();
            assert_eq!(e.spec, *spec);
            assert!(
                msg.starts_with(&format!("bad bus spec `{spec}`: ")),
                "{msg}"
            );
            assert!(e.problem.contains(problem), "{spec}: {msg}");
            assert!(e.expected.contains(expected), "{spec}: {msg}");
            assert!(!msg.contains('\n'), "{msg}");
        }
    }
}
