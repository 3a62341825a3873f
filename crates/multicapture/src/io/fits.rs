//! A small FITS reader and writer for image HDUs (FITS standard 4.0:
//! sections 3-5 and 7.1), the subset up-the-ramp files need: the primary
//! HDU and `IMAGE` extensions, `BITPIX` 8, 16, 32, 64, -32 and -64
//! (big-endian), `BZERO`/`BSCALE`, and header cards of strings, numbers and
//! logicals. Other extensions (tables) are skipped by their declared size.
//!
//! Why not a crate: the maintained pure-Rust FITS crates (`fitsio-pure`,
//! `fitskit`, `fits-io`) are young, and `fitsio` binds the C library
//! cfitsio; this module is the few hundred lines the subset needs, reads
//! only what the header declares after checking it against the file's size
//! and the memory limit ([`crate::limits`]) before allocating, never
//! panics on bad input (a fuzz target reads arbitrary bytes), and writes
//! through [`super::atomic`].
//!
//! # Layout
//!
//! A file is a sequence of HDUs, each a header of 80-character ASCII cards
//! in 2880-byte blocks (ended by `END`, padded with spaces) followed by its
//! data padded to a 2880-byte block with zeros. `NAXIS1` is the fastest
//! axis: an array of `NAXIS = 4` with `NAXIS1..4 = (cols, rows, groups,
//! integrations)` is, in C order, `(integrations, groups, rows, cols)`.

use std::path::Path;

use ndarray::{ArrayD, IxDyn};

use crate::error::{Error, Result};

/// Bytes in a FITS block.
pub const BLOCK: usize = 2880;
/// Bytes in a header card.
pub const CARD: usize = 80;

/// The value of a header card.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    /// A logical, `T` or `F`.
    Bool(bool),
    /// An integer.
    Int(i64),
    /// A real number.
    Float(f64),
    /// A character string (quotes removed, trailing spaces trimmed).
    Str(String),
}

impl Value {
    /// The value as a number, when it is one.
    pub fn as_f64(&self) -> Option<f64> {
        match self {
            Value::Int(i) => Some(*i as f64),
            Value::Float(f) => Some(*f),
            _ => None,
        }
    }

    /// The value as an integer, when it is one.
    pub fn as_i64(&self) -> Option<i64> {
        match self {
            Value::Int(i) => Some(*i),
            _ => None,
        }
    }

    /// The value as a string, when it is one.
    pub fn as_str(&self) -> Option<&str> {
        match self {
            Value::Str(s) => Some(s),
            _ => None,
        }
    }
}

/// One header card with a value: keyword, value and comment.
#[derive(Debug, Clone, PartialEq)]
pub struct Card {
    /// Keyword, up to 8 characters, upper case.
    pub key: String,
    /// Value.
    pub value: Value,
    /// Comment (what the value is, with units).
    pub comment: String,
}

impl Card {
    /// A card.
    pub fn new(key: &str, value: Value, comment: &str) -> Self {
        Card {
            key: key.to_string(),
            value,
            comment: comment.to_string(),
        }
    }
}

/// A header: its valued cards in order (commentary cards are not kept).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Header {
    /// The cards.
    pub cards: Vec<Card>,
}

impl Header {
    /// The value of `key`, when the header has it.
    pub fn get(&self, key: &str) -> Option<&Value> {
        self.cards.iter().find(|c| c.key == key).map(|c| &c.value)
    }

    /// The number `key`, when the header has it as a number.
    pub fn number(&self, key: &str) -> Option<f64> {
        self.get(key).and_then(Value::as_f64)
    }

    /// The string `key`, when the header has it as a string.
    pub fn string(&self, key: &str) -> Option<&str> {
        self.get(key).and_then(Value::as_str)
    }

    /// Adds or replaces a card.
    pub fn set(&mut self, key: &str, value: Value, comment: &str) {
        match self.cards.iter_mut().find(|c| c.key == key) {
            Some(c) => {
                c.value = value;
                c.comment = comment.to_string();
            }
            None => self.cards.push(Card::new(key, value, comment)),
        }
    }
}

