//! The Modbus RTU frames the FT300 answers: function 3 (read holding registers), function 16
//! (write multiple registers) and exception replies, each protected by CRC-16/MODBUS.

use crate::util::crc;

use super::Error;

pub(super) fn put_crc(frame: &mut [u8]) {
    let n = frame.len() - 2;
    let crc = crc::modbus(&frame[..n]);
    frame[n..].copy_from_slice(&crc.to_le_bytes());
}

pub(super) fn check_crc(frame: &[u8]) -> Result<(), Error> {
    let n = frame.len() - 2;
    let computed = crc::modbus(&frame[..n]);
    let received = u16::from_le_bytes([frame[n], frame[n + 1]]);
    if computed == received {
        Ok(())
    } else {
        Err(Error::BadCrc { computed, received })
    }
}

/// FC03 "read holding registers" request: `slave 03 start_hi start_lo qty_hi qty_lo crc_lo crc_hi`.
pub fn fc03_request(slave: u8, start: u16, quantity: u16) -> [u8; 8] {
    let s = start.to_be_bytes();
    let q = quantity.to_be_bytes();
    let mut f = [slave, 0x03, s[0], s[1], q[0], q[1], 0, 0];
    put_crc(&mut f);
    f
}

/// FC03 response `slave 03 byte_count data.. crc` into `out`; returns its length `5 + 2n`.
pub fn fc03_response(slave: u8, registers: &[u16], out: &mut [u8]) -> Result<usize, Error> {
    let n = registers.len();
    if n == 0 || n > 125 {
        return Err(Error::BadRegisterCount { count: n });
    }
    let len = 5 + 2 * n;
    if out.len() < len {
        return Err(Error::OutputTooSmall {
            needed: len,
            got: out.len(),
        });
    }
    out[0] = slave;
    out[1] = 0x03;
    out[2] = (2 * n) as u8;
    for (i, r) in registers.iter().enumerate() {
        out[3 + 2 * i..5 + 2 * i].copy_from_slice(&r.to_be_bytes());
    }
    put_crc(&mut out[..len]);
    Ok(len)
}

/// Decodes an FC03 response from `slave` at the start of `bytes` into `registers`; returns
/// the number of registers (the frame is `5 + 2n` bytes). An exception response decodes as
/// [`Error::Exception`].
pub fn decode_fc03_response(
    slave: u8,
    bytes: &[u8],
    registers: &mut [u16],
) -> Result<usize, Error> {
    let head = check_head(slave, 0x03, bytes)?;
    if let Some(e) = head {
        return Err(e);
    }
    let bc = usize::from(bytes[2]);
    if bc == 0 || bc % 2 != 0 || bc > 250 {
        return Err(Error::BadRegisterCount { count: bc / 2 });
    }
    let len = 5 + bc;
    if bytes.len() < len {
        return Err(Error::Incomplete {
            needed: len,
            got: bytes.len(),
        });
    }
    check_crc(&bytes[..len])?;
    let n = bc / 2;
    if registers.len() < n {
        return Err(Error::OutputTooSmall {
            needed: n,
            got: registers.len(),
        });
    }
    for (i, r) in registers.iter_mut().take(n).enumerate() {
        *r = u16::from_be_bytes([bytes[3 + 2 * i], bytes[4 + 2 * i]]);
    }
    Ok(n)
}

/// Checks slave and function; `Ok(Some(Exception))` for a CRC-valid exception reply.
fn check_head(slave: u8, function: u8, bytes: &[u8]) -> Result<Option<Error>, Error> {
    if bytes.len() < 3 {
        return Err(Error::Incomplete {
            needed: 3,
            got: bytes.len(),
        });
    }
    if bytes[0] != slave {
        return Err(Error::WrongSlave {
            got: bytes[0],
            expected: slave,
        });
    }
    if bytes[1] == function | 0x80 {
        if bytes.len() < 5 {
            return Err(Error::Incomplete {
                needed: 5,
                got: bytes.len(),
            });
        }
        check_crc(&bytes[..5])?;
        return Ok(Some(Error::Exception {
            function,
            code: bytes[2],
        }));
    }
    if bytes[1] != function {
        return Err(Error::WrongFunction {
            got: bytes[1],
            expected: function,
        });
    }
    Ok(None)
}

/// FC16 "write multiple registers" request into `out`:
/// `slave 10 start qty byte_count data.. crc`; returns its length `9 + 2n`.
pub fn fc16_request(
    slave: u8,
    start: u16,
    registers: &[u16],
    out: &mut [u8],
) -> Result<usize, Error> {
    let n = registers.len();
    if n == 0 || n > 123 {
        return Err(Error::BadRegisterCount { count: n });
    }
    let len = 9 + 2 * n;
    if out.len() < len {
        return Err(Error::OutputTooSmall {
            needed: len,
            got: out.len(),
        });
    }
    let s = start.to_be_bytes();
    out[..7].copy_from_slice(&[slave, 0x10, s[0], s[1], 0, n as u8, (2 * n) as u8]);
    for (i, r) in registers.iter().enumerate() {
        out[7 + 2 * i..9 + 2 * i].copy_from_slice(&r.to_be_bytes());
    }
    put_crc(&mut out[..len]);
    Ok(len)
}

/// The FC16 reply (echo of address and quantity): `slave 10 start qty crc`.
pub fn fc16_echo(slave: u8, start: u16, quantity: u16) -> [u8; 8] {
    let s = start.to_be_bytes();
    let q = quantity.to_be_bytes();
    let mut f = [slave, 0x10, s[0], s[1], q[0], q[1], 0, 0];
    put_crc(&mut f);
    f
}

/// Decodes an FC16 echo from `slave` at the start of `bytes`: `(start, quantity)`.
pub fn decode_fc16_echo(slave: u8, bytes: &[u8]) -> Result<(u16, u16), Error> {
    if let Some(e) = check_head(slave, 0x10, bytes)? {
        return Err(e);
    }
    if bytes.len() < 8 {
        return Err(Error::Incomplete {
            needed: 8,
            got: bytes.len(),
        });
    }
    check_crc(&bytes[..8])?;
    Ok((
        u16::from_be_bytes([bytes[2], bytes[3]]),
        u16::from_be_bytes([bytes[4], bytes[5]]),
    ))
}

/// A Modbus exception reply: `slave (function | 0x80) code crc`.
pub fn exception_response(slave: u8, function: u8, code: u8) -> [u8; 5] {
    let mut f = [slave, function | 0x80, code, 0, 0];
    put_crc(&mut f);
    f
}
