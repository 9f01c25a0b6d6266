//! Frame to network input, Ultralytics' way: scale to fit the input keeping the
//! aspect ratio (bilinear, half-pixel centres as OpenCV's INTER_LINEAR), centre it, pad
//! with grey 114, scale to 0..1, planar RGB. One pass into a buffer that lives across
//! frames, laid out as an NCNN 3-D Mat (channel stride aligned to 16 bytes), so NCNN reads
//! it in place: no allocation and no copy per frame.

/// Where a `width x height` frame goes in the `input_w x input_h` input (square, as
/// Ultralytics exports by default, or the frame's own shape: `imgsz=[480, 640]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Placement {
    pub input_w: u32,
    pub input_h: u32,
    pub resized_w: u32,
    pub resized_h: u32,
    pub top: u32,
    pub bottom: u32,
    pub left: u32,
    pub right: u32,
}

/// Scaled to fit, centred, the rest padded (Ultralytics rounds the split of an odd
/// padding this same way).
pub fn letterbox(width: u32, height: u32, size: u32) -> Placement {
    letterbox_into(width, height, size, size)
}

/// The same into an input of any shape.
pub fn letterbox_into(width: u32, height: u32, input_w: u32, input_h: u32) -> Placement {
    let r = (input_w as f64 / width as f64).min(input_h as f64 / height as f64);
    let resized_w = ((width as f64 * r).round() as u32).clamp(1, input_w);
    let resized_h = ((height as f64 * r).round() as u32).clamp(1, input_h);
    let dw = (input_w - resized_w) as f64 / 2.0;
    let dh = (input_h - resized_h) as f64 / 2.0;
    Placement {
        input_w,
        input_h,
        resized_w,
        resized_h,
        top: (dh - 0.1).round() as u32,
        bottom: (dh + 0.1).round() as u32,
        left: (dw - 0.1).round() as u32,
        right: (dw + 0.1).round() as u32,
    }
}

/// A planar float tensor of 3 channels, `width x height`, channel stride `cstep` floats.
#[derive(Debug, Default)]
pub struct InputTensor {
    pub data: Vec<f32>,
    pub width: usize,
    pub height: usize,
    pub cstep: usize,
}

const PAD: f32 = 114.0 / 255.0;

/// Why an RGB8 frame of `len` bytes described as `width` x `height`, `stride` bytes a row,
/// cannot be read, if it cannot: empty, rows shorter than the width, or fewer bytes than
/// the rows need (the description comes from another process: never trusted).
pub fn check_frame(len: usize, width: u32, height: u32, stride: u32) -> Result<(), String> {
    let (w, h, s) = (width as u64, height as u64, stride as u64);
    if w == 0 || h == 0 {
        return Err(format!(
            "frame {width}x{height}: width and height must be at least 1"
        ));
    }
    if s < w * 3 {
        return Err(format!(
            "frame {width}x{height}: stride {stride} is shorter than a row of RGB8 ({} bytes)",
            w * 3
        ));
    }
    let need = s * (h - 1) + w * 3;
    if (len as u64) < need {
        return Err(format!(
            "frame {width}x{height} stride {stride}: {len} bytes, {need} needed"
        ));
    }
    Ok(())
}