/// One HDU of a file as read: its header, its array's shape in C order
/// (empty: no data), and where its data are.
#[derive(Debug, Clone, PartialEq)]
pub struct Hdu {
    /// The header.
    pub header: Header,
    /// `EXTNAME`, or `PRIMARY` for the first HDU.
    pub name: String,
    /// Whether the HDU is an image (the primary HDU or `XTENSION = 'IMAGE'`).
    pub is_image: bool,
    /// `BITPIX`.
    pub bitpix: i64,
    /// The array's shape, C order (slowest axis first); empty without data.
    pub shape: Vec<usize>,
    /// Offset of the data in the file, bytes.
    offset: usize,
}

impl Hdu {
    /// Values in the data.
    pub fn len(&self) -> usize {
        if self.shape.is_empty() {
            0
        } else {
            self.shape.iter().product()
        }
    }

    /// Whether the HDU holds no data.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// A FITS file in memory: its bytes and its HDUs.
#[derive(Debug, Clone)]
pub struct Fits {
    bytes: Vec<u8>,
    /// The HDUs, primary first.
    pub hdus: Vec<Hdu>,
}

/// The largest FITS file read, bytes (the memory limit applies as well).
const MAX_HDUS: usize = 1000;

impl Fits {
    /// Reads and parses `path` (checked against the memory limit first).
    pub fn read(path: &Path) -> Result<Fits> {
        let len = std::fs::metadata(path)
            .map_err(|e| Error::io(path, e))?
            .len();
        crate::limits::check_memory(
            format!("{}: a FITS file of {len} bytes", path.display()),
            Some(u128::from(len) * 2),
        )?;
        let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        Fits::parse(bytes).map_err(|msg| Error::format(path, msg))
    }

    /// Parses a file's bytes; the error says what is wrong and where.
    pub fn parse(bytes: Vec<u8>) -> std::result::Result<Fits, String> {
        if bytes.len() < BLOCK {
            return Err(format!(
                "{} bytes: a FITS file is at least one 2880-byte block",
                bytes.len()
            ));
        }
        let mut hdus = Vec::new();
        let mut at = 0usize;
        while at < bytes.len() {
            if hdus.len() >= MAX_HDUS {
                return Err(format!("more than {MAX_HDUS} HDUs"));
            }
            let index = hdus.len();
            let (header, data_at) = parse_header(&bytes, at)
                .map_err(|m| format!("HDU {} at byte {at}: {m}", index + 1))?;
            let hdu =
                describe(header, index, data_at).map_err(|m| format!("HDU {}: {m}", index + 1))?;
            let data_bytes = data_size(&hdu)
                .ok_or_else(|| format!("HDU {}: its declared data size overflows", index + 1))?;
            let end = data_at
                .checked_add(data_bytes)
                .filter(|&e| e <= bytes.len())
                .ok_or_else(|| {
                    format!(
                        "HDU {} ({}) declares {data_bytes} bytes of data but the file has {} after its header (truncated?)",
                        index + 1,
                        hdu.name,
                        bytes.len().saturating_sub(data_at)
                    )
                })?;
            hdus.push(hdu);
            at = end.div_ceil(BLOCK) * BLOCK;
            // trailing zero padding or junk shorter than a header: done
            if bytes.len().saturating_sub(at) < BLOCK || bytes[at..].iter().all(|&b| b == 0) {
                break;
            }
        }
        Ok(Fits { bytes, hdus })
    }

    /// The first image HDU called `name` (case-insensitive; `PRIMARY` is
    /// the first HDU).
    pub fn find(&self, name: &str) -> Option<&Hdu> {
        self.hdus
            .iter()
            .find(|h| h.is_image && h.name.eq_ignore_ascii_case(name))
    }

