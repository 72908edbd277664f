//! Classic CAN frames, shaped after `embedded_can::Frame`.

pub use embedded_can::{ExtendedId, Id, StandardId};

/// A classic CAN 2.0 frame: 11- or 29-bit identifier, up to 8 data bytes, data or remote.
///
/// Fixed size and `Copy`, so frames move through rings and queues without allocating.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct CanFrame {
    id: Id,
    rtr: bool,
    dlc: u8,
    data: [u8; 8],
}

impl CanFrame {
    /// A data frame; `None` when `data` is longer than 8 bytes.
    pub fn new(id: impl Into<Id>, data: &[u8]) -> Option<Self> {
        if data.len() > 8 {
            return None;
        }
        let mut buf = [0u8; 8];
        buf[..data.len()].copy_from_slice(data);
        Some(CanFrame {
            id: id.into(),
            rtr: false,
            dlc: data.len() as u8,
            data: buf,
        })
    }

    /// A remote (RTR) frame with the given DLC (0..=8).
    pub fn new_remote(id: impl Into<Id>, dlc: usize) -> Option<Self> {
        if dlc > 8 {
            return None;
        }
        Some(CanFrame {
            id: id.into(),
            rtr: true,
            dlc: dlc as u8,
            data: [0; 8],
        })
    }

    /// A data frame with an 11-bit identifier; `None` when `raw > 0x7FF` or `data.len() > 8`.
    pub fn standard(raw: u16, data: &[u8]) -> Option<Self> {
        CanFrame::new(StandardId::new(raw)?, data)
    }

    /// A data frame with a 29-bit identifier; `None` when `raw > 0x1FFF_FFFF` or `data.len() > 8`.
    pub fn extended(raw: u32, data: &[u8]) -> Option<Self> {
        CanFrame::new(ExtendedId::new(raw)?, data)
    }

    /// The identifier.
    pub fn id(&self) -> Id {
        self.id
    }

    /// The raw identifier bits (11 or 29 bits, without flags).
    pub fn raw_id(&self) -> u32 {
        match self.id {
            Id::Standard(s) => u32::from(s.as_raw()),
            Id::Extended(e) => e.as_raw(),
        }
    }

    /// The 11-bit identifier, or `None` for an extended frame.
    pub fn standard_id(&self) -> Option<u16> {
        match self.id {
            Id::Standard(s) => Some(s.as_raw()),
            Id::Extended(_) => None,
        }
    }

    /// True for a 29-bit identifier.
    pub fn is_extended(&self) -> bool {
        matches!(self.id, Id::Extended(_))
    }

    /// True for a remote (RTR) frame.
    pub fn is_remote(&self) -> bool {
        self.rtr
    }

    /// Data length code (0..=8).
    pub fn dlc(&self) -> usize {
        usize::from(self.dlc)
    }

    /// The payload (empty for a remote frame).
    pub fn data(&self) -> &[u8] {
        if self.rtr {
            &[]
        } else {
            &self.data[..usize::from(self.dlc)]
        }
    }
}

impl core::fmt::Debug for CanFrame {
    /// candump style: `123#DEADBEEF`, `12345678#00`, `123#R2`.
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        if self.is_extended() {
            write!(f, "{:08X}#", self.raw_id())?;
        } else {
            write!(f, "{:03X}#", self.raw_id())?;
        }
        if self.rtr {
            return write!(f, "R{}", self.dlc);
        }
        for b in self.data() {
            write!(f, "{b:02X}")?;
        }
        Ok(())
    }
}

impl embedded_can::Frame for CanFrame {
    fn new(id: impl Into<Id>, data: &[u8]) -> Option<Self> {
        CanFrame::new(id, data)
    }
    fn new_remote(id: impl Into<Id>, dlc: usize) -> Option<Self> {
        CanFrame::new_remote(id, dlc)
    }
    fn is_extended(&self) -> bool {
        CanFrame::is_extended(self)
    }
    fn is_remote_frame(&self) -> bool {
        self.rtr
    }
    fn id(&self) -> Id {
        self.id
    }
    fn dlc(&self) -> usize {
        CanFrame::dlc(self)
    }
    fn data(&self) -> &[u8] {
        CanFrame::data(self)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn debug_prints_candump_notation() {
        let f = CanFrame::standard(0x123, &[0xDE, 0xAD]).unwrap();
        assert_eq!(format!("{f:?}"), "123#DEAD");
        let e = CanFrame::extended(0x1234_5678, &[0]).unwrap();
        assert_eq!(format!("{e:?}"), "12345678#00");
        let r = CanFrame::new_remote(StandardId::new(0x7FF).unwrap(), 2).unwrap();
        assert_eq!(format!("{r:?}"), "7FF#R2");
        assert!(r.data().is_empty());
    }

    #[test]
    fn rejects_oversized_payloads_and_ids() {
        assert!(CanFrame::standard(0x100, &[0; 9]).is_none());
        assert!(CanFrame::standard(0x800, &[]).is_none());
        assert!(CanFrame::extended(0x2000_0000, &[]).is_none());
    }
}
