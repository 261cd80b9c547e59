//! CDR payloads as ROS 2 puts them on the wire and rosbag2 stores them: the 4-byte
//! encapsulation header `00 01 00 00` (CDR, little endian), then the body serialised from
//! offset 0 (alignment counts from after the header).

use byteorder::LittleEndian;
use ros2_client::dds::rustdds::cdr_encoding;
use serde::de::DeserializeOwned;
use serde::Serialize;

use crate::error::{Error, Result};

/// The encapsulation header of little-endian CDR.
pub const HEADER_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// `m` as a CDR payload with its header.
pub fn encode<M: Serialize>(m: &M) -> Result<Vec<u8>> {
    let body = cdr_encoding::to_vec::<M, LittleEndian>(m)
        .map_err(|e| Error::invalid("CDR", format!("cannot serialise: {e}")))?;
    let mut out = Vec::with_capacity(4 + body.len());
    out.extend_from_slice(&HEADER_LE);
    out.extend_from_slice(&body);
    Ok(out)
}

/// Decodes a CDR payload (little endian; big-endian payloads are refused by name).
pub fn decode<M: DeserializeOwned>(bytes: &[u8]) -> Result<M> {
    let Some((head, body)) = bytes.split_first_chunk::<4>() else {
        return Err(Error::invalid(
            "CDR",
            format!("{} bytes, shorter than the 4-byte header", bytes.len()),
        ));
    };
    if *head != HEADER_LE {
        return Err(Error::invalid(
            "CDR",
            format!("encapsulation header {head:02x?} (expected 00 01 00 00, little-endian CDR)"),
        ));
    }
    // Bytes after the message are ignored, as a CDR reader does: rclpy's own typesupport
    // (Fast-CDR) writes 16 beyond a Diagnostics whose sequences are all empty
    // (tests/ros_interop.rs, every_message_type_reads_both_ways_with_rclpy_s_serialiser).
    let (m, _used) = cdr_encoding::from_bytes::<M, LittleEndian>(body)
        .map_err(|e| Error::invalid("CDR", format!("cannot decode: {e}")))?;
    Ok(m)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wire::msgs::{CartPoleState, Command, Header, Time};

    #[test]
    fn a_state_has_the_golden_bytes() {
        let s = CartPoleState {
            header: Header {
                stamp: Time { sec: 1, nanosec: 2 },
                frame_id: "cp".into(),
            },
            episode: 3,
            step: 4,
            x: 1.0,
            x_dot: -2.0,
            theta: 0.5,
            theta_dot: 0.25,
            terminated: true,
            truncated: false,
        };
        let b = encode(&s).unwrap();
        let mut want = vec![0, 1, 0, 0];
        want.extend([1, 0, 0, 0, 2, 0, 0, 0]); // stamp
        want.extend([3, 0, 0, 0, b'c', b'p', 0]); // frame_id: length incl. NUL, bytes, NUL
        want.push(0); // pad to 4
        want.extend([3, 0, 0, 0, 4, 0, 0, 0]); // episode, step (offset 16..24)
        for v in [1.0f64, -2.0, 0.5, 0.25] {
            want.extend(v.to_le_bytes()); // offset 24: already 8-aligned
        }
        want.extend([1, 0]);
        assert_eq!(b, want);
        assert_eq!(decode::<CartPoleState>(&b).unwrap(), s);
    }

    #[test]
    fn bad_payloads_are_named() {
        let c = encode(&Command::new(Header::default(), 0, 1, 1)).unwrap();
        assert!(decode::<Command>(&c[..2])
            .unwrap_err()
            .to_string()
            .contains("shorter"));
        let mut be = c.clone();
        be[1] = 0;
        assert!(decode::<Command>(&be)
            .unwrap_err()
            .to_string()
            .contains("header"));
        assert!(decode::<Command>(&c[..c.len() - 4])
            .unwrap_err()
            .to_string()
            .contains("cannot decode"));
    }
}