    /// The data of an image HDU as f64 in physical values (`BZERO + BSCALE
    /// * stored`), C order; an error for an HDU without image data.
    pub fn image_f64(&self, hdu: &Hdu) -> std::result::Result<ArrayD<f64>, String> {
        if !hdu.is_image || hdu.is_empty() {
            return Err(format!("HDU {} holds no image", hdu.name));
        }
        let bzero = hdu.header.number("BZERO").unwrap_or(0.0);
        let bscale = hdu.header.number("BSCALE").unwrap_or(1.0);
        let n = hdu.len();
        let width = bytes_per_value(hdu.bitpix).ok_or("unsupported BITPIX")?;
        let raw = &self.bytes[hdu.offset..hdu.offset + n * width];
        let conv = |v: f64| bzero + bscale * v;
        let values: Vec<f64> = match hdu.bitpix {
            8 => raw.iter().map(|&b| conv(f64::from(b))).collect(),
            16 => raw
                .chunks_exact(2)
                .map(|c| conv(f64::from(i16::from_be_bytes([c[0], c[1]]))))
                .collect(),
            32 => raw
                .chunks_exact(4)
                .map(|c| conv(f64::from(i32::from_be_bytes([c[0], c[1], c[2], c[3]]))))
                .collect(),
            64 => raw
                .chunks_exact(8)
                .map(|c| conv(i64::from_be_bytes(c.try_into().unwrap_or([0; 8])) as f64))
                .collect(),
            -32 => raw
                .chunks_exact(4)
                .map(|c| conv(f64::from(f32::from_be_bytes([c[0], c[1], c[2], c[3]]))))
                .collect(),
            -64 => raw
                .chunks_exact(8)
                .map(|c| conv(f64::from_be_bytes(c.try_into().unwrap_or([0; 8]))))
                .collect(),
            other => return Err(format!("BITPIX {other} is not a FITS data type")),
        };
        ArrayD::from_shape_vec(IxDyn(&hdu.shape), values).map_err(|e| e.to_string())
    }
}

fn bytes_per_value(bitpix: i64) -> Option<usize> {
    match bitpix {
        8 => Some(1),
        16 => Some(2),
        32 | -32 => Some(4),
        64 | -64 => Some(8),
        _ => None,
    }
}

/// Bytes of an HDU's data (`|BITPIX| / 8 * GCOUNT * (PCOUNT + prod NAXISn)`).
fn data_size(hdu: &Hdu) -> Option<usize> {
    let width = bytes_per_value(hdu.bitpix)?;
    if hdu.shape.is_empty() {
        let pcount = hdu.header.number("PCOUNT").unwrap_or(0.0).max(0.0) as usize;
        return pcount.checked_mul(width);
    }
    let mut n: usize = 1;
    for &d in &hdu.shape {
        n = n.checked_mul(d)?;
    }
    let pcount = hdu.header.number("PCOUNT").unwrap_or(0.0).max(0.0) as usize;
    let gcount = hdu.header.number("GCOUNT").unwrap_or(1.0).max(1.0) as usize;
    n.checked_add(pcount)?
        .checked_mul(gcount)?
        .checked_mul(width)
}

/// The header starting at byte `at`: its cards and where its data start.
fn parse_header(bytes: &[u8], at: usize) -> std::result::Result<(Header, usize), String> {
    let mut header = Header::default();
    let mut pos = at;
    loop {
        if pos + CARD > bytes.len() {
            return Err("the header has no END card before the end of the file".into());
        }
        let card = &bytes[pos..pos + CARD];
        pos += CARD;
        if !card.iter().all(|b| (0x20..=0x7e).contains(b)) {
            return Err(format!(
                "card at byte {} is not printable ASCII (not a FITS header)",
                pos - CARD
            ));
        }
        let text = std::str::from_utf8(card).map_err(|e| e.to_string())?;
        let key = text[..8].trim_end();
        if key == "END" {
            break;
        }
        if &text[8..10] != "= " || key.is_empty() {
            continue; // commentary (COMMENT, HISTORY, blank) or a value-less card
        }
        let (value, comment) =
            parse_value(&text[10..]).map_err(|m| format!("card '{}': {m}", text.trim_end()))?;
        header.cards.push(Card {
            key: key.to_string(),
            value,
            comment,
        });
    }
    Ok((header, pos.div_ceil(BLOCK) * BLOCK))
}

/// The value and comment of a card's value field (columns 11-80).
fn parse_value(field: &str) -> std::result::Result<(Value, String), String> {
    let t = field.trim_start();
    if let Some(rest) = t.strip_prefix('\'') {
        // a string: '' is a quote inside it
        let mut s = String::new();
        let mut chars = rest.chars().peekable();
        loop {
            match chars.next() {
                Some('\'') if chars.peek() == Some(&'\'') => {
                    chars.next();
                    s.push('\'');
                }
                Some('\'') => break,
                Some(c) => s.push(c),
                None => return Err("a string without its closing quote".into()),
            }
        }
        let after: String = chars.collect();
        let comment = after.trim_start().strip_prefix('/').unwrap_or("").trim();
        return Ok((Value::Str(s.trim_end().to_string()), comment.to_string()));
    }
    let (v, comment) = match t.find('/') {
        Some(i) => (t[..i].trim(), t[i + 1..].trim()),
        None => (t.trim(), ""),
    };
    let value = match v {
        "T" => Value::Bool(true),
        "F" => Value::Bool(false),
        _ => {
            if let Ok(i) = v.parse::<i64>() {
                Value::Int(i)
            } else if let Ok(f) = v.replace(['D', 'd'], "E").parse::<f64>() {
                Value::Float(f)
            } else {
                // complex numbers and undefined values: kept as text
                Value::Str(v.to_string())
            }
        }
    };
    Ok((value, comment.to_string()))
}

/// The HDU a parsed header describes (index 0: the primary HDU).
fn describe(header: Header, index: usize, offset: usize) -> std::result::Result<Hdu, String> {
    let first = header.cards.first().map(|c| c.key.as_str()).unwrap_or("");
    let is_image = if index == 0 {
        if first != "SIMPLE" {
            return Err("the first card is not SIMPLE (not a FITS file)".into());
        }
        true
    } else {
        if first != "XTENSION" {
            return Err("an extension's first card is not XTENSION".into());
        }
        header
            .string("XTENSION")
            .is_some_and(|x| x.trim() == "IMAGE")
    };
    let bitpix = header
        .get("BITPIX")
        .and_then(Value::as_i64)
        .ok_or("no integer BITPIX")?;
    if bytes_per_value(bitpix).is_none() {
        return Err(format!("BITPIX {bitpix}; valid: 8, 16, 32, 64, -32, -64"));
    }
    let naxis = header
        .get("NAXIS")
        .and_then(Value::as_i64)
        .filter(|n| (0..=999).contains(n))
        .ok_or("no NAXIS from 0 to 999")? as usize;
    let mut shape = Vec::with_capacity(naxis);
    for i in (1..=naxis).rev() {
        let n = header
            .get(&format!("NAXIS{i}"))
            .and_then(Value::as_i64)
            .filter(|&n| n >= 0)
            .ok_or_else(|| format!("no NAXIS{i} >= 0 for NAXIS = {naxis}"))?;
        shape.push(usize::try_from(n).map_err(|e| e.to_string())?);
    }
    // random groups (NAXIS1 = 0 in the primary HDU) are not images
    let is_image = is_image
        && !(index == 0 && shape.last() == Some(&0) && naxis > 0 && header.get("GROUPS").is_some());
    let name = header
        .string("EXTNAME")
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|| {
            if index == 0 {
                "PRIMARY".into()
            } else {
                format!("HDU{}", index + 1)
            }
        });
    Ok(Hdu {
        header,
        name,
        is_image,
        bitpix,
        shape,
        offset,
    })
}

