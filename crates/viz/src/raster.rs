//! SVG to pixels: PNG files and animated GIFs, drawn by resvg with DejaVu Sans built in (so a
//! picture is the same on every machine, whatever fonts it has).

use resvg::tiny_skia::{Pixmap, Transform};
use resvg::usvg;
use std::sync::{Arc, OnceLock};

/// A rendering problem.
#[derive(Debug, thiserror::Error)]
pub enum RasterError {
    #[error("the SVG does not parse: {0}")]
    Svg(String),
    #[error("a {0} x {1} picture is too large or empty")]
    Size(u32, u32),
    #[error("PNG encoding: {0}")]
    Png(String),
    #[error("GIF encoding: {0}")]
    Gif(String),
}

fn options() -> &'static usvg::Options<'static> {
    static OPTIONS: OnceLock<usvg::Options<'static>> = OnceLock::new();
    OPTIONS.get_or_init(|| {
        let mut db = usvg::fontdb::Database::new();
        db.load_font_data(dejavu::sans::regular().to_vec());
        db.load_font_data(dejavu::sans::bold().to_vec());
        db.load_font_data(dejavu::sans_mono::regular().to_vec());
        db.set_sans_serif_family("DejaVu Sans");
        db.set_monospace_family("DejaVu Sans Mono");
        usvg::Options { font_family: "DejaVu Sans".into(), fontdb: Arc::new(db), ..usvg::Options::default() }
    })
}

/// Largest side of a raster picture, pixels.
pub const MAX_SIDE: u32 = 8192;

/// Draws an SVG document at `scale` (1.0: its own size in pixels).
pub fn svg_to_pixmap(svg: &str, scale: f32) -> Result<Pixmap, RasterError> {
    let tree = usvg::Tree::from_str(svg, options()).map_err(|e| RasterError::Svg(e.to_string()))?;
    let size = tree.size();
    let (w, h) = ((size.width() * scale).ceil() as u32, (size.height() * scale).ceil() as u32);
    if w == 0 || h == 0 || w > MAX_SIDE || h > MAX_SIDE {
        return Err(RasterError::Size(w, h));
    }
    let mut pixmap = Pixmap::new(w, h).ok_or(RasterError::Size(w, h))?;
    resvg::render(&tree, Transform::from_scale(scale, scale), &mut pixmap.as_mut());
    Ok(pixmap)
}

/// Draws an SVG document over `pixmap`, at its own size: the document must be the pixmap's
/// size.
pub fn svg_onto(svg: &str, pixmap: &mut Pixmap) -> Result<(), RasterError> {
    let tree = usvg::Tree::from_str(svg, options()).map_err(|e| RasterError::Svg(e.to_string()))?;
    let size = tree.size();
    let (w, h) = (size.width().ceil() as u32, size.height().ceil() as u32);
    if (w, h) != (pixmap.width(), pixmap.height()) {
        return Err(RasterError::Size(w, h));
    }
    resvg::render(&tree, Transform::identity(), &mut pixmap.as_mut());
    Ok(())
}

/// An SVG document as PNG bytes.
pub fn svg_to_png(svg: &str, scale: f32) -> Result<Vec<u8>, RasterError> {
    svg_to_pixmap(svg, scale)?.encode_png().map_err(|e| RasterError::Png(e.to_string()))
}

/// The GIF's one palette: a 6x6x6 colour cube and 40 greys, looked up through a 15-bit table
/// (every picture here is flat colours on white, which this keeps exact enough, and the same
/// palette for every frame makes frames cheap and files small).
struct Palette {
    rgb: Vec<u8>,
    lut: Vec<u8>,
}

impl Palette {
    fn new() -> Palette {
        let mut rgb = Vec::with_capacity(256 * 3);
        for r in 0..6u32 {
            for g in 0..6u32 {
                for b in 0..6u32 {
                    rgb.extend([r * 51, g * 51, b * 51].map(|c| c as u8));
                }
            }
        }
        for k in 0..40u32 {
            let v = (k * 255 / 39) as u8;
            rgb.extend([v, v, v]);
        }
        let n = rgb.len() / 3;
        let mut lut = vec![0u8; 1 << 15];
        for (key, slot) in lut.iter_mut().enumerate() {
            let c = [(key >> 10) & 31, (key >> 5) & 31, key & 31].map(|v| ((v << 3) | (v >> 2)) as i32);
            let mut best = (i32::MAX, 0usize);
            for i in 0..n {
                let p = &rgb[i * 3..i * 3 + 3];
                let d: i32 = (0..3).map(|k| (p[k] as i32 - c[k]).pow(2)).sum();
                if d < best.0 {
                    best = (d, i);
                }
            }
            *slot = best.1 as u8;
        }
        Palette { rgb, lut }
    }

