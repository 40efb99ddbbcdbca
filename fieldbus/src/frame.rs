//! Modbus frames as bytes: CRC-16/MODBUS, RTU frame boundaries, the MBAP header of Modbus
//! TCP, and the request/response PDUs the simulators decode and encode. The masters use
//! tokio-modbus's client; the simulators use this independent framing, so the two meet on a
//! real wire and cross-check each other.

const MODBUS_CRC: crc::Crc<u16> = crc::Crc::<u16>::new(&crc::CRC_16_MODBUS);

/// CRC-16/MODBUS of a byte string.
pub fn crc16(data: &[u8]) -> u16 {
    MODBUS_CRC.checksum(data)
}

/// Appends the CRC (low byte first) to an RTU frame.
pub fn push_crc(frame: &mut Vec<u8>) {
    let c = crc16(frame);
    frame.extend_from_slice(&c.to_le_bytes());
}

/// Whether `bytes` starts with a complete RTU frame whose CRC checks.
pub fn has_valid_rtu_frame(bytes: &[u8]) -> bool {
    (4..=bytes.len().min(256)).any(|n| {
        let (body, c) = bytes[..n].split_at(n - 2);
        crc16(body) == u16::from_le_bytes([c[0], c[1]])
    })
}

/// Length of the RTU response frame (address and CRC included) at the start of `b`, once
/// enough of it is there to tell; `None` for a function whose length cannot be known.
pub fn rtu_response_len(b: &[u8]) -> Option<usize> {
    let fc = *b.get(1)?;
    Some(match fc {
        1..=4 => 3 + usize::from(*b.get(2)?) + 2,
        5 | 6 | 15 | 16 => 8,
        f if f & 0x80 != 0 => 5,
        _ => return None,
    })
}

/// Length of the request PDU at the start of `pdu` (function code included), `Ok(None)` when
/// more bytes are needed, `Err(fc)` for a function the simulators do not serve.
pub fn request_pdu_len(pdu: &[u8]) -> Result<Option<usize>, u8> {
    let Some(&fc) = pdu.first() else {
        return Ok(None);
    };
    match fc {
        1..=6 => Ok(Some(5)),
        15 | 16 => Ok(pdu.get(5).map(|&n| 6 + usize::from(n))),
        _ => Err(fc),
    }
}

/// A decoded request.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Request {
    ReadCoils(u16, u16),
    ReadDiscreteInputs(u16, u16),
    ReadHoldingRegisters(u16, u16),
    ReadInputRegisters(u16, u16),
    WriteSingleCoil(u16, bool),
    WriteSingleRegister(u16, u16),
    WriteMultipleCoils(u16, Vec<bool>),
    WriteMultipleRegisters(u16, Vec<u16>),
}

/// A response, or an exception code.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Response {
    Bits(Vec<bool>),
    Words(Vec<u16>),
    /// Echo of a write: address and value / quantity.
    Echo(u16, u16),
}