/// One image HDU to write: its extra cards, and f32 data (C order) or none.
#[derive(Debug, Clone)]
pub struct ImageHdu {
    /// `EXTNAME` (ignored for the primary HDU).
    pub name: String,
    /// Cards after the structural ones (`SIMPLE`/`XTENSION`, `BITPIX`,
    /// `NAXIS*`, `EXTNAME` are written by the writer).
    pub header: Header,
    /// The data, C order; `None` for a header-only HDU.
    pub data: Option<ArrayD<f32>>,
}

/// A card as its 80 characters.
fn format_card(key: &str, value: &Value, comment: &str) -> String {
    let v = match value {
        Value::Bool(b) => format!("{:>20}", if *b { "T" } else { "F" }),
        Value::Int(i) => format!("{i:>20}"),
        Value::Float(f) => {
            let s = if f.is_finite() {
                let t = format!("{f:E}");
                if t.contains('.') {
                    t
                } else {
                    t.replacen('E', ".0E", 1)
                }
            } else {
                "0.0".to_string()
            };
            format!("{s:>20}")
        }
        Value::Str(s) => {
            let q = format!("'{:<8}'", s.replace('\'', "''"));
            format!("{q:<20}")
        }
    };
    let mut card = format!("{key:<8}= {v}");
    if !comment.is_empty() {
        card.push_str(" / ");
        card.push_str(comment);
    }
    let mut card: String = card.chars().filter(|c| (' '..='~').contains(c)).collect();
    card.truncate(CARD);
    format!("{card:<80}")
}