    fn index(&self, pixmap: &Pixmap) -> Vec<u8> {
        // Pixmaps hold premultiplied RGBA; pictures here are drawn on an opaque background.
        pixmap
            .data()
            .chunks_exact(4)
            .map(|p| {
                let key = ((p[0] as usize >> 3) << 10) | ((p[1] as usize >> 3) << 5) | (p[2] as usize >> 3);
                self.lut[key]
            })
            .collect()
    }
}

/// An animated GIF written a frame at a time (an episode's frames are not all held in memory),
/// looping endlessly, every frame the same size and shown `delay_cs` hundredths of a second.
pub struct GifWriter {
    enc: gif::Encoder<Vec<u8>>,
    palette: Palette,
    size: (u32, u32),
    delay_cs: u16,
    frames: usize,
    /// The last frame's palette indices: each new frame is written as the rectangle that changed.
    prev: Vec<u8>,
}

impl GifWriter {
    pub fn new(width: u32, height: u32, delay_cs: u16) -> Result<GifWriter, RasterError> {
        if width == 0 || height == 0 || width > MAX_SIDE || height > MAX_SIDE {
            return Err(RasterError::Size(width, height));
        }
        let palette = Palette::new();
        let mut enc = gif::Encoder::new(Vec::new(), width as u16, height as u16, &palette.rgb)
            .map_err(|e| RasterError::Gif(e.to_string()))?;
        enc.set_repeat(gif::Repeat::Infinite).map_err(|e| RasterError::Gif(e.to_string()))?;
        Ok(GifWriter { enc, palette, size: (width, height), delay_cs, frames: 0, prev: Vec::new() })
    }

    /// Appends a frame.
    pub fn push(&mut self, p: &Pixmap) -> Result<(), RasterError> {
        let (w, h) = self.size;
        if (p.width(), p.height()) != (w, h) {
            return Err(RasterError::Gif(format!("a {}x{} frame in a {w}x{h} GIF", p.width(), p.height())));
        }
        let idx = self.palette.index(p);
        let (w, h) = (w as usize, h as usize);
        // The rectangle that differs from the previous frame (all of the first one).
        let (mut x0, mut y0, mut x1, mut y1) = (w, h, 0, 0);
        if self.prev.len() == idx.len() {
            for y in 0..h {
                let (a, b) = (&idx[y * w..(y + 1) * w], &self.prev[y * w..(y + 1) * w]);
                if a == b {
                    continue;
                }
                let first = a.iter().zip(b).position(|(p, q)| p != q).unwrap_or(0);
                let last = w - 1 - a.iter().rev().zip(b.iter().rev()).position(|(p, q)| p != q).unwrap_or(0);
                (x0, x1, y0, y1) = (x0.min(first), x1.max(last), y0.min(y), y1.max(y));
            }
            if x0 > x1 {
                (x0, y0, x1, y1) = (0, 0, 0, 0); // unchanged: one pixel, as it was
            }
        } else {
            (x0, y0, x1, y1) = (0, 0, w - 1, h - 1);
        }
        let (rw, rh) = (x1 - x0 + 1, y1 - y0 + 1);
        let mut rect = Vec::with_capacity(rw * rh);
        for y in y0..=y1 {
            rect.extend_from_slice(&idx[y * w + x0..y * w + x1 + 1]);
        }
        let mut f = gif::Frame::from_indexed_pixels(rw as u16, rh as u16, rect, None);
        (f.left, f.top) = (x0 as u16, y0 as u16);
        f.delay = self.delay_cs;
        f.dispose = gif::DisposalMethod::Keep;
        self.enc.write_frame(&f).map_err(|e| RasterError::Gif(e.to_string()))?;
        self.prev = idx;
        self.frames += 1;
        Ok(())
    }

    /// The file's bytes.
    pub fn finish(self) -> Result<Vec<u8>, RasterError> {
        if self.frames == 0 {
            return Err(RasterError::Gif("no frames".into()));
        }
        self.enc.into_inner().map_err(|e| RasterError::Gif(e.to_string()))
    }
}

