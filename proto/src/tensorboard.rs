//! TensorBoard's event-file format: the `Event`/`Summary` messages (`proto/tensorboard/
//! event.proto`, TensorBoard's field numbers) and the record framing around each one.
//!
//! A file is a sequence of records, each
//!
//! ```text
//! u64 length (little-endian) | u32 masked CRC-32C of those 8 bytes | data | u32 masked CRC-32C of data
//! ```
//!
//! where masking is `((crc >> 15) | (crc << 17)) + 0xa282ead8` (TensorFlow's `crc32c::Mask`).
//! The first record of a file is an `Event` whose `file_version` is [`FILE_VERSION`].

use prost::Message;

pub mod v1 {
    tonic::include_proto!("tensorboard");
}

pub use v1::{Event, Summary, event, summary};

/// The version line TensorBoard expects as a file's first event.
pub const FILE_VERSION: &str = "brain.Event:2";

const MASK_DELTA: u32 = 0xa282_ead8;
/// Length, its CRC, the data's CRC.
const OVERHEAD: usize = 8 + 4 + 4;

fn masked_crc(bytes: &[u8]) -> u32 {
    let crc = crc32c::crc32c(bytes);
    crc.rotate_right(15).wrapping_add(MASK_DELTA)
}

/// `data` framed as one record.
pub fn frame(data: &[u8]) -> Vec<u8> {
    let len = (data.len() as u64).to_le_bytes();
    let mut out = Vec::with_capacity(data.len() + OVERHEAD);
    out.extend_from_slice(&len);
    out.extend_from_slice(&masked_crc(&len).to_le_bytes());
    out.extend_from_slice(data);
    out.extend_from_slice(&masked_crc(data).to_le_bytes());
    out
}

/// One event as a framed record.
pub fn frame_event(event: &Event) -> Vec<u8> {
    frame(&event.encode_to_vec())
}

/// A record that is present in full but wrong.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum RecordError {
    #[error("record at byte {offset}: its length's checksum does not match")]
    LengthChecksum { offset: usize },
    #[error("record at byte {offset}: its data's checksum does not match")]
    DataChecksum { offset: usize },
    #[error("record at byte {offset}: not an Event: {reason}")]
    Decode { offset: usize, reason: String },
}

/// Every whole event in `bytes`, in order, and how many bytes they take. A record cut short at the
/// end (a writer stopped mid-write) is not an error: it is left out, and the length says where it
/// starts. A whole record whose checksum or message is wrong is an error.
pub fn read_events(bytes: &[u8]) -> Result<(Vec<Event>, usize), RecordError> {
    let mut events = Vec::new();
    let mut at = 0;
    while bytes.len() - at >= 12 {
        let len_bytes: [u8; 8] = bytes[at..at + 8].try_into().expect("8 bytes");
        let len_crc = u32::from_le_bytes(bytes[at + 8..at + 12].try_into().expect("4 bytes"));
        if masked_crc(&len_bytes) != len_crc {
            return Err(RecordError::LengthChecksum { offset: at });
        }
        let len = u64::from_le_bytes(len_bytes);
        let Some(end) = usize::try_from(len)
            .ok()
            .and_then(|l| (at + 12).checked_add(l))
            .and_then(|e| e.checked_add(4))
            .filter(|&e| e <= bytes.len())
        else {
            break;
        };
        let data = &bytes[at + 12..end - 4];
        let crc = u32::from_le_bytes(bytes[end - 4..end].try_into().expect("4 bytes"));
        if masked_crc(data) != crc {
            return Err(RecordError::DataChecksum { offset: at });
        }
        let event = Event::decode(data).map_err(|e| RecordError::Decode {
            offset: at,
            reason: e.to_string(),
        })?;
        events.push(event);
        at = end;
    }
    Ok((events, at))
}

/// An event holding scalar values, one per tag.
pub fn scalars_event(wall_time: f64, step: i64, values: &[(String, f32)]) -> Event {
    Event {
        wall_time,
        step,
        what: Some(event::What::Summary(Summary {
            value: values
                .iter()
                .map(|(tag, v)| summary::Value {
                    tag: tag.clone(),
                    value: Some(summary::value::Value::SimpleValue(*v)),
                })
                .collect(),
        })),
    }
}

/// The scalar values of an event, `(tag, value)`.
pub fn scalars_of(event: &Event) -> Vec<(&str, f32)> {
    match &event.what {
        Some(event::What::Summary(s)) => s
            .value
            .iter()
            .filter_map(|v| {
                let summary::value::Value::SimpleValue(x) = v.value?;
                Some((v.tag.as_str(), x))
            })
            .collect(),
        _ => Vec::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_masked_crc_is_tensorflows() {
        // crc32c("") = 0 and crc32c("123456789") = 0xe3069283 (the CRC-32C check value);
        // masked by TensorFlow's ((crc >> 15) | (crc << 17)) + 0xa282ead8, worked by hand.
        assert_eq!(crc32c::crc32c(b"123456789"), 0xe306_9283);
        assert_eq!(masked_crc(b""), MASK_DELTA);
        assert_eq!(masked_crc(b"123456789"), 0xc78a_b0e5);
    }

    #[test]
    fn records_round_trip_and_a_cut_tail_is_left_out() {
        let a = scalars_event(1.5, 7, &[("learner/loss".into(), 0.25)]);
        let b = Event {
            wall_time: 2.0,
            step: 0,
            what: Some(event::What::FileVersion(FILE_VERSION.into())),
        };
        let mut bytes = frame_event(&b);
        bytes.extend(frame_event(&a));
        let whole = bytes.len();
        let (events, used) = read_events(&bytes).unwrap();
        assert_eq!(events, vec![b.clone(), a.clone()]);
        assert_eq!(used, whole);
        assert_eq!(scalars_of(&events[1]), vec![("learner/loss", 0.25)]);
        // A writer stopped mid-record: the whole ones are read, the rest is left.
        let first = frame_event(&b).len();
        for cut in [first + 3, first + 13, whole - 1] {
            let (events, used) = read_events(&bytes[..cut]).unwrap();
            assert_eq!((events.len(), used), (1, first), "cut at {cut}");
        }
    }

    #[test]
    fn a_corrupt_record_is_an_error() {
        let mut bytes = frame_event(&scalars_event(0.0, 1, &[("x".into(), 1.0)]));
        let n = bytes.len();
        bytes[n - 6] ^= 1;
        assert_eq!(
            read_events(&bytes),
            Err(RecordError::DataChecksum { offset: 0 })
        );
        bytes[n - 6] ^= 1;
        bytes[0] ^= 1;
        assert_eq!(
            read_events(&bytes),
            Err(RecordError::LengthChecksum { offset: 0 })
        );
    }
}
