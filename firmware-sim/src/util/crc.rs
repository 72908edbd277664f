//! The two checksums the wire protocols use.
//!
//! - CRC-16/MODBUS (poly 0x8005 reflected = 0xA001, init 0xFFFF, no final xor): Robotiq FT300
//!   Modbus RTU frames and stream frames; sent low byte first.
//! - CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, final xor 0xFF): the arm's CAN frames.
//!
//! Ours, not the `crc` crate's: two 256-entry tables and a loop, no dependency on the tick
//! path, and [`j1850_update`] lets the arm prefix a data id without a buffer. The tests check
//! both against the `crc` crate's catalogue entries (`CRC_16_MODBUS`, `CRC_8_SAE_J1850`) on
//! random inputs.

const fn crc16_table() -> [u16; 256] {
    let mut t = [0u16; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = i as u16;
        let mut k = 0;
        while k < 8 {
            c = if c & 1 != 0 {
                (c >> 1) ^ 0xA001
            } else {
                c >> 1
            };
            k += 1;
        }
        t[i] = c;
        i += 1;
    }
    t
}

const fn crc8_table() -> [u8; 256] {
    let mut t = [0u8; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = i as u8;
        let mut k = 0;
        while k < 8 {
            c = if c & 0x80 != 0 {
                (c << 1) ^ 0x1D
            } else {
                c << 1
            };
            k += 1;
        }
        t[i] = c;
        i += 1;
    }
    t
}

static CRC16_TABLE: [u16; 256] = crc16_table();
static CRC8_TABLE: [u8; 256] = crc8_table();

/// CRC-16/MODBUS of `bytes`.
pub fn modbus(bytes: &[u8]) -> u16 {
    let mut crc = 0xFFFFu16;
    for &b in bytes {
        crc = (crc >> 8) ^ CRC16_TABLE[usize::from((crc as u8) ^ b)];
    }
    crc
}

/// CRC-8/SAE-J1850 of `bytes`.
pub fn j1850(bytes: &[u8]) -> u8 {
    j1850_update(0xFF, bytes) ^ 0xFF
}

/// Feeds `bytes` into a running (not yet final-xored) J1850 register; start with `0xFF`,
/// finish with `^ 0xFF`. Lets callers prefix a data id without building a buffer.
pub fn j1850_update(mut reg: u8, bytes: &[u8]) -> u8 {
    for &b in bytes {
        reg = CRC8_TABLE[usize::from(reg ^ b)];
    }
    reg
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    use super::*;

    proptest! {
        #[test]
        fn modbus_is_the_catalogue_crc16_modbus(bytes in prop::collection::vec(any::<u8>(), 0..300)) {
            let catalogue = ::crc::Crc::<u16>::new(&::crc::CRC_16_MODBUS);
            prop_assert_eq!(modbus(&bytes), catalogue.checksum(&bytes));
        }

        #[test]
        fn j1850_is_the_catalogue_crc8_sae_j1850(bytes in prop::collection::vec(any::<u8>(), 0..300)) {
            let catalogue = ::crc::Crc::<u8>::new(&::crc::CRC_8_SAE_J1850);
            prop_assert_eq!(j1850(&bytes), catalogue.checksum(&bytes));
        }

        #[test]
        fn j1850_update_in_two_parts_is_the_catalogue_digest(
            bytes in prop::collection::vec(any::<u8>(), 0..64),
            cut in any::<prop::sample::Index>(),
        ) {
            let (a, b) = bytes.split_at(cut.index(bytes.len() + 1));
            let catalogue = ::crc::Crc::<u8>::new(&::crc::CRC_8_SAE_J1850);
            let mut digest = catalogue.digest();
            digest.update(a);
            digest.update(b);
            prop_assert_eq!(j1850_update(j1850_update(0xFF, a), b) ^ 0xFF, digest.finalize());
        }
    }

    #[test]
    fn crc16_modbus_matches_the_catalogue_check_value() {
        assert_eq!(modbus(b"123456789"), 0x4B37);
    }

    #[test]
    fn crc16_modbus_matches_the_robotiq_gripper_manual_example() {
        // 09 03 07 D0 00 01 85 CF: CRC sent low byte first.
        let crc = modbus(&[0x09, 0x03, 0x07, 0xD0, 0x00, 0x01]);
        assert_eq!(crc.to_le_bytes(), [0x85, 0xCF]);
    }

    #[test]
    fn crc8_j1850_matches_the_catalogue_check_value() {
        assert_eq!(j1850(b"123456789"), 0x4B);
    }
}
