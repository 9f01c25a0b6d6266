//! YUV to RGB8 for the cameras' wire formats (BT.601, video range: what UVC cameras and
//! libcamera's encoders produce at these sizes). One pixel formula for every layout, in
//! 8.8 fixed point; the layouts (YUYV in `v4l2`, I420 here) only say where Y, U, V are.
//!
//! Invariant: a conversion writes exactly `width * height * 3` bytes or fails with a reason.

/// One pixel: luma `y`, chroma `u`, `v` (centred on 128) to RGB.
#[inline]
pub fn bt601(y: u8, u: u8, v: u8) -> [u8; 3] {
    let clip = |x: i32| (x.clamp(0, 255 << 8) >> 8) as u8;
    let (u, v) = (u as i32 - 128, v as i32 - 128);
    let c = 298 * (y as i32 - 16) + 128;
    [clip(c + 409 * v), clip(c - 100 * u - 208 * v), clip(c + 516 * u)]
}

/// Bytes of one I420 frame: the Y plane, then U and V at half width and height.
pub fn i420_len(width: usize, height: usize) -> usize {
    width * height + 2 * width.div_ceil(2) * height.div_ceil(2)
}

/// I420 (YUV 4:2:0 planar, planes packed without row padding: what `rpicam-vid --codec
/// yuv420` writes) to RGB8.
pub fn i420_to_rgb(src: &[u8], width: usize, height: usize, out: &mut [u8]) -> Result<(), String> {
    if src.len() != i420_len(width, height) {
        return Err(format!(
            "I420 frame of {} bytes, a {width}x{height} frame has {}",
            src.len(),
            i420_len(width, height)
        ));
    }
    if out.len() != width * height * 3 {
        return Err(format!(
            "RGB buffer of {} bytes, need {}",
            out.len(),
            width * height * 3
        ));
    }
    let (cw, ch) = (width.div_ceil(2), height.div_ceil(2));
    let (luma, chroma) = src.split_at(width * height);
    let (us, vs) = chroma.split_at(cw * ch);
    for (y, row) in out.chunks_exact_mut(width * 3).enumerate() {
        let (yrow, crow) = (&luma[y * width..(y + 1) * width], (y / 2) * cw);
        for (x, px) in row.chunks_exact_mut(3).enumerate() {
            px.copy_from_slice(&bt601(yrow[x], us[crow + x / 2], vs[crow + x / 2]));
        }
    }
    Ok(())
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// BT.601 video-range forward transform of one pixel, as a camera's ISP does.
    pub(crate) fn to_yuv(r: f64, g: f64, b: f64) -> (u8, u8, u8) {
        (
            (16.0 + 0.257 * r + 0.504 * g + 0.098 * b).round() as u8,
            (128.0 - 0.148 * r - 0.291 * g + 0.439 * b).round() as u8,
            (128.0 + 0.439 * r - 0.368 * g - 0.071 * b).round() as u8,
        )
    }

    /// RGB to I420, chroma averaged over each 2x2 block.
    pub(crate) fn rgb_to_i420(rgb: &[u8], width: usize, height: usize) -> Vec<u8> {
        let (cw, ch) = (width.div_ceil(2), height.div_ceil(2));
        let px = |x: usize, y: usize| {
            let i = (y.min(height - 1) * width + x.min(width - 1)) * 3;
            (rgb[i] as f64, rgb[i + 1] as f64, rgb[i + 2] as f64)
        };
        let mut out: Vec<u8> = (0..width * height)
            .map(|i| {
                let (r, g, b) = px(i % width, i / width);
                to_yuv(r, g, b).0
            })
            .collect();
        let mut u = Vec::with_capacity(cw * ch);
        let mut v = Vec::with_capacity(cw * ch);
        for cy in 0..ch {
            for cx in 0..cw {
                let block = [(0, 0), (1, 0), (0, 1), (1, 1)].map(|(dx, dy)| px(2 * cx + dx, 2 * cy + dy));
                let mean = |k: fn(&(f64, f64, f64)) -> f64| block.iter().map(k).sum::<f64>() / 4.0;
                let (_, cu, cv) = to_yuv(mean(|p| p.0), mean(|p| p.1), mean(|p| p.2));
                u.push(cu);
                v.push(cv);
            }
        }
        out.extend(u);
        out.extend(v);
        out
    }

    #[test]
    fn i420_converts_back_to_the_colours_it_was_made_from() {
        let (w, h) = (64, 48);
        let rgb = crate::v4l2::tests::test_image(w, h);
        let i420 = rgb_to_i420(&rgb, w, h);
        assert_eq!(i420.len(), i420_len(w, h));
        let mut out = vec![0u8; w * h * 3];
        i420_to_rgb(&i420, w, h, &mut out).unwrap();
        let worst = crate::v4l2::tests::worst_channel_error(&rgb, &out);
        assert!(worst <= 6, "worst channel error {worst}");
        assert_eq!(bt601(235, 128, 128), [255; 3]);
        assert_eq!(bt601(16, 128, 128), [0; 3]);
    }

    #[test]
    fn i420_of_the_wrong_size_is_refused() {
        let mut out = vec![0u8; 4 * 2 * 3];
        let e = i420_to_rgb(&[0; 11], 4, 2, &mut out).unwrap_err();
        assert!(e.contains("11 bytes") && e.contains("has 12"), "{e}");
        let e = i420_to_rgb(&[0; 12], 4, 2, &mut out[..3]).unwrap_err();
        assert!(e.contains("RGB buffer"), "{e}");
        // Odd sizes round the chroma planes up.
        assert_eq!(i420_len(5, 3), 15 + 2 * 3 * 2);
        let mut odd = vec![0u8; 5 * 3 * 3];
        i420_to_rgb(&vec![128; i420_len(5, 3)], 5, 3, &mut odd).unwrap();
    }
}
