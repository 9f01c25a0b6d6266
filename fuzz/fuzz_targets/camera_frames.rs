//! A camera buffer as the camera service converts it: V4L2's YUYV (with a row stride) and
//! MJPEG, and the libcamera app's I420, at a size the first bytes choose. An error or a
//! full RGB frame, never a panic.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    sar_fuzz::let_caught_panics_be();
    if data.len() < 4 {
        return;
    }
    let (w, h) = (1 + data[0] as usize % 64 * 2, 1 + data[1] as usize % 48);
    let w = w + w % 2;
    let stride = w * 2 + data[2] as usize % 8;
    let body = &data[4..];
    let mut out = vec![0u8; w * h * 3];
    // Odd kinds stay MJPEG, as the seeds and regressions were written.
    match data[3] % 4 {
        0 => drop(sar_camera::v4l2::yuyv_to_rgb(body, w, h, stride, &mut out)),
        2 => drop(sar_camera::yuv::i420_to_rgb(body, w, h, &mut out)),
        _ => drop(sar_camera::v4l2::mjpeg_to_rgb(body, w, h, &mut out)),
    }
});
