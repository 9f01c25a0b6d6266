//! Real cameras through V4L2 (the `v4l` crate): USB UVC cameras, and the Pi's CSI cameras
//! through libcamera's V4L2 compatibility layer. Frames arrive as YUYV or MJPEG and are
//! converted to RGB8 straight into the loaned shared-memory sample.
//!
//! Invariant: a conversion writes exactly `width * height * 3` bytes or fails with a reason;
//! a missing or unplugged device is an error the camera service reports and retries.

use crate::FrameSource;
use crate::yuv::bt601;
use std::time::Duration;
use v4l::buffer::Type;
use v4l::io::traits::CaptureStream;
use v4l::video::Capture;
use v4l::{Device, FourCC};
use zune_jpeg::zune_core::colorspace::ColorSpace;
use zune_jpeg::zune_core::options::DecoderOptions;

/// YUYV (YUY2, 4:2:2, BT.601 video range, two pixels in four bytes) to RGB8.
pub fn yuyv_to_rgb(
    src: &[u8],
    width: usize,
    height: usize,
    stride: usize,
    out: &mut [u8],
) -> Result<(), String> {
    if !width.is_multiple_of(2) {
        return Err(format!("YUYV needs an even width, got {width}"));
    }
    if src.len() < stride * (height - 1) + width * 2 || stride < width * 2 {
        return Err(format!(
            "YUYV buffer of {} bytes is short for {width}x{height} (stride {stride})",
            src.len()
        ));
    }
    if out.len() != width * height * 3 {
        return Err(format!(
            "RGB buffer of {} bytes, need {}",
            out.len(),
            width * height * 3
        ));
    }
    for y in 0..height {
        let row = &src[y * stride..y * stride + width * 2];
        let dst = &mut out[y * width * 3..(y + 1) * width * 3];
        for (quad, px) in row.chunks_exact(4).zip(dst.chunks_exact_mut(6)) {
            px[..3].copy_from_slice(&bt601(quad[0], quad[1], quad[3]));
            px[3..].copy_from_slice(&bt601(quad[2], quad[1], quad[3]));
        }
    }
    Ok(())
}

/// One MJPEG frame (a JPEG) to RGB8 of the expected size.
pub fn mjpeg_to_rgb(jpeg: &[u8], width: usize, height: usize, out: &mut [u8]) -> Result<(), String> {
    let options = DecoderOptions::default().jpeg_set_out_colorspace(ColorSpace::RGB);
    let mut dec = zune_jpeg::JpegDecoder::new_with_options(jpeg, options);
    dec.decode_headers().map_err(|e| format!("MJPEG frame: {e:?}"))?;
    let info = dec.info().ok_or("MJPEG frame: no image header")?;
    if (info.width as usize, info.height as usize) != (width, height) {
        return Err(format!(
            "MJPEG frame is {}x{}, the stream was set to {width}x{height}",
            info.width, info.height
        ));
    }
    if out.len() != width * height * 3 {
        return Err(format!(
            "RGB buffer of {} bytes, need {}",
            out.len(),
            width * height * 3
        ));
    }
    // zune-jpeg 0.4 asserts on some malformed frames instead of returning an error; a
    // damaged frame from a flaky USB link must cost that frame, not the camera process.
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| dec.decode_into(out)))
        .map_err(|_| "MJPEG frame: malformed (the JPEG decoder gave up on it)".to_string())?
        .map_err(|e| format!("MJPEG frame: {e:?}"))
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Wire {
    Yuyv,
    Mjpeg,
}

/// When a buffer's frame was captured, on the companion's `CLOCK_MONOTONIC` (the mission
/// clock on the vehicle), from the driver's timestamp: `None` when the driver does not
/// stamp with the monotonic clock (then the dequeue time is the best there is). A stamp
/// taken at the end of the frame (`V4L2_BUF_FLAG_TSTAMP_SRC_EOF`, what UVC drivers give)
/// is moved back by one frame interval to the start of the exposure, so a pose looked up
/// at it is where the camera was when the frame began.
pub fn driver_time_ns(
    seconds: i64,
    micros: i64,
    flags: v4l::buffer::Flags,
    frame_interval_ns: u64,
) -> Option<u64> {
    use v4l::buffer::Flags;
    if flags & Flags::TIMESTAMP_MASK != Flags::TIMESTAMP_MONOTONIC {
        return None;
    }
    let t = (seconds as i128 * 1_000_000_000 + micros as i128 * 1_000).max(0) as u64;
    if t == 0 {
        return None;
    }
    Some(if flags & Flags::TSTAMP_SRC_MASK == Flags::TSTAMP_SRC_SOE {
        t
    } else {
        t.saturating_sub(frame_interval_ns)
    })
}

/// A V4L2 capture device streaming through memory-mapped buffers.
pub struct V4lCamera {
    stream: v4l::io::mmap::Stream<'static>,
    _device: Device,
    width: u32,
    height: u32,
    stride: usize,
    wire: Wire,
    frame_interval_ns: u64,
    last_capture_ns: Option<u64>,
}

