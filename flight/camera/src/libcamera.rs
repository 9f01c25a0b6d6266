//! Pi camera modules (CSI) through libcamera. On the Pi 5 a CSI sensor gives raw Bayer
//! through the RP1/PiSP pipeline, which plain V4L2 capture cannot stream; libcamera runs
//! that pipeline. Raspberry Pi OS ships its libcamera app `rpicam-vid`, which writes I420
//! frames to stdout (`--codec yuv420 -o -`): this source runs it (`camera.libcamera_command`)
//! and reads whole frames from the pipe, converting each to RGB8 straight into the loaned
//! sample.
//!
//! Invariant: a frame is exactly `i420_len(width, height)` bytes; an app that ends or
//! stalls is an error the camera service reports and answers by starting it again.

use crate::FrameSource;
use crate::yuv::{i420_len, i420_to_rgb};
use std::io::Read;
use std::process::{Child, ChildStdout, Command, Stdio};

/// The command for a size and rate: `{width}`, `{height}` and `{fps}` in `template` are
/// replaced by the configured values.
pub fn command_line(template: &[String], width: u32, height: u32, fps: f64) -> Vec<String> {
    template
        .iter()
        .map(|a| {
            a.replace("{width}", &width.to_string())
                .replace("{height}", &height.to_string())
                .replace("{fps}", &format!("{fps}"))
        })
        .collect()
}

/// A libcamera app streaming I420 on its stdout.
pub struct LibcameraCamera {
    child: Child,
    stdout: ChildStdout,
    program: String,
    width: u32,
    height: u32,
    frame: Vec<u8>,
}

impl LibcameraCamera {
    /// Starts `command` (already expanded by [`command_line`]).
    pub fn spawn(command: &[String], width: u32, height: u32) -> Result<Self, String> {
        let (program, args) = command.split_first().ok_or("camera.libcamera_command is empty")?;
        // Said before spawning: where exec fails in the child (qemu-user, some libcs), the
        // spawn itself succeeds and the only sign would be an empty stream.
        if !on_path(program) {
            return Err(format!(
                "`{program}` (camera.libcamera_command) is not installed or not on PATH \
                 (Raspberry Pi OS: apt install rpicam-apps)"
            ));
        }
        let mut child = Command::new(program)
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            // The app's own log (sensor mode, tuning file) goes to the service's stderr.
            .stderr(Stdio::inherit())
            .spawn()
            .map_err(|e| format!("starting `{program}` (camera.libcamera_command): {e}"))?;
        let stdout = child.stdout.take().expect("stdout is piped");
        Ok(Self {
            child,
            stdout,
            program: program.clone(),
            width,
            height,
            frame: vec![0; i420_len(width as usize, height as usize)],
        })
    }
}

/// Whether `program` names an executable file: a path as it is, a bare name on `PATH`.
fn on_path(program: &str) -> bool {
    use std::os::unix::fs::PermissionsExt;
    let executable = |p: &std::path::Path| {
        p.metadata()
            .is_ok_and(|m| m.is_file() && m.permissions().mode() & 0o111 != 0)
    };
    if program.contains('/') {
        return executable(std::path::Path::new(program));
    }
    std::env::var_os("PATH")
        .is_some_and(|path| std::env::split_paths(&path).any(|dir| executable(&dir.join(program))))
}

impl Drop for LibcameraCamera {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl FrameSource for LibcameraCamera {
    fn width(&self) -> u32 {
        self.width
    }
    fn height(&self) -> u32 {
        self.height
    }
    fn render(&mut self, _sequence: u64, _capture_time_ns: u64, out: &mut [u8]) -> anyhow::Result<()> {
        self.stdout.read_exact(&mut self.frame).map_err(|e| {
            let status = self.child.try_wait().ok().flatten();
            match status {
                Some(s) => anyhow::anyhow!("`{}` ended ({s}) mid-stream: {e}", self.program),
                None => anyhow::anyhow!("reading a frame from `{}`: {e}", self.program),
            }
        })?;
        i420_to_rgb(&self.frame, self.width as usize, self.height as usize, out).map_err(anyhow::Error::msg)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::yuv::tests::rgb_to_i420;

    #[test]
    fn the_command_gets_the_configured_size_and_rate() {
        let template: Vec<String> = [
            "rpicam-vid",
            "--width",
            "{width}",
            "--height",
            "{height}",
            "--framerate",
            "{fps}",
        ]
        .map(String::from)
        .into();
        assert_eq!(
            command_line(&template, 640, 480, 15.0),
            [
                "rpicam-vid",
                "--width",
                "640",
                "--height",
                "480",
                "--framerate",
                "15"
            ]
        );
    }

    #[test]
    fn frames_are_read_whole_from_the_app_and_its_end_is_an_error() {
        let (w, h) = (32, 24);
        let rgb = crate::v4l2::tests::test_image(w, h);
        let dir = std::env::temp_dir().join(format!("sar-libcamera-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let stream = dir.join("frames.i420");
        // Two frames and half of a third, as an app killed mid-frame leaves them.
        let frame = rgb_to_i420(&rgb, w, h);
        let mut bytes = [frame.clone(), frame.clone()].concat();
        bytes.extend_from_slice(&frame[..frame.len() / 2]);
        std::fs::write(&stream, bytes).unwrap();
        let mut cam =
            LibcameraCamera::spawn(&["cat".into(), stream.display().to_string()], w as u32, h as u32)
                .unwrap();
        let mut out = vec![0u8; w * h * 3];
        let mut expected = vec![0u8; w * h * 3];
        i420_to_rgb(&frame, w, h, &mut expected).unwrap();
        for n in 0..2 {
            cam.render(n, 0, &mut out).unwrap();
            assert!(out == expected, "frame {n} is not the app's frame converted");
        }
        let e = cam.render(2, 0, &mut out).unwrap_err().to_string();
        assert!(e.contains("`cat`"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_missing_app_is_named() {
        let e = LibcameraCamera::spawn(&["rpicam-vid-not-installed".into()], 640, 480)
            .err()
            .unwrap();
        assert!(
            e.contains("rpicam-vid-not-installed")
                && e.contains("camera.libcamera_command")
                && e.contains("not on PATH"),
            "{e}"
        );
        let e = LibcameraCamera::spawn(&["/nowhere/rpicam-vid".into()], 640, 480)
            .err()
            .unwrap();
        assert!(e.contains("/nowhere/rpicam-vid"), "{e}");
        assert!(
            LibcameraCamera::spawn(&[], 640, 480)
                .err()
                .unwrap()
                .contains("empty")
        );
    }
}
