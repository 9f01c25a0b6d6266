//! Image files to RGB8 for `sar detect` and the evaluation: PNG (any colour type, 8 or
//! 16 bit) and JPEG (baseline and progressive), chosen by content, not by name.

use std::path::Path;

/// Decoded RGB8 pixels, `width * 3` bytes per row.
pub struct RgbImage {
    pub width: u32,
    pub height: u32,
    pub pixels: Vec<u8>,
}

pub fn load_rgb(path: &Path) -> anyhow::Result<RgbImage> {
    let bytes = std::fs::read(path).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    decode_rgb(&bytes).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
}

/// A PNG or JPEG file's bytes (told apart by content) as RGB8.
pub fn decode_rgb(bytes: &[u8]) -> anyhow::Result<RgbImage> {
    if bytes.starts_with(b"\x89PNG") {
        decode_png(bytes)
    } else if bytes.starts_with(&[0xFF, 0xD8]) {
        decode_jpeg(bytes)
    } else {
        Err(anyhow::anyhow!("not a PNG or JPEG file"))
    }
}

/// The largest image taken, px: any camera's frame, and far below what a header that lies
/// about its size would make us allocate.
pub const MAX_PIXELS: u64 = 40_000_000;

fn check_size(kind: &str, w: u64, h: u64) -> anyhow::Result<()> {
    anyhow::ensure!(
        w > 0 && h > 0 && w * h <= MAX_PIXELS,
        "{kind} says it is {w} x {h} px: not an image this tool takes (at most {} megapixels)",
        MAX_PIXELS / 1_000_000
    );
    Ok(())
}

fn decode_png(bytes: &[u8]) -> anyhow::Result<RgbImage> {
    let mut decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    decoder.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let mut reader = decoder.read_info()?;
    let header = reader.info();
    check_size("PNG", header.width as u64, header.height as u64)?;
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf)?;
    let (w, h) = (info.width, info.height);
    let n = (w * h) as usize;
    let pixels = match info.color_type {
        png::ColorType::Rgb => buf[..n * 3].to_vec(),
        png::ColorType::Rgba => buf[..n * 4]
            .chunks_exact(4)
            .flat_map(|p| [p[0], p[1], p[2]])
            .collect(),
        png::ColorType::Grayscale => buf[..n].iter().flat_map(|&g| [g, g, g]).collect(),
        png::ColorType::GrayscaleAlpha => buf[..n * 2]
            .chunks_exact(2)
            .flat_map(|p| [p[0], p[0], p[0]])
            .collect(),
        png::ColorType::Indexed => anyhow::bail!("indexed PNG left unexpanded"),
    };
    Ok(RgbImage {
        width: w,
        height: h,
        pixels,
    })
}

fn decode_jpeg(bytes: &[u8]) -> anyhow::Result<RgbImage> {
    use zune_jpeg::zune_core::colorspace::ColorSpace;
    use zune_jpeg::zune_core::options::DecoderOptions;
    let options = DecoderOptions::default().jpeg_set_out_colorspace(ColorSpace::RGB);
    let mut dec = zune_jpeg::JpegDecoder::new_with_options(bytes, options);
    dec.decode_headers().map_err(|e| anyhow::anyhow!("JPEG: {e:?}"))?;
    let (w, h) = dec
        .dimensions()
        .ok_or_else(|| anyhow::anyhow!("JPEG: no image header"))?;
    check_size("JPEG", w as u64, h as u64)?;
    // zune-jpeg 0.4 asserts on some malformed files instead of returning an error.
    let pixels = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| dec.decode()))
        .map_err(|_| anyhow::anyhow!("JPEG: malformed (the decoder gave up on it)"))?
        .map_err(|e| anyhow::anyhow!("JPEG: {e:?}"))?;
    let info = dec
        .info()
        .ok_or_else(|| anyhow::anyhow!("JPEG: no image header"))?;
    Ok(RgbImage {
        width: info.width as u32,
        height: info.height as u32,
        pixels,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Inputs the fuzzer (`tools/fuzz.sh`) found to crash or exhaust memory, kept as they
    /// were found: each is refused, none allocates what its header claims.
    #[test]
    fn images_the_fuzzer_broke_us_with_are_refused() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz/regressions/image_files");
        let mut n = 0;
        for f in std::fs::read_dir(&dir).unwrap() {
            let path = f.unwrap().path();
            // Refused: by the size check, or by the CRCs a fuzzing build does not check.
            assert!(
                decode_rgb(&std::fs::read(&path).unwrap()).is_err(),
                "{}",
                path.display()
            );
            n += 1;
        }
        assert!(n >= 2);
    }

    #[test]
    fn a_png_whose_header_claims_a_huge_image_is_refused_before_any_allocation() {
        // A real 2 x 1 PNG whose header (CRC and all) is rewritten to claim 100000 x 100000.
        let mut bytes = Vec::new();
        {
            let mut enc = png::Encoder::new(&mut bytes, 2, 1);
            enc.set_color(png::ColorType::Rgb);
            enc.write_header().unwrap().write_image_data(&[0; 6]).unwrap();
        }
        // Signature (8), IHDR length (4), "IHDR" (4), width, height, ..., CRC over type + data.
        bytes[16..20].copy_from_slice(&100_000u32.to_be_bytes());
        bytes[20..24].copy_from_slice(&100_000u32.to_be_bytes());
        let crc = crc32fast::hash(&bytes[12..29]);
        bytes[29..33].copy_from_slice(&crc.to_be_bytes());
        let e = decode_rgb(&bytes).err().expect("refused").to_string();
        assert!(e.contains("100000 x 100000") && e.contains("megapixels"), "{e}");
    }

    #[test]
    fn png_of_every_colour_type_becomes_rgb() {
        let dir = std::env::temp_dir().join(format!("sar-image-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for (color, data) in [
            (png::ColorType::Rgb, vec![10u8, 20, 30, 40, 50, 60]),
            (png::ColorType::Rgba, vec![10, 20, 30, 255, 40, 50, 60, 0]),
            (png::ColorType::Grayscale, vec![7, 9]),
        ] {
            let path = dir.join("x.png");
            let file = std::fs::File::create(&path).unwrap();
            let mut enc = png::Encoder::new(file, 2, 1);
            enc.set_color(color);
            enc.set_depth(png::BitDepth::Eight);
            enc.write_header().unwrap().write_image_data(&data).unwrap();
            let img = load_rgb(&path).unwrap();
            assert_eq!((img.width, img.height), (2, 1));
            let want: Vec<u8> = match color {
                png::ColorType::Grayscale => vec![7, 7, 7, 9, 9, 9],
                _ => vec![10, 20, 30, 40, 50, 60],
            };
            assert_eq!(img.pixels, want, "{color:?}");
        }
        std::fs::write(dir.join("x.txt"), "hello").unwrap();
        let e = load_rgb(&dir.join("x.txt")).err().unwrap().to_string();
        assert!(e.contains("x.txt") && e.contains("not a PNG or JPEG"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