impl V4lCamera {
    /// Opens `path` at `width` x `height`, preferring MJPEG (less USB bandwidth) and falling
    /// back to YUYV, at `fps` if the driver allows.
    pub fn open(path: &str, width: u32, height: u32, fps: f64) -> Result<Self, String> {
        let device = Device::with_path(path).map_err(|e| format!("{path}: {e}"))?;
        let mut chosen = None;
        for (fourcc, wire) in [(b"MJPG", Wire::Mjpeg), (b"YUYV", Wire::Yuyv)] {
            let mut f = device
                .format()
                .map_err(|e| format!("{path}: reading the format: {e}"))?;
            f.width = width;
            f.height = height;
            f.fourcc = FourCC::new(fourcc);
            if let Ok(got) = device.set_format(&f)
                && got.fourcc == FourCC::new(fourcc)
                && (got.width, got.height) == (width, height)
            {
                chosen = Some((wire, got.stride as usize));
                break;
            }
        }
        let (wire, stride) =
            chosen.ok_or_else(|| format!("{path}: offers neither MJPEG nor YUYV at {width}x{height}"))?;
        if let Ok(mut p) = device.params() {
            p.interval = v4l::Fraction::new(1, fps.round().max(1.0) as u32);
            let _ = device.set_params(&p);
        }
        let mut stream = v4l::io::mmap::Stream::with_buffers(&device, Type::VideoCapture, 4)
            .map_err(|e| format!("{path}: starting the stream: {e}"))?;
        stream.set_timeout(Duration::from_secs(2));
        Ok(Self {
            stream,
            _device: device,
            width,
            height,
            stride: stride.max(width as usize * 2),
            wire,
            frame_interval_ns: (1e9 / fps.max(1.0)) as u64,
            last_capture_ns: None,
        })
    }
}

impl FrameSource for V4lCamera {
    fn width(&self) -> u32 {
        self.width
    }
    fn height(&self) -> u32 {
        self.height
    }
    fn render(&mut self, _sequence: u64, _capture_time_ns: u64, out: &mut [u8]) -> anyhow::Result<()> {
        let (buf, meta) = self
            .stream
            .next()
            .map_err(|e| anyhow::anyhow!("camera read failed (unplugged?): {e}"))?;
        self.last_capture_ns = driver_time_ns(
            meta.timestamp.sec,
            meta.timestamp.usec,
            meta.flags,
            self.frame_interval_ns,
        );
        let data = &buf[..(meta.bytesused as usize).min(buf.len())];
        let (w, h) = (self.width as usize, self.height as usize);
        match self.wire {
            Wire::Yuyv => yuyv_to_rgb(data, w, h, self.stride, out),
            Wire::Mjpeg => mjpeg_to_rgb(data, w, h, out),
        }
        .map_err(anyhow::Error::msg)
    }

