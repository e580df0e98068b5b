//! Camera frames into policy images: decode MJPEG or YUYV 4:2:2 to RGB, then center-crop to the
//! output's aspect ratio and area-average down (or sample up) to the policy size (224x224).
//! Cropping instead of stretching keeps objects' proportions as the policy saw them in training.

use crate::devices::Image;
use std::sync::Arc;

/// What a camera delivers per frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum PixelLayout {
    Mjpeg,
    Yuyv,
}

/// Why a frame could not be turned into an image.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum FrameError {
    #[error("JPEG frame: {0}")]
    Jpeg(String),
    #[error("JPEG frame is {got_w}x{got_h}, the stream was negotiated at {want_w}x{want_h}")]
    JpegSize { got_w: u32, got_h: u32, want_w: u32, want_h: u32 },
    #[error("YUYV frame has {got} bytes, {want} needed for {width}x{height}")]
    YuyvSize { got: usize, want: usize, width: u32, height: u32 },
}

/// Decode one captured frame of `width` x `height` and fit it to `out_w` x `out_h`.
pub(crate) fn frame_to_image(
    layout: PixelLayout,
    data: &[u8],
    width: u32,
    height: u32,
    out_w: u32,
    out_h: u32,
) -> Result<Image, FrameError> {
    let rgb = match layout {
        PixelLayout::Mjpeg => decode_jpeg(data, width, height)?,
        PixelLayout::Yuyv => yuyv_to_rgb(data, width, height)?,
    };
    Ok(crop_resize(&rgb, width, height, out_w, out_h))
}

fn decode_jpeg(data: &[u8], width: u32, height: u32) -> Result<Vec<u8>, FrameError> {
    use zune_jpeg::zune_core::colorspace::ColorSpace;
    use zune_jpeg::zune_core::options::DecoderOptions;
    let options = DecoderOptions::default().jpeg_set_out_colorspace(ColorSpace::RGB);
    let mut decoder = zune_jpeg::JpegDecoder::new_with_options(std::io::Cursor::new(data), options);
    let rgb = decoder.decode().map_err(|e| FrameError::Jpeg(e.to_string()))?;
    let (w, h) = decoder.dimensions().map(|(w, h)| (w as u32, h as u32)).unwrap_or((0, 0));
    if (w, h) != (width, height) || rgb.len() != (w * h * 3) as usize {
        return Err(FrameError::JpegSize { got_w: w, got_h: h, want_w: width, want_h: height });
    }
    Ok(rgb)
}

/// YUYV (Y0 U Y1 V per two pixels), BT.601 limited range, as UVC cameras send it.
pub(crate) fn yuyv_to_rgb(data: &[u8], width: u32, height: u32) -> Result<Vec<u8>, FrameError> {
    let want = (width * height * 2) as usize;
    if data.len() < want || width % 2 != 0 {
        return Err(FrameError::YuyvSize { got: data.len(), want, width, height });
    }
    let mut rgb = Vec::with_capacity((width * height * 3) as usize);
    for px in data[..want].chunks_exact(4) {
        let (u, v) = (f32::from(px[1]) - 128.0, f32::from(px[3]) - 128.0);
        for y in [px[0], px[2]] {
            let c = 1.164 * (f32::from(y) - 16.0);
            for value in [c + 1.596 * v, c - 0.392 * u - 0.813 * v, c + 2.017 * u] {
                rgb.push(value.round().clamp(0.0, 255.0) as u8);
            }
        }
    }
    Ok(rgb)
}