/// Encodes frames (all the same size) as an endlessly looping GIF.
pub fn gif(frames: &[Pixmap], delay_cs: u16) -> Result<Vec<u8>, RasterError> {
    let first = frames.first().ok_or_else(|| RasterError::Gif("no frames".into()))?;
    let mut w = GifWriter::new(first.width(), first.height(), delay_cs)?;
    for p in frames {
        w.push(p)?;
    }
    w.finish()
}

#[cfg(test)]
mod tests {
    use super::*;

    const SVG: &str = r##"<svg xmlns="http://www.w3.org/2000/svg" width="40" height="20">
<rect width="40" height="20" fill="#ffffff"/><rect x="0" y="0" width="20" height="20" fill="#d62728"/>
<text x="22" y="14" font-size="10" fill="#000000">ab</text></svg>"##;

    #[test]
    fn draws_the_svg_with_its_colours_and_text() {
        let p = svg_to_pixmap(SVG, 1.0).unwrap();
        assert_eq!((p.width(), p.height()), (40, 20));
        let px = |x: u32, y: u32| {
            let i = ((y * p.width() + x) * 4) as usize;
            [p.data()[i], p.data()[i + 1], p.data()[i + 2]]
        };
        assert_eq!(px(5, 5), [0xd6, 0x27, 0x28]);
        // The built-in font drew the text: some dark pixels right of the red square.
        let dark = (20..40).flat_map(|x| (0..20).map(move |y| (x, y))).filter(|&(x, y)| px(x, y)[0] < 100).count();
        assert!(dark > 10, "text not drawn ({dark} dark pixels)");
        let png = svg_to_png(SVG, 2.0).unwrap();
        assert_eq!(&png[1..4], b"PNG");
    }

    #[test]
    fn refuses_bad_svg_and_absurd_sizes() {
        assert!(matches!(svg_to_png("<svg", 1.0), Err(RasterError::Svg(_))));
        let huge = r#"<svg xmlns="http://www.w3.org/2000/svg" width="100000" height="10"/>"#;
        assert!(matches!(svg_to_png(huge, 1.0), Err(RasterError::Size(..))));
    }

    #[test]
    fn gif_frames_keep_flat_colours() {
        let a = svg_to_pixmap(SVG, 1.0).unwrap();
        let bytes = gif(&[a.clone(), a], 10).unwrap();
        assert_eq!(&bytes[..6], b"GIF89a");
        let mut opts = gif::DecodeOptions::new();
        opts.set_color_output(gif::ColorOutput::RGBA);
        let mut d = opts.read_info(bytes.as_slice()).unwrap();
        let mut n = 0;
        while let Some(f) = d.read_next_frame().unwrap() {
            n += 1;
            assert_eq!(f.delay, 10);
            if n > 1 {
                continue; // the same picture again: a one-pixel frame
            }
            let i = (5 * 40 + 5) * 4;
            // #d62728 lands on the nearest cube colour, still plainly red.
            let (r, g, b) = (f.buffer[i], f.buffer[i + 1], f.buffer[i + 2]);
            assert!(r > 180 && g < 80 && b < 80, "{r} {g} {b}");
        }
        assert_eq!(n, 2);
        assert!(gif(&[], 10).is_err());
    }

    #[test]
    fn later_gif_frames_hold_only_what_changed_and_decode_whole() {
        let a = svg_to_pixmap(SVG, 1.0).unwrap();
        let moved = SVG.replace(r#"x="0" y="0" width="20""#, r#"x="4" y="0" width="20""#);
        let b = svg_to_pixmap(&moved, 1.0).unwrap();
        let bytes = gif(&[a.clone(), b.clone(), b], 5).unwrap();
        let mut opts = gif::DecodeOptions::new();
        opts.set_color_output(gif::ColorOutput::Indexed);
        let mut d = opts.read_info(bytes.as_slice()).unwrap();
        let mut rects = Vec::new();
        while let Some(f) = d.read_next_frame().unwrap() {
            rects.push((f.left, f.top, f.width, f.height, f.dispose));
        }
        assert_eq!(rects[0], (0, 0, 40, 20, gif::DisposalMethod::Keep));
        // Moving the square 4 px right changes columns 0..24 only.
        assert_eq!((rects[1].0, rects[1].2), (0, 24));
        assert!(rects[1].3 <= 20);
        // Nothing changed: one pixel.
        assert_eq!((rects[2].2, rects[2].3), (1, 1));
    }
}