    fn captured_at_ns(&self) -> Option<u64> {
        self.last_capture_ns
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    #[test]
    fn driver_timestamps_become_monotonic_capture_times() {
        use v4l::buffer::Flags;
        let mono = Flags::TIMESTAMP_MONOTONIC;
        // Start of exposure: as it is.
        assert_eq!(
            driver_time_ns(12, 345_678, mono | Flags::TSTAMP_SRC_SOE, 33_000_000),
            Some(12_345_678_000)
        );
        // End of frame (UVC): one frame interval earlier.
        assert_eq!(
            driver_time_ns(12, 345_678, mono | Flags::TSTAMP_SRC_EOF, 33_000_000),
            Some(12_312_678_000)
        );
        // Not the monotonic clock (unknown, or copied from an output): not trusted.
        assert_eq!(driver_time_ns(12, 0, Flags::TIMESTAMP_UNKNOWN, 33_000_000), None);
        assert_eq!(driver_time_ns(12, 0, Flags::TIMESTAMP_COPY, 33_000_000), None);
        assert_eq!(driver_time_ns(0, 0, mono, 33_000_000), None, "an unset stamp");
    }

    /// RGB to YUYV with the BT.601 video-range forward transform, as a camera does.
    fn rgb_to_yuyv(rgb: &[u8], width: usize, height: usize) -> Vec<u8> {
        use crate::yuv::tests::to_yuv;
        let mut out = Vec::with_capacity(width * height * 2);
        for y in 0..height {
            for x in (0..width).step_by(2) {
                let px = |k: usize| {
                    let i = (y * width + x + k) * 3;
                    (rgb[i] as f64, rgb[i + 1] as f64, rgb[i + 2] as f64)
                };
                let ((r0, g0, b0), (r1, g1, b1)) = (px(0), px(1));
                let (_, u, v) = to_yuv((r0 + r1) / 2.0, (g0 + g1) / 2.0, (b0 + b1) / 2.0);
                out.extend_from_slice(&[to_yuv(r0, g0, b0).0, u, to_yuv(r1, g1, b1).0, v]);
            }
        }
        out
    }

    /// The largest difference of one colour channel between two images.
    pub(crate) fn worst_channel_error(a: &[u8], b: &[u8]) -> i32 {
        a.iter()
            .zip(b)
            .map(|(p, q)| (*p as i32 - *q as i32).abs())
            .max()
            .unwrap_or(0)
    }

    pub(crate) fn test_image(width: usize, height: usize) -> Vec<u8> {
        // Smooth colour ramps (chroma is shared by pixel pairs, so no single-pixel detail).
        (0..width * height)
            .flat_map(|i| {
                let (x, y) = (i % width, i / width);
                [
                    (x * 255 / width) as u8,
                    (y * 255 / height) as u8,
                    ((x + y) * 127 / (width + height)) as u8 + 64,
                ]
            })
            .collect()
    }

    #[test]
    fn yuyv_converts_back_to_the_colours_it_was_made_from() {
        let (w, h) = (64, 48);
        let rgb = test_image(w, h);
        let yuyv = rgb_to_yuyv(&rgb, w, h);
        let mut out = vec![0u8; w * h * 3];
        yuyv_to_rgb(&yuyv, w, h, w * 2, &mut out).unwrap();
        let worst = worst_channel_error(&rgb, &out);
        assert!(worst <= 6, "worst channel error {worst}");
        // Pure colours land where they should: white, black, red.
        let mut px = [0u8; 6];
        yuyv_to_rgb(&[235, 128, 235, 128], 2, 1, 4, &mut px).unwrap();
        assert_eq!(px, [255; 6]);
        yuyv_to_rgb(&[16, 128, 16, 128], 2, 1, 4, &mut px).unwrap();
        assert_eq!(px, [0; 6]);
        yuyv_to_rgb(&[81, 90, 81, 240], 2, 1, 4, &mut px).unwrap();
        assert!(px[0] > 250 && px[1] < 5 && px[2] < 5, "{px:?}");
    }

    #[test]
    fn yuyv_with_row_padding_and_bad_sizes() {
        let (w, h) = (4, 2);
        let mut padded = Vec::new();
        for _ in 0..h {
            padded.extend_from_slice(&[235, 128, 235, 128, 16, 128, 16, 128]);
            padded.extend_from_slice(&[0xAA; 8]); // stride padding the driver added
        }
        let mut out = vec![0u8; w * h * 3];
        yuyv_to_rgb(&padded, w, h, 16, &mut out).unwrap();
        assert_eq!(&out[..6], &[255; 6]);
        assert_eq!(&out[6..12], &[0; 6]);
        assert!(
            yuyv_to_rgb(&padded[..10], w, h, 16, &mut out)
                .unwrap_err()
                .contains("short")
        );
        assert!(
            yuyv_to_rgb(&padded, 3, h, 16, &mut out)
                .unwrap_err()
                .contains("even width")
        );
    }

    #[test]
    fn mjpeg_frames_the_fuzzer_broke_us_with_are_refused() {
        // fuzz/regressions/camera_frames, read as the target reads them.
        let dir =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/regressions/camera_frames");
        for f in std::fs::read_dir(&dir).unwrap() {
            let data = std::fs::read(f.unwrap().path()).unwrap();
            let c = sar_fuzz_inputs::camera_case(&data).unwrap();
            assert_eq!(c.encoding, sar_fuzz_inputs::CameraEncoding::Mjpeg);
            let mut out = vec![0u8; c.width * c.height * 3];
            assert!(mjpeg_to_rgb(c.buffer, c.width, c.height, &mut out).is_err());
        }
    }

    #[test]
    fn mjpeg_frames_decode_to_rgb_and_a_wrong_size_is_refused() {
        let (w, h) = (64, 48);
        let rgb = test_image(w, h);
        let mut jpeg = Vec::new();
        jpeg_encoder::Encoder::new(&mut jpeg, 95)
            .encode(&rgb, w as u16, h as u16, jpeg_encoder::ColorType::Rgb)
            .unwrap();
        let mut out = vec![0u8; w * h * 3];
        mjpeg_to_rgb(&jpeg, w, h, &mut out).unwrap();
        let mean_err: f64 = rgb
            .iter()
            .zip(&out)
            .map(|(a, b)| (*a as f64 - *b as f64).abs())
            .sum::<f64>()
            / rgb.len() as f64;
        assert!(mean_err < 3.0, "mean error {mean_err}");
        let e = mjpeg_to_rgb(&jpeg, 32, 24, &mut out).unwrap_err();
        assert!(e.contains("64x48"), "{e}");
        assert!(
            mjpeg_to_rgb(&jpeg[..20], w, h, &mut out).is_err(),
            "a truncated frame is an error"
        );
    }

    #[test]
    fn a_missing_device_is_a_clear_error() {
        let e = V4lCamera::open("/dev/video-does-not-exist", 640, 480, 10.0)
            .err()
            .unwrap();
        assert!(e.contains("/dev/video-does-not-exist"), "{e}");
    }
}
