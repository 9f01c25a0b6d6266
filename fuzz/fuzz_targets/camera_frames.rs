//! A V4L2 buffer as the camera converts it: YUYV (with a row stride) and MJPEG, at a size
//! the first bytes choose. An error or a full RGB frame, never a panic.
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
    if data[3] % 2 == 0 {
        let _ = sar_camera::v4l2::yuyv_to_rgb(body, w, h, stride, &mut out);
    } else {
        let _ = sar_camera::v4l2::mjpeg_to_rgb(body, w, h, &mut out);
    }
});
