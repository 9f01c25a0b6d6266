//! The layouts of the fuzz targets' inputs: how any bytes become one case. The targets
//! decode their input with these, and the regression tests replay the kept finds
//! (`fuzz/regressions/TARGET/`) with the same functions, so a find means the same case in
//! both places. Every function takes any bytes: a short input is `None`, never a panic.

/// A model as one input: `[param length: 2 bytes LE][param][metadata length: 1 byte][metadata][bin]`,
/// split into (param, metadata, bin). Lengths past the end are cut to what is there.
pub fn model_parts(data: &[u8]) -> Option<(&[u8], &[u8], &[u8])> {
    if data.len() < 3 {
        return None;
    }
    let n = (u16::from_le_bytes([data[0], data[1]]) as usize).min(data.len() - 2);
    let (param, rest) = data[2..].split_at(n);
    let (meta, bin) = match rest.split_first() {
        Some((&m, rest)) => rest.split_at((m as usize).min(rest.len())),
        None => (&[][..], &[][..]),
    };
    Some((param, meta, bin))
}

/// What a camera buffer holds, as the camera service is told by V4L2 or libcamera.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CameraEncoding {
    Yuyv,
    Mjpeg,
    I420,
}

/// One camera buffer to convert to RGB.
#[derive(Debug, Clone, Copy)]
pub struct CameraCase<'a> {
    /// Even, 2..=128.
    pub width: usize,
    /// 1..=48.
    pub height: usize,
    /// YUYV's row stride in bytes: the row plus 0..=7 bytes of padding.
    pub stride: usize,
    pub encoding: CameraEncoding,
    pub buffer: &'a [u8],
}

/// `[width code][height code][stride padding][encoding] + buffer`. Odd encoding codes are
/// MJPEG, as the seeds and regressions were written.
pub fn camera_case(data: &[u8]) -> Option<CameraCase<'_>> {
    if data.len() < 4 {
        return None;
    }
    let w = 1 + data[0] as usize % 64 * 2;
    let width = w + w % 2;
    Some(CameraCase {
        width,
        height: 1 + data[1] as usize % 48,
        stride: width * 2 + data[2] as usize % 8,
        encoding: match data[3] % 4 {
            0 => CameraEncoding::Yuyv,
            2 => CameraEncoding::I420,
            _ => CameraEncoding::Mjpeg,
        },
        buffer: &data[4..],
    })
}

/// Splits `data` into chunks at the cut points its first bytes give (how a serial link's
/// reads cut a stream anywhere): `[n][n % 8 cut points, each a 256th of the body]` + body.
pub fn chunks(data: &[u8]) -> Vec<&[u8]> {
    let Some((&n, rest)) = data.split_first() else {
        return vec![];
    };
    let cuts = (n % 8) as usize;
    let (seeds, body) = rest.split_at(cuts.min(rest.len()));
    let mut points: Vec<usize> = seeds.iter().map(|&s| s as usize * body.len() / 256).collect();
    points.push(body.len());
    points.sort();
    let mut out = Vec::new();
    let mut at = 0;
    for p in points {
        out.push(&body[at..p]);
        at = p;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_model_input_splits_at_its_lengths_and_lengths_past_the_end_are_cut() {
        let data = [3, 0, b'a', b'b', b'c', 2, b'm', b'n', 9, 9];
        assert_eq!(model_parts(&data), Some((&b"abc"[..], &b"mn"[..], &[9u8, 9][..])));
        let short = [200, 0, b'a', b'b'];
        assert_eq!(model_parts(&short), Some((&b"ab"[..], &[][..], &[][..])));
        assert_eq!(model_parts(&[1, 0]), None);
    }

    #[test]
    fn a_camera_input_gives_an_even_width_and_its_encoding() {
        let c = camera_case(&[0, 0, 7, 2, 1, 2, 3]).unwrap();
        assert_eq!(
            (c.width, c.height, c.stride, c.encoding),
            (2, 1, 11, CameraEncoding::I420)
        );
        assert_eq!(c.buffer, &[1, 2, 3]);
        let c = camera_case(&[63, 47, 0, 1]).unwrap();
        assert_eq!((c.width, c.height, c.encoding), (128, 48, CameraEncoding::Mjpeg));
        assert!(camera_case(&[1, 2, 3]).is_none());
    }

    #[test]
    fn chunks_cover_the_body_in_order_whatever_the_cuts() {
        let data = [3u8, 200, 10, 100, b'a', b'b', b'c', b'd', b'e'];
        let parts = chunks(&data);
        assert_eq!(parts.len(), 4);
        assert_eq!(parts.concat(), b"abcde");
        assert!(chunks(&[]).is_empty());
    }
}
