//! Whether a PNG or JPEG file holds its whole image: the end of its structure (PNG's `IEND` chunk, JPEG's
//! EOI marker) found by walking its chunks or segments, so that data a camera appends after the image (a
//! phone's trailer, a motion photo's video) does not make a complete file look cut off.

/// A format whose end can be found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ending {
    /// PNG: the `IEND` chunk.
    Png,
    /// JPEG: the EOI marker.
    Jpeg,
}

impl Ending {
    /// The ending of `format`, `None` for a format other than PNG and JPEG.
    pub fn of(format: Option<image::ImageFormat>) -> Option<Self> {
        match format {
            Some(image::ImageFormat::Png) => Some(Ending::Png),
            Some(image::ImageFormat::Jpeg) => Some(Ending::Jpeg),
            _ => None,
        }
    }

    /// The bytes a file of this format ends with when nothing follows its image.
    pub fn last_bytes(self) -> &'static [u8] {
        match self {
            Ending::Png => &[0, 0, 0, 0, b'I', b'E', b'N', b'D', 0xAE, 0x42, 0x60, 0x82],
            Ending::Jpeg => &[0xFF, 0xD9],
        }
    }

    /// Whether `bytes`, a whole file of this format, reach its end.
    pub fn reached(self, bytes: &[u8]) -> bool {
        match self {
            Ending::Png => png_complete(bytes),
            Ending::Jpeg => jpeg_complete(bytes),
        }
    }
}

/// Whether `bytes`, a PNG file, reaches its `IEND` chunk: each chunk's length, type, data and CRC, from
/// the signature on.
fn png_complete(bytes: &[u8]) -> bool {
    const SIGNATURE: [u8; 8] = [0x89, b'P', b'N', b'G', 0x0D, 0x0A, 0x1A, 0x0A];
    if !bytes.starts_with(&SIGNATURE) {
        return false;
    }
    let mut at = SIGNATURE.len();
    while let Some(head) = bytes.get(at..at + 8) {
        let len = u32::from_be_bytes([head[0], head[1], head[2], head[3]]) as usize;
        let end = at.saturating_add(12).saturating_add(len);
        if end > bytes.len() {
            return false;
        }
        if &head[4..8] == b"IEND" {
            return true;
        }
        at = end;
    }
    false
}

/// Whether `bytes`, a JPEG file, reaches its EOI marker: each marker segment by its length, and each scan's
/// entropy-coded data up to the next marker (where `FF 00` is a stuffed byte and `FF D0`–`FF D7` a restart),
/// from SOI on. An EOI inside a segment (an EXIF thumbnail's) is not the file's.
fn jpeg_complete(bytes: &[u8]) -> bool {
    if !bytes.starts_with(&[0xFF, 0xD8]) {
        return false;
    }
    let mut at = 2;
    loop {
        if bytes.get(at) != Some(&0xFF) {
            return false;
        }
        while bytes.get(at) == Some(&0xFF) {
            at += 1;
        }
        let Some(&marker) = bytes.get(at) else { return false };
        at += 1;
        match marker {
            0xD9 => return true,
            0x01 | 0xD0..=0xD8 => continue,
            _ => {}
        }
        let Some(len) = bytes.get(at..at + 2).map(|l| usize::from(u16::from_be_bytes([l[0], l[1]]))) else {
            return false;
        };
        if len < 2 {
            return false;
        }
        at += len;
        if at > bytes.len() {
            return false;
        }
        if marker == 0xDA {
            match scan_end(bytes, at) {
                Some(next) => at = next,
                None => return false,
            }
        }
    }
}

/// The offset of the marker that ends the entropy-coded data starting at `from`, if the file has one.
fn scan_end(bytes: &[u8], from: usize) -> Option<usize> {
    let mut at = from;
    loop {
        let ff = at + bytes.get(at..)?.iter().position(|&b| b == 0xFF)?;
        match *bytes.get(ff + 1)? {
            0x00 | 0xD0..=0xD7 => at = ff + 2,
            _ => return Some(ff),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::{ImageFormat, RgbImage};
    use std::io::Cursor;

    /// A 40×30 image with some structure, encoded as `format`.
    fn encoded(format: ImageFormat) -> Vec<u8> {
        let img =
            RgbImage::from_fn(40, 30, |x, y| image::Rgb([(x * 6) as u8, (y * 8) as u8, ((x ^ y) * 9) as u8]));
        let mut out = Cursor::new(Vec::new());
        img.write_to(&mut out, format).expect("encode");
        out.into_inner()
    }

    #[test]
    fn a_whole_file_is_complete_and_every_cut_of_it_is_not() {
        for (format, complete) in
            [(ImageFormat::Png, png_complete as fn(&[u8]) -> bool), (ImageFormat::Jpeg, jpeg_complete)]
        {
            let bytes = encoded(format);
            assert!(complete(&bytes), "{format:?} whole");
            for cut in 0..bytes.len() {
                assert!(!complete(&bytes[..cut]), "{format:?} cut to {cut} of {} bytes", bytes.len());
            }
        }
    }

    #[test]
    fn data_appended_after_the_image_leaves_it_complete() {
        let trailer: Vec<u8> = (0..5000u32).map(|i| (i * 7 % 251) as u8).collect();
        for (format, complete) in
            [(ImageFormat::Png, png_complete as fn(&[u8]) -> bool), (ImageFormat::Jpeg, jpeg_complete)]
        {
            let mut bytes = encoded(format);
            bytes.extend_from_slice(&trailer);
            assert!(complete(&bytes), "{format:?} with a 5000-byte trailer");
        }
    }

    #[test]
    fn an_eoi_inside_a_segment_is_not_the_files_end() {
        let whole = encoded(ImageFormat::Jpeg);
        // An APP1 segment holding a thumbnail-like payload that ends with EOI, put right after SOI.
        let payload = [0xFF, 0xD8, 0x12, 0x34, 0xFF, 0xD9];
        let mut bytes = vec![0xFF, 0xD8, 0xFF, 0xE1, 0x00, (payload.len() + 2) as u8];
        bytes.extend_from_slice(&payload);
        let cut_at = bytes.len() + 40;
        bytes.extend_from_slice(&whole[2..]);
        assert!(jpeg_complete(&bytes), "the whole file with the thumbnail");
        assert!(!jpeg_complete(&bytes[..cut_at]), "cut after the thumbnail's EOI");
    }
}