/// Center-crop `rgb` (w x h) to the aspect ratio of `out_w` x `out_h`, then resize by averaging
/// the source pixels each output pixel covers (nearest pixel when enlarging).
pub(crate) fn crop_resize(rgb: &[u8], w: u32, h: u32, out_w: u32, out_h: u32) -> Image {
    // The largest centered window with the output's aspect ratio.
    let (crop_w, crop_h) = if u64::from(w) * u64::from(out_h) > u64::from(h) * u64::from(out_w) {
        ((u64::from(h) * u64::from(out_w) / u64::from(out_h)) as u32, h)
    } else {
        (w, (u64::from(w) * u64::from(out_h) / u64::from(out_w)) as u32)
    };
    let (x0, y0) = ((w - crop_w) / 2, (h - crop_h) / 2);
    let mut out = Vec::with_capacity((out_w * out_h * 3) as usize);
    let span = |i: u32, crop: u32, out: u32| {
        let a = (u64::from(i) * u64::from(crop) / u64::from(out)) as u32;
        let b = ((u64::from(i + 1) * u64::from(crop)).div_ceil(u64::from(out)) as u32).max(a + 1);
        (a, b.min(crop))
    };
    for oy in 0..out_h {
        let (ya, yb) = span(oy, crop_h, out_h);
        for ox in 0..out_w {
            let (xa, xb) = span(ox, crop_w, out_w);
            let mut sum = [0u32; 3];
            for y in ya..yb {
                let row = ((y0 + y) * w) as usize;
                for x in xa..xb {
                    let i = (row + (x0 + x) as usize) * 3;
                    for c in 0..3 {
                        sum[c] += u32::from(rgb[i + c]);
                    }
                }
            }
            let n = (yb - ya) * (xb - xa);
            out.extend(sum.iter().map(|s| ((s + n / 2) / n) as u8));
        }
    }
    Image { width: out_w, height: out_h, rgb: Arc::new(out) }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pixel(img: &Image, x: u32, y: u32) -> [u8; 3] {
        let i = ((y * img.width + x) * 3) as usize;
        [img.rgb[i], img.rgb[i + 1], img.rgb[i + 2]]
    }

    #[test]
    fn yuyv_primaries_decode_to_their_colours() {
        // Limited-range BT.601: white, black, and pure red (Y 81, U 90, V 240).
        let data = [235, 128, 235, 128, 16, 128, 16, 128, 81, 90, 81, 240];
        let rgb = yuyv_to_rgb(&data, 6, 1).unwrap();
        assert_eq!(&rgb[0..3], &[255, 255, 255]);
        assert_eq!(&rgb[6..9], &[0, 0, 0]);
        let red = &rgb[12..15];
        assert!(red[0] > 240 && red[1] < 10 && red[2] < 10, "{red:?}");
        let err = yuyv_to_rgb(&data[..10], 6, 1).unwrap_err();
        assert!(err.to_string().contains("10 bytes, 12 needed"), "{err}");
    }

    #[test]
    fn wide_frames_are_center_cropped_and_averaged() {
        // 8x4, left quarter red, right quarter blue, middle half green: the square crop is the
        // middle 4x4, which is all green.
        let mut rgb = Vec::new();
        for _y in 0..4 {
            for x in 0..8 {
                rgb.extend(match x {
                    0 | 1 => [255, 0, 0],
                    6 | 7 => [0, 0, 255],
                    _ => [0, 255, 0],
                });
            }
        }
        let img = crop_resize(&rgb, 8, 4, 2, 2);
        assert_eq!((img.width, img.height), (2, 2));
        for (x, y) in [(0, 0), (1, 1)] {
            assert_eq!(pixel(&img, x, y), [0, 255, 0]);
        }
        // A 2x2 checker averaged into one pixel is mid-grey.
        let img = crop_resize(&[0, 0, 0, 255, 255, 255, 255, 255, 255, 0, 0, 0], 2, 2, 1, 1);
        assert_eq!(pixel(&img, 0, 0), [128, 128, 128]);
        // Enlarging repeats pixels.
        let img = crop_resize(&[10, 20, 30], 1, 1, 3, 3);
        assert_eq!(pixel(&img, 2, 2), [10, 20, 30]);
    }

    #[test]
    fn mjpeg_frames_decode_and_wrong_sizes_are_named() {
        let (w, h) = (64u16, 48u16);
        let rgb: Vec<u8> = (0..u32::from(w) * u32::from(h)).flat_map(|i| [(i % 64 * 4) as u8, 128, 64]).collect();
        let mut jpeg = Vec::new();
        jpeg_encoder::Encoder::new(&mut jpeg, 95).encode(&rgb, w, h, jpeg_encoder::ColorType::Rgb).unwrap();
        let img = frame_to_image(PixelLayout::Mjpeg, &jpeg, 64, 48, 224, 224).unwrap();
        assert_eq!((img.width, img.height, img.rgb.len()), (224, 224, 224 * 224 * 3));
        let [_, g, b] = pixel(&img, 112, 112);
        assert!((i32::from(g) - 128).abs() < 6 && (i32::from(b) - 64).abs() < 6, "{g} {b}");
        let err = frame_to_image(PixelLayout::Mjpeg, &jpeg, 640, 480, 224, 224).unwrap_err();
        assert!(err.to_string().contains("64x48") && err.to_string().contains("640x480"), "{err}");
        let err = frame_to_image(PixelLayout::Mjpeg, &jpeg[..40], 64, 48, 224, 224).unwrap_err();
        assert!(err.to_string().starts_with("JPEG frame"), "{err}");
    }
}
