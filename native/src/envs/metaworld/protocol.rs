//! The frames between `native` and a Meta-World worker (see `worker.py`, which documents the
//! same layout): a request is `op u8, length u32, payload`, a response `status u8, length
//! u32, payload`, all little-endian. Observations, rewards and success flags come back as
//! f64, exactly as Python computed them; actions go out as f32, which Python widens exactly.

use std::io::{self, Read, Write};

/// Version of the protocol; the worker reports its own in `HELLO`.
pub const VERSION: u32 = 1;

/// The largest frame payload either side accepts (64 MiB; a step of 50 slots is about
/// 16 KiB). A larger length in a header is a corrupt stream, refused before anything is
/// allocated for it.
pub const MAX_FRAME: usize = 64 << 20;

/// What a request asks the worker to do.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum Op {
    /// Counts and class names.
    Hello = 0,
    /// Start an episode in every slot: per slot `task u32, setup u32, seed u64`.
    Reset = 1,
    /// One step in every slot: per slot `act_dim` f32.
    Step = 2,
    /// The scripted expert's action in every slot.
    Expert = 3,
    /// f32 numbers back as f64 (checks the codec).
    Echo = 4,
    /// Stop the worker.
    Close = 5,
}

/// Writes one request frame.
pub fn write_request(w: &mut impl Write, op: Op, payload: &[u8]) -> io::Result<()> {
    if payload.len() > MAX_FRAME {
        return Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            format!(
                "a request of {} bytes is over the {MAX_FRAME}-byte frame limit",
                payload.len()
            ),
        ));
    }
    let len = u32::try_from(payload.len())
        .map_err(|_| io::Error::new(io::ErrorKind::InvalidInput, "payload over 4 GiB"))?;
    let mut header = [0u8; 5];
    header[0] = op as u8;
    header[1..].copy_from_slice(&len.to_le_bytes());
    w.write_all(&header)?;
    w.write_all(payload)?;
    w.flush()
}

/// One response: `Ok(payload)` or the worker's error message.
pub type Response = Result<Vec<u8>, String>;

/// Reads one response frame; `Ok(None)` when the stream ended before a frame began (the
/// worker exited).
pub fn read_response(r: &mut impl Read) -> io::Result<Option<Response>> {
    let mut header = [0u8; 5];
    match r.read_exact(&mut header) {
        Ok(()) => {}
        Err(e) if e.kind() == io::ErrorKind::UnexpectedEof => return Ok(None),
        Err(e) => return Err(e),
    }
    let len = u32::from_le_bytes(header[1..].try_into().expect("4 bytes")) as usize;
    if len > MAX_FRAME {
        return Err(io::Error::new(
            io::ErrorKind::InvalidData,
            format!("the worker announced a frame of {len} bytes, over the {MAX_FRAME}-byte limit"),
        ));
    }
    let mut payload = vec![0u8; len];
    match r.read_exact(&mut payload) {
        Ok(()) => {}
        Err(e) if e.kind() == io::ErrorKind::UnexpectedEof => return Ok(None),
        Err(e) => return Err(e),
    }
    Ok(Some(match header[0] {
        0 => Ok(payload),
        _ => Err(String::from_utf8_lossy(&payload).into_owned()),
    }))
}

/// Appends f32 numbers, little-endian.
pub fn put_f32s(buf: &mut Vec<u8>, values: &[f32]) {
    for v in values {
        buf.extend_from_slice(&v.to_le_bytes());
    }
}

/// Appends one slot of a `Reset` request.
pub fn put_reset(buf: &mut Vec<u8>, task: u32, setup: u32, seed: u64) {
    buf.extend_from_slice(&task.to_le_bytes());
    buf.extend_from_slice(&setup.to_le_bytes());
    buf.extend_from_slice(&seed.to_le_bytes());
}

/// Decodes little-endian f64 numbers; `None` when the length is not a multiple of 8.
pub fn f64s(payload: &[u8]) -> Option<Vec<f64>> {
    if !payload.len().is_multiple_of(8) {
        return None;
    }
    Some(
        payload
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
            .collect(),
    )
}

/// Decodes `n` little-endian u32 numbers from the front of `payload` (`None` when it is
/// shorter, or when `4 * n` bytes cannot exist).
pub fn u32s(payload: &[u8], n: usize) -> Option<Vec<u32>> {
    let bytes = payload.get(..n.checked_mul(4)?)?;
    Some(
        bytes
            .chunks_exact(4)
            .map(|c| u32::from_le_bytes(c.try_into().expect("4 bytes")))
            .collect(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_round_trip() {
        let mut buf = Vec::new();
        write_request(&mut buf, Op::Step, &[1, 2, 3]).unwrap();
        assert_eq!(buf, [2, 3, 0, 0, 0, 1, 2, 3]);

        let mut wire = vec![0u8, 16, 0, 0, 0];
        wire.extend_from_slice(&1.5f64.to_le_bytes());
        wire.extend_from_slice(&(-0.1f64).to_le_bytes());
        wire.extend_from_slice(&[1, 4, 0, 0, 0]);
        wire.extend_from_slice(b"oops");
        let mut r = wire.as_slice();
        let ok = read_response(&mut r).unwrap().unwrap().unwrap();
        assert_eq!(f64s(&ok).unwrap(), [1.5, -0.1]);
        assert_eq!(read_response(&mut r).unwrap().unwrap(), Err("oops".into()));
        assert!(read_response(&mut r).unwrap().is_none(), "end of stream");
        // A frame cut short is the end of the stream too, not a hang or a panic.
        let mut cut: &[u8] = &[0, 8, 0, 0, 0, 1, 2];
        assert!(read_response(&mut cut).unwrap().is_none());
        assert!(f64s(&[0; 7]).is_none());
        assert_eq!(u32s(&[1, 0, 0, 0, 2, 0, 0, 0], 2).unwrap(), [1, 2]);
        assert!(u32s(&[1, 0, 0], 1).is_none());
    }

    /// A header that announces 4 GiB is refused before anything is allocated for it.
    #[test]
    fn oversized_frame_is_an_error() {
        let mut r: &[u8] = &[0, 0xff, 0xff, 0xff, 0xff, 1, 2, 3];
        let err = read_response(&mut r).unwrap_err();
        assert_eq!(err.kind(), io::ErrorKind::InvalidData);
        assert!(err.to_string().contains("limit"), "{err}");
        let big = vec![0u8; MAX_FRAME + 1];
        assert!(write_request(&mut Vec::new(), Op::Echo, &big).is_err());
    }
}