impl InputTensor {
    /// Fills the tensor from RGB8 pixels (`stride` bytes a row) placed as `at` says; a
    /// frame [`check_frame`] refuses is refused with its reason and leaves the tensor.
    pub fn fill(
        &mut self,
        rgb: &[u8],
        width: u32,
        height: u32,
        stride: u32,
        at: &Placement,
    ) -> Result<(), String> {
        check_frame(rgb.len(), width, height, stride)?;
        let (w, h, stride) = (width as usize, height as usize, stride as usize);
        let (size, rows) = (at.input_w as usize, at.input_h as usize);
        // NCNN aligns each channel to 16 bytes.
        let cstep = (size * rows).div_ceil(4) * 4;
        if (self.width, self.height) != (size, rows) || self.data.len() != cstep * 3 {
            self.data = vec![PAD; cstep * 3];
            (self.width, self.height) = (size, rows);
            self.cstep = cstep;
        }
        let (rw, rh) = (at.resized_w as usize, at.resized_h as usize);
        let (left, top) = (at.left as usize, at.top as usize);
        for plane in self.data.chunks_exact_mut(cstep) {
            // Padding rows and columns (the image region is overwritten below).
            plane[..top * size].fill(PAD);
            plane[(top + rh) * size..size * rows].fill(PAD);
            for y in top..top + rh {
                plane[y * size..y * size + left].fill(PAD);
                plane[y * size + left + rw..(y + 1) * size].fill(PAD);
            }
        }
        let (r_plane, rest) = self.data.split_at_mut(cstep);
        let (g_plane, b_plane) = rest.split_at_mut(cstep);
        let k = 1.0 / 255.0;
        if rw == w && rh == h {
            for y in 0..h {
                let row = &rgb[y * stride..y * stride + w * 3];
                let o = (y + top) * size + left;
                for (x, px) in row.chunks_exact(3).enumerate() {
                    r_plane[o + x] = px[0] as f32 * k;
                    g_plane[o + x] = px[1] as f32 * k;
                    b_plane[o + x] = px[2] as f32 * k;
                }
            }
            return Ok(());
        }
        // Bilinear with half-pixel centres; the horizontal taps are the same for every row.
        let taps = |dst: usize, src: usize| -> Vec<(usize, usize, f32)> {
            let scale = src as f32 / dst as f32;
            (0..dst)
                .map(|d| {
                    let s = ((d as f32 + 0.5) * scale - 0.5).max(0.0);
                    let i0 = (s as usize).min(src - 1);
                    let i1 = (i0 + 1).min(src - 1);
                    (i0, i1, s - i0 as f32)
                })
                .collect()
        };
        let xs = taps(rw, w);
        for (dy, &(y0, y1, fy)) in taps(rh, h).iter().enumerate() {
            let (row0, row1) = (&rgb[y0 * stride..], &rgb[y1 * stride..]);
            let o = (dy + top) * size + left;
            for (dx, &(x0, x1, fx)) in xs.iter().enumerate() {
                let mut v = [0f32; 3];
                for (c, out) in v.iter_mut().enumerate() {
                    let a = row0[x0 * 3 + c] as f32 * (1.0 - fx) + row0[x1 * 3 + c] as f32 * fx;
                    let b = row1[x0 * 3 + c] as f32 * (1.0 - fx) + row1[x1 * 3 + c] as f32 * fx;
                    *out = (a * (1.0 - fy) + b * fy) * k;
                }
                r_plane[o + dx] = v[0];
                g_plane[o + dx] = v[1];
                b_plane[o + dx] = v[2];
            }
        }
        Ok(())
    }