/// The bytes of a file of `hdus` (the first is the primary HDU), f32 data
/// as `BITPIX = -32`.
pub fn encode(hdus: &[ImageHdu]) -> Vec<u8> {
    let mut out = Vec::new();
    for (i, hdu) in hdus.iter().enumerate() {
        let shape: Vec<usize> = hdu
            .data
            .as_ref()
            .map_or_else(Vec::new, |d| d.shape().to_vec());
        let mut text = String::new();
        if i == 0 {
            text.push_str(&format_card(
                "SIMPLE",
                &Value::Bool(true),
                "conforms to FITS 4.0",
            ));
        } else {
            text.push_str(&format_card(
                "XTENSION",
                &Value::Str("IMAGE".into()),
                "image extension",
            ));
        }
        text.push_str(&format_card(
            "BITPIX",
            &Value::Int(-32),
            "IEEE 754 single precision",
        ));
        text.push_str(&format_card(
            "NAXIS",
            &Value::Int(shape.len() as i64),
            "number of axes",
        ));
        for (j, &n) in shape.iter().rev().enumerate() {
            text.push_str(&format_card(
                &format!("NAXIS{}", j + 1),
                &Value::Int(n as i64),
                "",
            ));
        }
        if i == 0 {
            text.push_str(&format_card(
                "EXTEND",
                &Value::Bool(true),
                "extensions may follow",
            ));
        } else {
            text.push_str(&format_card("PCOUNT", &Value::Int(0), ""));
            text.push_str(&format_card("GCOUNT", &Value::Int(1), ""));
            text.push_str(&format_card(
                "EXTNAME",
                &Value::Str(hdu.name.clone()),
                "what the HDU holds",
            ));
        }
        for c in &hdu.header.cards {
            text.push_str(&format_card(&c.key, &c.value, &c.comment));
        }
        text.push_str(&format!("{:<80}", "END"));
        let mut bytes = text.into_bytes();
        bytes.resize(bytes.len().div_ceil(BLOCK) * BLOCK, b' ');
        out.extend(bytes);
        if let Some(d) = &hdu.data {
            let start = out.len();
            for v in d.iter() {
                out.extend_from_slice(&v.to_be_bytes());
            }
            let len = out.len() - start;
            out.resize(start + len.div_ceil(BLOCK) * BLOCK, 0);
        }
    }
    out
}