/// Decodes a complete request PDU; `Err` carries the exception code to answer with.
pub fn decode_request(pdu: &[u8]) -> Result<Request, u8> {
    let fc = *pdu.first().ok_or(1u8)?;
    // The function first: an unsupported one is illegal whatever follows it (the address
    // and quantity used to be read first, so `[0x11]` got exception 3).
    if !matches!(fc, 1..=6 | 15 | 16) {
        return Err(1);
    }
    let w = |i: usize| -> Result<u16, u8> {
        Ok(u16::from_be_bytes([
            *pdu.get(i).ok_or(3u8)?,
            *pdu.get(i + 1).ok_or(3u8)?,
        ]))
    };
    let a = w(1)?;
    let b = w(3)?;
    let qty_ok = |n: u16, max: u16| {
        if (1..=max).contains(&n) {
            Ok(n)
        } else {
            Err(3u8)
        }
    };
    Ok(match fc {
        1 => Request::ReadCoils(a, qty_ok(b, 2000)?),
        2 => Request::ReadDiscreteInputs(a, qty_ok(b, 2000)?),
        3 => Request::ReadHoldingRegisters(a, qty_ok(b, 125)?),
        4 => Request::ReadInputRegisters(a, qty_ok(b, 125)?),
        5 => match b {
            0xFF00 => Request::WriteSingleCoil(a, true),
            0x0000 => Request::WriteSingleCoil(a, false),
            _ => return Err(3),
        },
        6 => Request::WriteSingleRegister(a, b),
        15 => {
            let n = qty_ok(b, 1968)?;
            let bytes = pdu.get(6..).ok_or(3u8)?;
            if bytes.len() != usize::from(n).div_ceil(8) {
                return Err(3);
            }
            Request::WriteMultipleCoils(
                a,
                (0..usize::from(n))
                    .map(|i| bytes[i / 8] >> (i % 8) & 1 == 1)
                    .collect(),
            )
        }
        16 => {
            let n = qty_ok(b, 123)?;
            let bytes = pdu.get(6..).ok_or(3u8)?;
            if bytes.len() != 2 * usize::from(n) {
                return Err(3);
            }
            Request::WriteMultipleRegisters(
                a,
                bytes
                    .chunks(2)
                    .map(|c| u16::from_be_bytes([c[0], c[1]]))
                    .collect(),
            )
        }
        _ => return Err(1),
    })
}

/// Encodes a response PDU for function `fc`.
pub fn encode_response(fc: u8, r: &Result<Response, u8>) -> Vec<u8> {
    match r {
        Err(code) => vec![fc | 0x80, *code],
        Ok(Response::Bits(bits)) => {
            let mut v = vec![fc, bits.len().div_ceil(8) as u8];
            v.resize(2 + bits.len().div_ceil(8), 0);
            for (i, &b) in bits.iter().enumerate() {
                if b {
                    v[2 + i / 8] |= 1 << (i % 8);
                }
            }
            v
        }
        Ok(Response::Words(words)) => {
            let mut v = vec![fc, (2 * words.len()) as u8];
            for w in words {
                v.extend_from_slice(&w.to_be_bytes());
            }
            v
        }
        Ok(Response::Echo(a, b)) => {
            let mut v = vec![fc];
            v.extend_from_slice(&a.to_be_bytes());
            v.extend_from_slice(&b.to_be_bytes());
            v
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc_matches_the_specification_example() {
        // Modbus over serial line V1.02, 6.2.2: read 10 holding registers of slave 1 → C5 CD.
        let mut f = vec![0x01, 0x03, 0x00, 0x00, 0x00, 0x0A];
        push_crc(&mut f);
        assert_eq!(&f[6..], &[0xC5, 0xCD]);
        assert!(has_valid_rtu_frame(&f));
        f[6] ^= 1;
        assert!(!has_valid_rtu_frame(&f));
    }

    #[test]
    fn requests_decode_and_reject_bad_quantities() {
        assert_eq!(
            decode_request(&[3, 0, 2, 0, 4]),
            Ok(Request::ReadHoldingRegisters(2, 4))
        );
        assert_eq!(decode_request(&[3, 0, 2, 0, 0]), Err(3));
        assert_eq!(decode_request(&[0x2B, 0, 0, 0, 0]), Err(1));
        assert_eq!(decode_request(&[0x11]), Err(1));
        assert_eq!(decode_request(&[3, 0]), Err(3));
        assert_eq!(
            decode_request(&[15, 0, 0, 0, 10, 2, 0b0000_0101, 0b10]),
            Ok(Request::WriteMultipleCoils(
                0,
                vec![
                    true, false, true, false, false, false, false, false, false, true
                ]
            ))
        );
        assert_eq!(
            encode_response(
                1,
                &Ok(Response::Bits(vec![
                    true, false, true, false, false, false, false, false, true
                ]))
            ),
            vec![1, 2, 0b101, 1]
        );
        assert_eq!(encode_response(3, &Err(2)), vec![0x83, 2]);
    }
}
