//! A camera buffer as the camera service converts it: V4L2's YUYV (with a row stride) and
//! MJPEG, and the libcamera app's I420, at a size the first bytes choose
//! (`sar_fuzz_inputs::camera_case`). An error or a full RGB frame, never a panic.
#![no_main]
use libfuzzer_sys::fuzz_target;
use sar_fuzz_inputs::{CameraEncoding, camera_case};

fuzz_target!(|data: &[u8]| {
    sar_fuzz::let_caught_panics_be();
    let Some(c) = camera_case(data) else {
        return;
    };
    let mut out = vec![0u8; c.width * c.height * 3];
    match c.encoding {
        CameraEncoding::Yuyv => drop(sar_camera::v4l2::yuyv_to_rgb(
            c.buffer, c.width, c.height, c.stride, &mut out,
        )),
        CameraEncoding::I420 => drop(sar_camera::yuv::i420_to_rgb(
            c.buffer, c.width, c.height, &mut out,
        )),
        CameraEncoding::Mjpeg => drop(sar_camera::v4l2::mjpeg_to_rgb(
            c.buffer, c.width, c.height, &mut out,
        )),
    }
});
