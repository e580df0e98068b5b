//! JPEG encoding of camera frames, and decoding them again for training. Runs on the recorder thread, never in the caller: a 224x224
//! frame takes about a millisecond, which the control loop must not pay.

use crate::devices::Image;
use jpeg_encoder::{ColorType, Encoder};

/// Encode an RGB8 image as baseline JPEG at `quality` (1..=100).
pub(crate) fn encode_jpeg(image: &Image, quality: u8) -> Result<Vec<u8>, String> {
    let (Ok(width), Ok(height)) = (u16::try_from(image.width), u16::try_from(image.height)) else {
        return Err(format!("image {}x{} is larger than JPEG allows (65535)", image.width, image.height));
    };
    let expected = usize::from(width) * usize::from(height) * 3;
    if image.rgb.len() != expected || expected == 0 {
        return Err(format!(
            "image {}x{} has {} bytes, expected {expected} (RGB8)",
            image.width,
            image.height,
            image.rgb.len()
        ));
    }
    // Camera JPEGs of this size come out around a tenth of the raw bytes.
    let mut out = Vec::with_capacity(expected / 8);
    Encoder::new(&mut out, quality.clamp(1, 100))
        .encode(&image.rgb, width, height, ColorType::Rgb)
        .map_err(|e| format!("JPEG encoding failed: {e}"))?;
    Ok(out)
}

/// Decode a recorded camera JPEG into an RGB8 image.
pub(crate) fn decode_jpeg(data: &[u8]) -> Result<Image, String> {
    use zune_jpeg::zune_core::colorspace::ColorSpace;
    use zune_jpeg::zune_core::options::DecoderOptions;
    let options = DecoderOptions::default().jpeg_set_out_colorspace(ColorSpace::RGB);
    let mut decoder = zune_jpeg::JpegDecoder::new_with_options(std::io::Cursor::new(data), options);
    let rgb = decoder.decode().map_err(|e| format!("JPEG decoding failed: {e}"))?;
    let (w, h) = decoder.dimensions().unwrap_or((0, 0));
    if rgb.len() != w * h * 3 || rgb.is_empty() {
        return Err(format!("JPEG decoded to {} bytes for {w}x{h} RGB", rgb.len()));
    }
    Ok(Image { width: w as u32, height: h as u32, rgb: std::sync::Arc::new(rgb) })
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use std::sync::Arc;

    #[test]
    fn encodes_a_jpeg_and_refuses_wrong_sizes() {
        let img = Image { width: 16, height: 8, rgb: Arc::new((0..16 * 8 * 3).map(|i| (i % 251) as u8).collect()) };
        let jpeg = encode_jpeg(&img, 85).unwrap();
        assert_eq!(&jpeg[..2], &[0xff, 0xd8]);
        let bad = Image { width: 16, height: 8, rgb: Arc::new(vec![0; 10]) };
        assert!(encode_jpeg(&bad, 85).unwrap_err().contains("expected 384"));
    }
}