    /// The value of channel `c` at (x, y) of the input.
    pub fn at(&self, c: usize, x: usize, y: usize) -> f32 {
        self.data[c * self.cstep + y * self.width + x]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_that_are_not_what_their_header_says_are_refused() {
        let at = letterbox(4, 4, 32);
        let mut t = InputTensor::default();
        for (len, w, h, stride, why) in [
            (48, 0, 4, 12, "at least 1"),
            (48, 4, 0, 12, "at least 1"),
            (48, 4, 4, 11, "shorter than a row"),
            (47, 4, 4, 12, "needed"),
            (48, 4, 5, 12, "needed"),
            (1000, 100, u32::MAX, 300, "needed"),
        ] {
            let e = check_frame(len, w, h, stride).unwrap_err();
            assert!(e.contains(why), "{w}x{h} stride {stride}, {len} bytes: {e}");
            if len < 1000 {
                assert!(t.fill(&vec![0u8; len], w, h, stride, &at).is_err());
            }
        }
        check_frame(48, 4, 4, 12).unwrap();
        // The last row need not be padded to the stride.
        check_frame(16 * 3 + 12, 4, 4, 16).unwrap();
        t.fill(&[7u8; 48], 4, 4, 12, &at).unwrap();
    }

    #[test]
    fn letterbox_matches_ultralytics_for_camera_frames() {
        // 640x480 into 320: scale 0.5, 320x240, 40 px of grey above and below.
        let p = letterbox(640, 480, 320);
        assert_eq!(
            (p.resized_w, p.resized_h, p.top, p.bottom, p.left, p.right),
            (320, 240, 40, 40, 0, 0)
        );
        // Into 640: no scaling, 80 px above and below.
        let p = letterbox(640, 480, 640);
        assert_eq!((p.resized_w, p.resized_h, p.top, p.bottom), (640, 480, 80, 80));
        // 41 px of padding split 20 / 21, as Ultralytics' round(dh -/+ 0.1) does.
        let p = letterbox(100, 59, 100);
        assert_eq!((p.resized_h, p.top, p.bottom), (59, 20, 21));
        // Portrait frames pad left and right.
        let p = letterbox(480, 640, 320);
        assert_eq!(
            (p.resized_w, p.resized_h, p.left, p.right, p.top),
            (240, 320, 40, 40, 0)
        );
    }

    fn frame(w: usize, h: usize, stride: usize) -> Vec<u8> {
        let mut px = vec![0u8; stride * h];
        for y in 0..h {
            for x in 0..w {
                px[y * stride + x * 3] = (x * 7 % 256) as u8;
                px[y * stride + x * 3 + 1] = (y * 5 % 256) as u8;
                px[y * stride + x * 3 + 2] = 200;
            }
        }
        px
    }

    #[test]
    fn a_rectangular_input_of_the_frames_shape_takes_it_unpadded() {
        let p = letterbox_into(640, 480, 640, 480);
        assert_eq!((p.resized_w, p.resized_h, p.top, p.left), (640, 480, 0, 0));
        let p = letterbox_into(640, 480, 512, 384);
        assert_eq!((p.resized_w, p.resized_h, p.top, p.bottom), (512, 384, 0, 0));
        let (w, h) = (16, 12);
        let px = frame(w, h, w * 3);
        let mut t = InputTensor::default();
        t.fill(
            &px,
            w as u32,
            h as u32,
            (w * 3) as u32,
            &letterbox_into(16, 12, 16, 12),
        )
        .unwrap();
        assert_eq!((t.width, t.height, t.cstep), (16, 12, 192));
        assert!((t.at(0, 15, 11) - (15.0 * 7.0) / 255.0).abs() < 1e-6);
    }

    #[test]
    fn unscaled_frames_are_copied_planar_and_padded_grey() {
        let (w, h, stride) = (64, 48, 64 * 3 + 8); // rows padded, as some cameras do
        let px = frame(w, h, stride);
        let at = letterbox(w as u32, h as u32, 64);
        let mut t = InputTensor::default();
        t.fill(&px, w as u32, h as u32, stride as u32, &at).unwrap();
        assert_eq!(t.cstep, 64 * 64);
        assert_eq!(t.at(0, 5, 0), PAD, "padding above");
        assert_eq!(t.at(2, 5, 63), PAD, "padding below");
        // Frame pixel (x, y) sits at (x, y + 8).
        let near = |a: f32, b: f32| (a - b).abs() < 1e-6;
        assert!(near(t.at(0, 10, 8 + 3), 70.0 / 255.0));
        assert!(near(t.at(1, 10, 8 + 3), 15.0 / 255.0));
        assert!(near(t.at(2, 63, 8 + 47), 200.0 / 255.0));
    }

    #[test]
    fn downscaled_frames_are_bilinear_with_half_pixel_centres() {
        let (w, h) = (8, 4);
        let px = frame(w, h, w * 3);
        let at = letterbox(w as u32, h as u32, 4); // halves: 4x2, 1 row of padding above
        assert_eq!((at.resized_w, at.resized_h, at.top), (4, 2, 1));
        let mut t = InputTensor::default();
        t.fill(&px, w as u32, h as u32, (w * 3) as u32, &at).unwrap();
        // Output x = 1 samples source x = 2.5: the mean of columns 2 and 3 (14 and 21).
        assert!((t.at(0, 1, 1) - 17.5 / 255.0).abs() < 1e-6);
        // Output y = 0 samples source y = 0.5: rows 0 and 1 (0 and 5).
        assert!((t.at(1, 1, 1) - 2.5 / 255.0).abs() < 1e-6);
        assert_eq!(t.at(0, 0, 0), PAD);
        assert_eq!(t.at(0, 0, 3), PAD);
        // A second, smaller frame into the same tensor leaves no trace of the first.
        let small = frame(4, 4, 12);
        t.fill(&small, 4, 4, 12, &letterbox(4, 4, 4)).unwrap();
        assert_eq!(t.at(1, 0, 0), 0.0);
    }
}
