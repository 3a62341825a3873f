//! Byte-level mutations: what turns a generated, mostly valid input into the
//! malformed ones a reader must refuse.

use crate::rng::Rng;

/// Integers that sit at the edges of types and of our own limits; written
/// over a file's length and size fields they provoke the large allocations
/// and overflows a reader must refuse.
const INTERESTING: &[u64] = &[
    0,
    1,
    2,
    0x7f,
    0x80,
    0xff,
    0x100,
    0x7fff,
    0x8000,
    0xffff,
    0x1_0000,
    0x7fff_ffff,
    0x8000_0000,
    0xffff_ffff,
    0x1_0000_0000,
    0x7fff_ffff_ffff_ffff,
    u64::MAX,
    1 << 40,
    100_000,
];

/// Applies 1 to 8 random mutations to `data` (in place; it may grow or
/// shrink, up to `max_len` bytes). `other` is a second input to splice from.
pub fn mutate(rng: &mut Rng, data: &mut Vec<u8>, other: &[u8], max_len: usize) {
    let count = 1 + (rng.next_u64().trailing_zeros() as usize).min(7);
    for _ in 0..count {
        mutate_once(rng, data, other);
    }
    data.truncate(max_len);
}

fn mutate_once(rng: &mut Rng, data: &mut Vec<u8>, other: &[u8]) {
    if data.is_empty() {
        let n = rng.range(1, 16);
        data.extend(rng.bytes(n));
        return;
    }
    let at = rng.below(data.len());
    match rng.below(11) {
        // One bit.
        0 => data[at] ^= 1 << rng.below(8),
        // One random byte.
        1 => data[at] = rng.next_u64() as u8,
        // An interesting integer, 1 to 8 bytes, either byte order.
        2 | 3 => {
            let v = *rng.pick(INTERESTING);
            let width = *rng.pick(&[1usize, 2, 4, 8]);
            let bytes = if rng.one_in(2) {
                v.to_le_bytes()
            } else {
                v.to_be_bytes()
            };
            let bytes = if rng.one_in(2) {
                &bytes[..width]
            } else {
                &bytes[8 - width..]
            };
            for (i, &b) in bytes.iter().enumerate() {
                if let Some(d) = data.get_mut(at + i) {
                    *d = b;
                }
            }
        }
        // Small arithmetic on a byte.
        4 => {
            let d = rng.range(1, 35) as u8;
            data[at] = if rng.one_in(2) {
                data[at].wrapping_add(d)
            } else {
                data[at].wrapping_sub(d)
            };
        }
        // Delete a range.
        5 => {
            let len = rng.range(1, (data.len() - at).min(64));
            data.drain(at..at + len);
        }
        // Duplicate a range.
        6 => {
            let len = rng.range(1, (data.len() - at).min(64));
            let chunk: Vec<u8> = data[at..at + len].to_vec();
            let to = rng.below(data.len() + 1);
            data.splice(to..to, chunk);
        }
        // Insert random bytes.
        7 => {
            let n = rng.range(1, 16);
            let chunk = rng.bytes(n);
            data.splice(at..at, chunk);
        }
        // Truncate.
        8 => data.truncate(at),
        // Splice in a piece of another input.
        9 if !other.is_empty() => {
            let from = rng.below(other.len());
            let len = rng.range(1, (other.len() - from).min(256));
            let end = (at + len).min(data.len());
            data.splice(at..end, other[from..from + len].iter().copied());
        }
        // An ASCII digit or sign where text is (headers, JSON, CSV).
        _ => data[at] = *rng.pick(b"0123456789-+.eE,:[]{}\"' \n"),
    }
}

/// A container for inputs made of several files: a count byte, then per
/// part a 32-bit little-endian length and the bytes. [`split_parts`] reads
/// any byte string as one, so mutations of the framing are inputs too.
pub fn join_parts(parts: &[Vec<u8>]) -> Vec<u8> {
    let mut out = vec![parts.len() as u8];
    for p in parts {
        out.extend((p.len() as u32).to_le_bytes());
        out.extend(p);
    }
    out
}

/// The parts of a [`join_parts`] container, `want` of them: lengths past the
/// end are cut to what is there, missing parts are empty.
pub fn split_parts(blob: &[u8], want: usize) -> Vec<Vec<u8>> {
    let mut parts = Vec::with_capacity(want);
    let mut rest = blob.get(1..).unwrap_or(&[]);
    for _ in 0..want {
        if rest.len() < 4 {
            parts.push(Vec::new());
            rest = &[];
            continue;
        }
        let len = u32::from_le_bytes([rest[0], rest[1], rest[2], rest[3]]) as usize;
        let len = len.min(rest.len() - 4);
        parts.push(rest[4..4 + len].to_vec());
        rest = &rest[4 + len..];
    }
    parts
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parts_round_trip_and_any_bytes_split() {
        let parts = vec![b"abc".to_vec(), Vec::new(), vec![0; 300]];
        assert_eq!(split_parts(&join_parts(&parts), 3), parts);
        for blob in [
            &b""[..],
            b"\x05",
            b"\x02\xff\xff\xff\xff12",
            b"\x01\x02\x00\x00\x00",
        ] {
            assert_eq!(split_parts(blob, 3).len(), 3);
        }
    }

    #[test]
    fn mutations_stay_under_the_length_cap() {
        let mut rng = Rng::new(7);
        let mut data = vec![1u8; 100];
        for _ in 0..10_000 {
            mutate(&mut rng, &mut data, b"other input", 200);
            assert!(data.len() <= 200);
        }
    }
}
