//! The exposure settings recorded in one bracket file's EXIF, read as leniently as exiftool
//! reads them: partial or slightly malformed EXIF still gives its exposure tags, and every
//! liberty taken is reported in words (which the bracket stage turns into warnings).
//!
//! The `exif` crate (kamadak-exif) parses the TIFF structure with `continue_on_error`, so a
//! bad next-IFD pointer (Python's piexif writes one after the Exif IFD), a value offset past
//! the end, a loop of IFDs or a truncated IFD drop only what they spoil. On top of it:
//! a JPEG `APP1` whose header is `Exif\0` followed by any byte (not only `\0`); an exposure tag
//! found in another IFD than the Exif IFD; a value stored as another numeric type than the
//! standard's (SRATIONAL, DOUBLE, LONG, ...); `ShutterSpeedValue` / `ApertureValue` (APEX)
//! when `ExposureTime` / `FNumber` are missing; `RecommendedExposureIndex`,
//! `StandardOutputSensitivity` or `ISOSpeed` when `ISOSpeedRatings` is. Odd value offsets,
//! values overlapping an IFD and a missing `ExifVersion` (required by the standard) do not
//! matter to the parser; [`structure_problems`] walks the TIFF structure for them and they are
//! reported too. Owns no decision about what is a usable exposure: [`crate::hdr::brackets`]
//! checks the values.

use std::io::Cursor;

use exif::{Context, Field, In, Value};

/// EXIF tag numbers read here.
mod tag {
    pub const EXPOSURE_TIME: u16 = 0x829a;
    pub const F_NUMBER: u16 = 0x829d;
    pub const ISO_SPEED_RATINGS: u16 = 0x8827;
    pub const STANDARD_OUTPUT_SENSITIVITY: u16 = 0x8831;
    pub const RECOMMENDED_EXPOSURE_INDEX: u16 = 0x8832;
    pub const ISO_SPEED: u16 = 0x8833;
    pub const SHUTTER_SPEED_VALUE: u16 = 0x9201;
    pub const APERTURE_VALUE: u16 = 0x9202;
    pub const WHITE_BALANCE: u16 = 0xa403;
}

/// What one file's EXIF says about its exposure. Units: seconds, f-number `N`, ISO speed.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ExifExposure {
    /// `ExposureTime` (or `2^-ShutterSpeedValue`), seconds, when recorded.
    pub exposure_time: Option<f64>,
    /// `FNumber` (or `2^(ApertureValue / 2)`), when recorded.
    pub f_number: Option<f64>,
    /// `ISOSpeedRatings` (or another sensitivity tag), when recorded.
    pub iso: Option<f64>,
    /// `WhiteBalance` (0 auto, 1 manual), when recorded.
    pub white_balance: Option<u32>,
    /// Why the file has no usable EXIF at all (none there, or unreadable), when so.
    pub absent: Option<String>,
    /// What was wrong with the EXIF that was read, or which liberty was taken, in words.
    pub problems: Vec<String>,
}

/// Reads the exposure tags of a JPEG, PNG or TIFF file's `bytes` (see the module docs).
pub fn read_exif_exposure(bytes: &[u8]) -> ExifExposure {
    let mut reader = exif::Reader::new();
    reader.continue_on_error(true);
    let mut out = ExifExposure::default();
    let parsed = match reader.read_from_container(&mut Cursor::new(bytes)) {
        Err(e @ (exif::Error::NotFound(_) | exif::Error::InvalidFormat(_))) if bytes.starts_with(&[0xff, 0xd8]) => {
            match jpeg_app1_with_loose_header(bytes) {
                Some((tiff, header_byte)) => {
                    out.problems.push(format!("its JPEG APP1 header is \"Exif\\0\\x{header_byte:02x}\", not \"Exif\\0\\0\""));
                    reader.read_raw(tiff.to_vec())
                }
                None => Err(e),
            }
        }
        other => other,
    };
    let exif = match parsed {
        Ok(e) => e,
        Err(exif::Error::PartialResult(partial)) => {
            let (e, errors) = partial.into_inner();
            let what: Vec<String> = errors.iter().map(describe).collect();
            out.problems.push(format!("its EXIF data is malformed ({}); read what could be read", what.join("; ")));
            e
        }
        Err(exif::Error::NotFound(_)) => {
            out.absent = Some("the file has no EXIF data".into());
            return out;
        }
        Err(e) => {
            out.absent = Some(format!("its EXIF data is unreadable ({e})"));
            return out;
        }
    };
    let fields: Vec<&Field> = exif.fields().collect();
    let mut problems = std::mem::take(&mut out.problems);
    problems.extend(structure_problems(exif.buf()));

    out.exposure_time = find_number(&fields, tag::EXPOSURE_TIME, "ExposureTime", "RATIONAL", &mut problems);
    if out.exposure_time.is_none() {
        out.exposure_time = find_number(&fields, tag::SHUTTER_SPEED_VALUE, "ShutterSpeedValue", "SRATIONAL", &mut problems).map(|tv| (-tv).exp2());
        if out.exposure_time.is_some() {
            problems.push("no ExposureTime: the time comes from ShutterSpeedValue (APEX, rounded by the camera)".into());
        }
    }
    out.f_number = find_number(&fields, tag::F_NUMBER, "FNumber", "RATIONAL", &mut problems);
    if out.f_number.is_none() {
        out.f_number = find_number(&fields, tag::APERTURE_VALUE, "ApertureValue", "RATIONAL", &mut problems).map(|av| (av / 2.0).exp2());
        if out.f_number.is_some() {
            problems.push("no FNumber: the aperture comes from ApertureValue (APEX)".into());
        }
    }
    out.iso = find_number(&fields, tag::ISO_SPEED_RATINGS, "ISOSpeedRatings", "SHORT", &mut problems);
    if out.iso.is_none() {
        for (t, name) in [
            (tag::RECOMMENDED_EXPOSURE_INDEX, "RecommendedExposureIndex"),
            (tag::STANDARD_OUTPUT_SENSITIVITY, "StandardOutputSensitivity"),
            (tag::ISO_SPEED, "ISOSpeed"),
        ] {
            if let Some(iso) = find_number(&fields, t, name, "LONG", &mut problems) {
                out.iso = Some(iso);
                problems.push(format!("no ISOSpeedRatings: the ISO comes from {name}"));
                break;
            }
        }
    }
    out.white_balance = find_number(&fields, tag::WHITE_BALANCE, "WhiteBalance", "SHORT", &mut problems).filter(|w| w.fract() == 0.0 && *w >= 0.0).map(|w| w as u32);
    out.problems = problems;
    out
}