/// Writes `hdus` to `path` atomically ([`super::atomic::write_atomic`]).
pub fn write(path: &Path, hdus: &[ImageHdu]) -> Result<()> {
    let bytes = encode(hdus);
    super::atomic::write_atomic(path, |w| {
        use std::io::Write;
        w.write_all(&bytes).map_err(|e| Error::io(path, e))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hdu(name: &str, data: Option<ArrayD<f32>>, cards: &[(&str, Value)]) -> ImageHdu {
        let mut header = Header::default();
        for (k, v) in cards {
            header.set(k, v.clone(), "a test card");
        }
        ImageHdu {
            name: name.into(),
            header,
            data,
        }
    }

    /// Written, read back: the same cards and the same numbers; blocks of
    /// 2880 bytes; NAXIS1 the fastest axis.
    #[test]
    fn round_trip() {
        let cube = ArrayD::from_shape_fn(IxDyn(&[2, 3, 4, 5]), |i| {
            (i[0] * 1000 + i[1] * 100 + i[2] * 10 + i[3]) as f32 - 0.25
        });
        let hdus = [
            hdu(
                "",
                None,
                &[
                    ("TGROUP", Value::Float(10.737)),
                    ("NGROUPS", Value::Int(3)),
                    ("BUNIT", Value::Str("DN".into())),
                    ("OK", Value::Bool(false)),
                    ("QUOTE", Value::Str("it's".into())),
                ],
            ),
            hdu("SCI", Some(cube.clone()), &[]),
        ];
        let bytes = encode(&hdus);
        assert_eq!(bytes.len() % BLOCK, 0);
        let f = Fits::parse(bytes).unwrap();
        assert_eq!(f.hdus.len(), 2);
        let p = &f.hdus[0].header;
        assert_eq!(p.number("TGROUP"), Some(10.737));
        assert_eq!(p.get("NGROUPS"), Some(&Value::Int(3)));
        assert_eq!(p.string("BUNIT"), Some("DN"));
        assert_eq!(p.get("OK"), Some(&Value::Bool(false)));
        assert_eq!(p.string("QUOTE"), Some("it's"));
        let sci = f.find("sci").unwrap();
        assert_eq!(sci.shape, vec![2, 3, 4, 5]);
        assert_eq!(sci.header.number("NAXIS1"), Some(5.0));
        let back = f.image_f64(sci).unwrap();
        assert_eq!(back.mapv(|v| v as f32), cube);
    }

    /// Integer data with BZERO (unsigned 16-bit, as JWST's uncal files
    /// store their ramps) read as physical values.
    #[test]
    fn unsigned_16_bit_through_bzero() {
        let mut text = String::new();
        for (k, v) in [
            ("SIMPLE", Value::Bool(true)),
            ("BITPIX", Value::Int(16)),
            ("NAXIS", Value::Int(2)),
            ("NAXIS1", Value::Int(3)),
            ("NAXIS2", Value::Int(1)),
            ("BZERO", Value::Int(32768)),
            ("BSCALE", Value::Int(1)),
        ] {
            text.push_str(&format_card(k, &v, ""));
        }
        text.push_str(&format!("{:<80}", "END"));
        let mut bytes = text.into_bytes();
        bytes.resize(BLOCK, b' ');
        for v in [0u16, 32768, 65535] {
            bytes.extend_from_slice(&((i32::from(v) - 32768) as i16).to_be_bytes());
        }
        bytes.resize(2 * BLOCK, 0);
        let f = Fits::parse(bytes).unwrap();
        let a = f.image_f64(&f.hdus[0]).unwrap();
        assert_eq!(a.as_slice().unwrap(), &[0.0, 32768.0, 65535.0]);
    }

    /// Bad files are errors that say what is wrong, never a panic.
    #[test]
    fn bad_files_are_refused() {
        let good = encode(&[hdu("", Some(ArrayD::zeros(IxDyn(&[4, 4]))), &[])]);
        assert!(
            Fits::parse(good[..100].to_vec())
                .unwrap_err()
                .contains("2880")
        );
        let truncated = good[..BLOCK + 10].to_vec();
        let mut t = truncated.clone();
        t.resize(BLOCK, b' ');
        assert!(
            Fits::parse(good[..BLOCK].to_vec())
                .unwrap_err()
                .contains("declares 64 bytes")
        );
        let mut not_fits = good.clone();
        not_fits[0] = b'X';
        assert!(Fits::parse(not_fits).unwrap_err().contains("SIMPLE"));
        let mut huge = good.clone();
        let at = String::from_utf8_lossy(&huge[..BLOCK])
            .find("NAXIS1")
            .unwrap();
        huge[at..at + CARD]
            .copy_from_slice(format_card("NAXIS1", &Value::Int(i64::MAX), "").as_bytes());
        assert!(Fits::parse(huge).is_err());
        let mut binary = good;
        binary[200] = 0xff;
        assert!(Fits::parse(binary).unwrap_err().contains("ASCII"));
    }
}
