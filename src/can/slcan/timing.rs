//! Bit-rate codes, custom bit timing and the status flags byte.

use super::CR;
use serde::{Deserialize, Serialize};

/// What `S7` means; see the module docs for who uses which.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum S7 {
    /// 800 kbit/s: Lawicel, CanHacker, USBtin, CANable 2 (Nakakiyo), Linux kernel slcan.
    #[default]
    Lawicel800k,
    /// 750 kbit/s: CANable 1 firmware, python-can.
    Canable750k,
}

impl S7 {
    /// The bit rate S7 stands for under this convention.
    pub fn bitrate_bps(self) -> u32 {
        match self {
            S7::Lawicel800k => 800_000,
            S7::Canable750k => 750_000,
        }
    }
}

const BITRATES_BPS: [u32; 9] = [
    10_000, 20_000, 50_000, 100_000, 125_000, 250_000, 500_000, 0, 1_000_000,
];

/// A standard bit-rate code `S0`..`S8`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct BitrateCode(u8);

impl BitrateCode {
    /// The code `n` (0..=8), `None` above 8.
    pub fn new(n: u8) -> Option<Self> {
        (n <= 8).then_some(BitrateCode(n))
    }

    /// The code for `bitrate_bps` under `s7`, `None` when no code has that rate.
    pub fn from_bitrate_bps(bitrate_bps: u32, s7: S7) -> Option<Self> {
        (0u8..=8)
            .map(BitrateCode)
            .find(|c| c.bitrate_bps(s7) == bitrate_bps)
    }

    /// The digit `n` of `Sn`.
    pub fn code(self) -> u8 {
        self.0
    }

    /// The bit rate in bit/s under `s7`.
    pub fn bitrate_bps(self, s7: S7) -> u32 {
        if self.0 == 7 {
            s7.bitrate_bps()
        } else {
            BITRATES_BPS[usize::from(self.0.min(8))]
        }
    }

    /// The command bytes `Sn\r`.
    pub fn command(self) -> [u8; 3] {
        [b'S', b'0' + self.0, CR]
    }
}

/// Custom bit timing from an `s` command: its hex digits as register bytes. The layout is
/// device-specific (SJA1000 `BTR0 BTR1` for Lawicel and python-can, MCP2515 `CNF1..3` for
/// USBtin, prescaler/seg1/seg2/sjw for CANable 2), so it is stored, not interpreted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct CustomTiming {
    regs: [u8; 4],
    len: u8,
}

impl CustomTiming {
    /// From 2, 3 or 4 register bytes; `None` otherwise.
    pub fn new(registers: &[u8]) -> Option<Self> {
        if !(2..=4).contains(&registers.len()) {
            return None;
        }
        let mut regs = [0u8; 4];
        regs[..registers.len()].copy_from_slice(registers);
        Some(CustomTiming {
            regs,
            len: registers.len() as u8,
        })
    }

    /// The register bytes in command order.
    pub fn registers(&self) -> &[u8] {
        &self.regs[..usize::from(self.len)]
    }
}

/// The bit timing the host selected.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Timing {
    /// `Sn`.
    Standard(BitrateCode),
    /// `s` with register values.
    Custom(CustomTiming),
}

/// The status byte an `F` command reads (Lawicel layout as the CANable 2 firmware implements
/// it). The adapter clears it after each `F`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Hash)]
pub struct StatusFlags(pub u8);

impl StatusFlags {
    /// Bit 0: host-to-bus queue overflow (a send was dropped).
    pub const TX_OVERFLOW: StatusFlags = StatusFlags(0x01);
    /// Bit 1: bus-to-host overflow (a received frame or a reply was dropped).
    pub const RX_OVERFLOW: StatusFlags = StatusFlags(0x02);
    /// Bit 2: error warning (an error counter reached 96).
    pub const ERROR_WARNING: StatusFlags = StatusFlags(0x04);
    /// Bit 3: data overrun (a frame was lost by the controller).
    pub const DATA_OVERRUN: StatusFlags = StatusFlags(0x08);
    /// Bit 5: error passive (an error counter reached 128).
    pub const ERROR_PASSIVE: StatusFlags = StatusFlags(0x20);
    /// Bit 6: arbitration lost.
    pub const ARBITRATION_LOST: StatusFlags = StatusFlags(0x40);
    /// Bit 7: bus error (an error counter incremented).
    pub const BUS_ERROR: StatusFlags = StatusFlags(0x80);

    /// No flag set.
    pub const fn empty() -> Self {
        StatusFlags(0)
    }

    /// True when every bit of `other` is set here.
    pub fn contains(self, other: StatusFlags) -> bool {
        self.0 & other.0 == other.0
    }

    /// True when no bit is set.
    pub fn is_empty(self) -> bool {
        self.0 == 0
    }
}

impl core::ops::BitOr for StatusFlags {
    type Output = StatusFlags;
    fn bitor(self, rhs: Self) -> Self {
        StatusFlags(self.0 | rhs.0)
    }
}

impl core::ops::BitOrAssign for StatusFlags {
    fn bitor_assign(&mut self, rhs: Self) {
        self.0 |= rhs.0;
    }
}