/// TIFF tags that point at a sub-IFD: Exif, GPS, Interoperability.
const SUB_IFD_TAGS: [u16; 3] = [0x8769, 0x8825, 0xa005];

/// `ExifVersion`, which the standard requires in the Exif IFD.
const EXIF_VERSION: u16 = 0x9000;

/// Bytes of one value of TIFF type `typ` (0 for an unknown type).
fn type_size(typ: u16) -> usize {
    match typ {
        1 | 2 | 6 | 7 => 1,
        3 | 8 => 2,
        4 | 9 | 11 => 4,
        5 | 10 | 12 => 8,
        _ => 0,
    }
}

/// What exiftool warns about in a TIFF structure `tiff` (header, IFD0 and the IFDs it chains or
/// points at) and the `exif` crate passes over: a value at an odd offset (TIFF aligns them to
/// words), a value overlapping an IFD, an Exif IFD without `ExifVersion`. Structural damage the
/// parser reports itself (offsets past the end, loops) is left to it.
pub fn structure_problems(tiff: &[u8]) -> Vec<String> {
    let little = match tiff.get(..4) {
        Some(b"II*\0") => true,
        Some(b"MM\0*") => false,
        _ => return Vec::new(),
    };
    let u16_at = |at: usize| tiff.get(at..at + 2).map(|b| if little { u16::from_le_bytes([b[0], b[1]]) } else { u16::from_be_bytes([b[0], b[1]]) });
    let u32_at = |at: usize| {
        tiff.get(at..at + 4).map(|b| {
            let b = [b[0], b[1], b[2], b[3]];
            if little { u32::from_le_bytes(b) } else { u32::from_be_bytes(b) }
        })
    };
    // (offset, name) of each IFD to walk; their byte ranges, then the out-of-line values.
    let mut queue: Vec<(usize, String)> = u32_at(4).map(|o| (o as usize, "IFD0".to_string())).into_iter().collect();
    let mut ifds: Vec<(usize, usize, String)> = Vec::new();
    let mut values: Vec<(u16, usize, usize, String)> = Vec::new();
    let mut problems = Vec::new();
    while let Some((at, name)) = queue.pop() {
        if ifds.len() >= 16 || ifds.iter().any(|i| i.0 == at) {
            continue;
        }
        let Some(count) = u16_at(at) else { continue };
        let end = at + 2 + 12 * usize::from(count) + 4;
        if end > tiff.len() {
            continue;
        }
        ifds.push((at, end, name.clone()));
        let mut has_version = false;
        for k in 0..usize::from(count) {
            let e = at + 2 + 12 * k;
            let (Some(tag), Some(typ), Some(n), Some(field)) = (u16_at(e), u16_at(e + 2), u32_at(e + 4), u32_at(e + 8)) else { continue };
            has_version |= tag == EXIF_VERSION;
            if SUB_IFD_TAGS.contains(&tag) {
                let sub = match tag {
                    0x8769 => "the Exif IFD",
                    0x8825 => "the GPS IFD",
                    _ => "the Interoperability IFD",
                };
                queue.push((field as usize, sub.to_string()));
            }
            let size = type_size(typ).saturating_mul(n as usize);
            if size > 4 {
                values.push((tag, field as usize, size, name.clone()));
            }
        }
        if name == "the Exif IFD" && !has_version {
            problems.push("the Exif IFD has no ExifVersion, which the standard requires".to_string());
        }
        if name == "IFD0" {
            if let Some(next) = u32_at(end - 4).filter(|&n| n != 0) {
                queue.push((next as usize, "IFD1".to_string()));
            }
        }
    }
    for (tag, at, size, ifd) in values {
        if at + size > tiff.len() {
            continue;
        }
        if at % 2 == 1 {
            problems.push(format!("the value of tag 0x{tag:04x} in {ifd} is at an odd offset ({at}; TIFF aligns values to 2 bytes)"));
        }
        if let Some((_, _, other)) = ifds.iter().find(|(s, e, _)| at < *e && *s < at + size) {
            problems.push(format!("the value of tag 0x{tag:04x} in {ifd} overlaps {other}"));
        }
    }
    problems
}

/// One of the `exif` crate's parse errors in words a photographer can pass on.
fn describe(e: &exif::Error) -> String {
    match e {
        exif::Error::InvalidFormat("Unexpected next IFD") => "a bad next-IFD pointer after a sub-IFD (piexif writes one)".into(),
        exif::Error::InvalidFormat("Truncated IFD count") => "an IFD offset past the end of the data".into(),
        exif::Error::InvalidFormat("Truncated field value") => "a value offset past the end of the data".into(),
        exif::Error::InvalidFormat("Truncated IFD") => "an IFD cut short by the end of the data".into(),
        exif::Error::InvalidFormat("Already visited IFD detected") => "IFDs that point back at each other".into(),
        exif::Error::InvalidFormat("Limit the IFD count to 8") => "more than 8 IFDs chained".into(),
        other => other.to_string(),
    }
}

/// The first value of tag `tag` as a number: from the primary image's Exif IFD where it
/// belongs, else from any IFD (noted in `problems`), of any numeric type (a type other than
/// `standard` is noted too). `None` when absent or not numeric.
fn find_number(fields: &[&Field], tag: u16, name: &str, standard: &str, problems: &mut Vec<String>) -> Option<f64> {
    let wanted = |f: &&&Field| f.tag.number() == tag && matches!(f.tag.context(), Context::Exif | Context::Tiff);
    let in_place = fields.iter().find(|f| wanted(f) && f.tag.context() == Context::Exif && f.ifd_num == In::PRIMARY);
    let field = in_place.or_else(|| fields.iter().find(wanted))?;
    let (value, type_name) = first_number(&field.value)?;
    if in_place.is_none() {
        let ifd = match (field.tag.context(), field.ifd_num) {
            (Context::Tiff, In::PRIMARY) => "IFD0".to_string(),
            (Context::Tiff, n) => format!("IFD{}", n.index()),
            (_, n) => format!("the Exif IFD of image {}", n.index()),
        };
        problems.push(format!("{name} is in {ifd}, not in the primary image's Exif IFD"));
    }
    if type_name != standard {
        problems.push(format!("{name} is stored as {type_name}, not {standard}"));
    }
    Some(value)
}

/// The first element of a numeric EXIF value and the name of its TIFF type.
fn first_number(value: &Value) -> Option<(f64, &'static str)> {
    let v = match value {
        Value::Rational(v) => (v.first()?.to_f64(), "RATIONAL"),
        Value::SRational(v) => (v.first()?.to_f64(), "SRATIONAL"),
        Value::Short(v) => (f64::from(*v.first()?), "SHORT"),
        Value::Long(v) => (f64::from(*v.first()?), "LONG"),
        Value::Byte(v) => (f64::from(*v.first()?), "BYTE"),
        Value::SShort(v) => (f64::from(*v.first()?), "SSHORT"),
        Value::SLong(v) => (f64::from(*v.first()?), "SLONG"),
        Value::SByte(v) => (f64::from(*v.first()?), "SBYTE"),
        Value::Float(v) => (f64::from(*v.first()?), "FLOAT"),
        Value::Double(v) => (*v.first()?, "DOUBLE"),
        _ => return None,
    };
    Some(v)
}

/// The TIFF data of a JPEG's first `APP1` segment whose header is `Exif\0` followed by a byte
/// other than `\0` (which the `exif` crate does not look for), and that byte. Stops at the
/// start of scan.
fn jpeg_app1_with_loose_header(bytes: &[u8]) -> Option<(&[u8], u8)> {
    let mut i = 2;
    while i + 4 <= bytes.len() {
        if bytes[i] != 0xff {
            return None;
        }
        let marker = bytes[i + 1];
        if marker == 0xff {
            i += 1;
            continue;
        }
        if marker == 0xda || marker == 0xd9 {
            return None;
        }
        let len = usize::from(u16::from_be_bytes([bytes[i + 2], bytes[i + 3]]));
        let segment = bytes.get(i + 4..i + 2 + len)?;
        if marker == 0xe1 && segment.len() > 6 && segment.starts_with(b"Exif\0") && segment[5] != 0 {
            return Some((&segment[6..], segment[5]));
        }
        i += 2 + len;
    }
    None
}
