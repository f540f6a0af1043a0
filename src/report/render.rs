//! Shared drawing machinery for the report figures: the embedded font, an RGB canvas that becomes
//! PNG bytes, atomic file writes, text placement, the colour map, axis ticks and number formats.

use super::glyphs::GlyphBackend;
use super::ReportError;
use crate::frontend::style::{self, Rgb};
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::FontTransform;
use std::path::Path;
#[cfg(not(target_arch = "wasm32"))]
use std::sync::OnceLock;

/// The family name the embedded font is registered under (plotters' own default family, so
/// chart meshes that do not name a font use it too).
pub(crate) const FAMILY: &str = "sans-serif";

/// Registers the embedded fonts (DejaVu Sans, Bitstream Vera licence,
/// `assets/fonts/LICENSE-DejaVu.txt`; see [`super::glyphs`], which draws all text) with plotters
/// once per process, for the size queries plotters makes itself.
pub(crate) fn ensure_fonts() -> Result<(), ReportError> {
    // plotters built for the web draws text through the browser and has no font registry: the
    // web explorer does not draw PNG figures.
    #[cfg(target_arch = "wasm32")]
    return Err(ReportError::Draw(
        "PNG figures are drawn by the desktop lcsd, not the web explorer".into(),
    ));
    #[cfg(not(target_arch = "wasm32"))]
    {
        static DONE: OnceLock<Result<(), String>> = OnceLock::new();
        DONE.get_or_init(|| {
            plotters::style::register_font(
                FAMILY,
                FontStyle::Normal,
                super::glyphs::font_bytes(false),
            )
            .map_err(|_| "the embedded DejaVuSans.ttf could not be parsed".to_string())?;
            plotters::style::register_font(FAMILY, FontStyle::Bold, super::glyphs::font_bytes(true))
                .map_err(|_| "the embedded DejaVuSans-Bold.ttf could not be parsed".to_string())
        })
        .clone()
        .map_err(ReportError::Draw)
    }
}

pub(crate) fn draw_err<E: std::fmt::Display>(e: E) -> ReportError {
    ReportError::Draw(e.to_string())
}

/// An RGB pixel buffer of a fixed size.
pub(crate) struct Canvas {
    pub w: u32,
    pub h: u32,
    pub buf: Vec<u8>,
}

/// Text on it is drawn by [`GlyphBackend`] (even letter spacing), everything else by plotters'
/// bitmap backend.
pub(crate) type Area<'a> = DrawingArea<GlyphBackend<'a>, Shift>;

impl Canvas {
    /// Guards against absurd sizes (a 10^6-word vocabulary) before allocating.
    pub fn new(w: u32, h: u32) -> Result<Self, ReportError> {
        const MAX_SIDE: u32 = 16_384;
        if w == 0 || h == 0 || w > MAX_SIDE || h > MAX_SIDE {
            return Err(ReportError::Invalid(format!(
                "the figure would be {w}x{h} pixels (at most {MAX_SIDE} a side): too many rows, columns or panels"
            )));
        }
        Ok(Self {
            w,
            h,
            buf: vec![255; w as usize * h as usize * 3],
        })
    }

    /// Runs `f` on a white drawing area covering the canvas.
    pub fn draw(
        &mut self,
        f: impl FnOnce(&Area<'_>) -> Result<(), ReportError>,
    ) -> Result<(), ReportError> {
        ensure_fonts()?;
        let root = GlyphBackend(BitMapBackend::with_buffer(&mut self.buf, (self.w, self.h)))
            .into_drawing_area();
        f(&root)?;
        root.present().map_err(draw_err)
    }

    /// Box-filters the canvas down by an integer factor (supersampling for smooth lines).
    pub fn downsample(&self, k: u32) -> Canvas {
        if k <= 1 {
            return Canvas {
                w: self.w,
                h: self.h,
                buf: self.buf.clone(),
            };
        }
        let (w, h) = (self.w / k, self.h / k);
        let mut buf = vec![0u8; w as usize * h as usize * 3];
        let n = k * k;
        for y in 0..h as usize {
            for x in 0..w as usize {
                for c in 0..3 {
                    let mut s = 0u32;
                    for dy in 0..k as usize {
                        let row = (y * k as usize + dy) * self.w as usize;
                        for dx in 0..k as usize {
                            s += self.buf[(row + x * k as usize + dx) * 3 + c] as u32;
                        }
                    }
                    buf[(y * w as usize + x) * 3 + c] = ((s + n / 2) / n) as u8;
                }
            }
        }
        Canvas { w, h, buf }
    }

    /// Copies `other` onto this canvas with its top-left corner at `(x, y)`, clipped.
    pub fn blit(&mut self, other: &Canvas, x: u32, y: u32) {
        if x >= self.w {
            return;
        }
        for row in 0..other.h.min(self.h.saturating_sub(y)) {
            let n = other.w.min(self.w.saturating_sub(x)) as usize * 3;
            let src = (row * other.w) as usize * 3;
            let dst = ((y + row) * self.w + x) as usize * 3;
            self.buf[dst..dst + n].copy_from_slice(&other.buf[src..src + n]);
        }
    }

    pub fn to_png(&self) -> Result<Vec<u8>, ReportError> {
        let mut out = Vec::new();
        {
            let mut enc = png::Encoder::new(&mut out, self.w, self.h);
            enc.set_color(png::ColorType::Rgb);
            enc.set_depth(png::BitDepth::Eight);
            enc.set_compression(png::Compression::Balanced);
            let mut wr = enc
                .write_header()
                .map_err(|e| ReportError::Encode(e.to_string()))?;
            wr.write_image_data(&self.buf)
                .map_err(|e| ReportError::Encode(e.to_string()))?;
            wr.finish()
                .map_err(|e| ReportError::Encode(e.to_string()))?;
        }
        Ok(out)
    }
}

/// Writes `bytes` to `path` atomically and durably, as every lcsd writer does
/// ([`crate::tmpfile::write_atomic`]): a temporary file `.NAME.tmp.PID.N` in the same folder
/// (removed again if the write fails; left by a killed process, it is one that
/// [`crate::tmpfile::sweep_stale`] removes), fsync, rename, fsync of the folder. A reader never
/// sees half a PNG and a failed write leaves an older file intact.
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), ReportError> {
    if path.file_name().is_none() {
        return Err(ReportError::Write {
            path: path.to_path_buf(),
            err: std::io::Error::new(std::io::ErrorKind::InvalidInput, "the path names no file"),
        });
    }
    crate::tmpfile::write_atomic(path, bytes).map_err(|e| ReportError::Write {
        path: path.to_path_buf(),
        err: std::io::Error::new(e.err.kind(), format!("{}: {}", e.action, e.err)),
    })
}

// ---------------------------------------------------------------------------------------------
// Text

pub(crate) const INK: RGBColor = RGBColor(25, 25, 25);
pub(crate) const GREY: RGBColor = RGBColor(110, 110, 110);
pub(crate) const LIGHT: RGBColor = RGBColor(225, 225, 225);
pub(crate) const DEAD_RED: RGBColor = RGBColor(200, 30, 30);

/// Where the visual middle of a line of text sits below the top of plotters' layout box, as a
/// fraction of the font size. plotters' ab_glyph backend puts the baseline at half the font
/// size below the anchor, so lower-case text with ascenders is centred about 0.22 size down
/// (DejaVu Sans metrics); placing text by its visual middle keeps labels centred on their ticks
/// and cells.
const MID: f64 = 0.22;

#[derive(Clone, Copy, PartialEq)]
pub(crate) enum Align {
    Left,
    Center,
    Right,
}

pub(crate) fn font(size: f64, bold: bool) -> FontDesc<'static> {
    FontDesc::new(
        FontFamily::Name(FAMILY),
        size,
        if bold {
            FontStyle::Bold
        } else {
            FontStyle::Normal
        },
    )
}

/// Width of `text` in pixels at `size`: its advance as [`GlyphBackend`] lays it out.
pub(crate) fn text_width(text: &str, size: f64, bold: bool) -> u32 {
    super::glyphs::measure(text, size, bold)
        .map(|(w, _)| w)
        .unwrap_or(0)
}

/// The widest of `texts`.
pub(crate) fn max_width<'a>(
    texts: impl IntoIterator<Item = &'a str>,
    size: f64,
    bold: bool,
) -> u32 {
    texts
        .into_iter()
        .map(|t| text_width(t, size, bold))
        .max()
        .unwrap_or(0)
}

/// Draws `text` with its visual middle on the horizontal line `y`; `x` is the left edge, middle or
/// right edge as `align` says.
#[allow(clippy::too_many_arguments)]
pub(crate) fn text(
    area: &Area<'_>,
    s: &str,
    (x, y): (i32, i32),
    size: f64,
    bold: bool,
    color: RGBColor,
    align: Align,
) -> Result<(), ReportError> {
    let h = match align {
        Align::Left => HPos::Left,
        Align::Center => HPos::Center,
        Align::Right => HPos::Right,
    };
    let style = font(size, bold).color(&color).pos(Pos::new(h, VPos::Top));
    let y = y - (MID * size).round() as i32;
    area.draw_text(s, &style, (x, y)).map_err(draw_err)
}

/// Draws `text` rotated to read bottom-to-top with its visual middle on the vertical line `x`;
/// `y` is where the text ends (its top) for `Align::Right`, its middle for `Align::Center`, its
/// start (bottom) for `Align::Left`.
pub(crate) fn text_up(
    area: &Area<'_>,
    s: &str,
    (x, y): (i32, i32),
    size: f64,
    bold: bool,
    color: RGBColor,
    align: Align,
) -> Result<(), ReportError> {
    let h = match align {
        Align::Left => HPos::Left,
        Align::Center => HPos::Center,
        Align::Right => HPos::Right,
    };
    let style = font(size, bold)
        .transform(FontTransform::Rotate270)
        .color(&color)
        .pos(Pos::new(h, VPos::Top));
    let x = x - (MID * size).round() as i32;
    area.draw_text(s, &style, (x, y)).map_err(draw_err)
}

// ---------------------------------------------------------------------------------------------
// Colours

/// A colour of the front-end kit's style table.
pub(crate) const fn rgb(c: Rgb) -> RGBColor {
    RGBColor(c.0, c.1, c.2)
}

/// The colour for `t` in [0, 1] (clamped; the style table's viridis).
pub(crate) fn viridis(t: f64) -> RGBColor {
    rgb(style::viridis(t))
}

/// Black or white, whichever reads better on `bg` (relative luminance).
pub(crate) fn ink_on(bg: RGBColor) -> RGBColor {
    let l = 0.2126 * bg.0 as f64 + 0.7152 * bg.1 as f64 + 0.0722 * bg.2 as f64;
    if l > 140.0 {
        INK
    } else {
        WHITE
    }
}

/// A qualitative palette for overlaid runs (Tableau 10: distinct, print- and colour-blind-friendly):
/// the first ten colours of the style table's skill palette.
pub(crate) const PALETTE: [RGBColor; 10] = {
    let mut out = [RGBColor(0, 0, 0); 10];
    let mut i = 0;
    while i < out.len() {
        out[i] = rgb(style::SKILL_PALETTE[i]);
        i += 1;
    }
    out
};

// ---------------------------------------------------------------------------------------------
// Ticks and numbers

/// "Nice" tick values (1, 2, 2.5 or 5 times a power of ten) covering [lo, hi], about `n` of them;
/// the first is <= lo and the last >= hi.
pub(crate) fn nice_ticks(lo: f64, hi: f64, n: usize) -> (Vec<f64>, f64) {
    let (lo, hi) = if hi > lo { (lo, hi) } else { (lo, lo + 1.0) };
    let raw = (hi - lo) / n.max(1) as f64;
    let p = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 2.5, 5.0, 10.0]
        .iter()
        .map(|m| m * p)
        .find(|s| *s >= raw * 0.999)
        .unwrap_or(10.0 * p);
    let start = (lo / step).floor() * step;
    let mut v = Vec::new();
    let mut k = 0;
    loop {
        let t = start + k as f64 * step;
        // Snap away float noise (0.30000000000000004).
        let t = (t / step).round() * step;
        v.push(t);
        if t >= hi - step * 1e-9 || k > 1000 {
            break;
        }
        k += 1;
    }
    (v, step)
}

/// A tick label for `v` on an axis whose ticks are `step` apart.
pub(crate) fn fmt_tick(v: f64, step: f64) -> String {
    if v == 0.0 {
        return "0".into();
    }
    let a = v.abs();
    if !(1e-3..1e6).contains(&a) {
        return fmt_sci(v);
    }
    // As many decimals as the step needs (0.25 -> 2, 0.5 -> 1, 20 -> 0).
    let decimals = (0..8)
        .find(|d| {
            let x = step * 10f64.powi(*d as i32);
            (x - x.round()).abs() < 1e-6 * x.max(1.0)
        })
        .unwrap_or(8);
    format!("{v:.decimals$}")
}

/// `2.5e-5` style, without a trailing `.0`.
pub(crate) fn fmt_sci(v: f64) -> String {
    let s = format!("{v:.1e}");
    s.replace(".0e", "e")
}

/// A compact label for a value of any size (log-axis ticks, annotations).
pub(crate) fn fmt_value(v: f64) -> String {
    let a = v.abs();
    if v == 0.0 {
        "0".into()
    } else if !(1e-3..1e5).contains(&a) {
        fmt_sci(v)
    } else if a >= 100.0 {
        format!("{v:.0}")
    } else if a >= 10.0 {
        trim(format!("{v:.1}"))
    } else if a >= 1.0 {
        trim(format!("{v:.2}"))
    } else {
        trim(format!("{v:.3}"))
    }
}

fn trim(s: String) -> String {
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn listing(d: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    /// Issue 10 item 11: the PNG writer makes its temporary file by the shared scheme
    /// (`.NAME.tmp.PID.N`, `crate::tmpfile`), so what a killed writer leaves is recognised and
    /// removed by `sweep_stale`; a failed write leaves nothing and the older file intact.
    /// (A child process, this test binary again, writes in a loop until it is stopped with a
    /// temporary file present and killed.)
    #[test]
    fn a_killed_png_writer_leaves_a_sweepable_temp_file_item11() {
        const CHILD: &str = "LCSD_ITEM11_PNG_WRITER";
        if let Some(dest) = std::env::var_os(CHILD) {
            let bytes = vec![7u8; 16 << 20];
            loop {
                write_atomic(Path::new(&dest), &bytes).unwrap();
            }
        }
        let dir = tempfile::tempdir().unwrap();
        let png = dir.path().join("fig.png");
        write_atomic(&png, b"old").unwrap();
        write_atomic(&png, b"new").unwrap();
        assert_eq!(std::fs::read(&png).unwrap(), b"new");
        let blocked = dir.path().join("blocked.png");
        std::fs::create_dir_all(blocked.join("inside")).unwrap();
        let e = write_atomic(&blocked, b"x").unwrap_err();
        assert!(matches!(e, ReportError::Write { .. }), "{e}");
        assert!(
            e.to_string().contains("blocked.png: renaming into place"),
            "{e}"
        );
        assert_eq!(listing(dir.path()), ["blocked.png", "fig.png"]);
        if !Path::new("/proc/self").exists() {
            return;
        }
        let test = format!(
            "{}::a_killed_png_writer_leaves_a_sweepable_temp_file_item11",
            module_path!()
        );
        let test = test.strip_prefix("lcsd::").unwrap_or(&test).to_string();
        let leftover = crate::tmpfile::kill_writer_mid_write(dir.path(), &png, |cmd| {
            cmd.args([test.as_str(), "--exact", "--nocapture", "--test-threads=1"])
                .env(CHILD, &png);
        });
        let name = leftover.file_name().unwrap().to_str().unwrap();
        assert!(name.starts_with(".fig.png.tmp."), "{name}");
        assert_eq!(
            crate::tmpfile::sweep_stale(dir.path()),
            std::slice::from_ref(&leftover)
        );
        assert_eq!(listing(dir.path()), ["blocked.png", "fig.png"]);
        // The destination is the old file or one whole new one, never a part.
        let got = std::fs::read(&png).unwrap();
        assert!(got == b"new" || got == vec![7u8; 16 << 20]);
    }

    /// Issue 10 item 13 (leftover): a report's read or write error prints the OS error once in
    /// the whole chain (`error: {:#}`, as `lcsd` prints it); `report curves MISSING` printed it
    /// twice.
    #[test]
    fn report_errors_say_the_os_error_once_item13() {
        let printed = |e: ReportError| format!("{:#}", anyhow::Error::new(e));
        let dir = tempfile::tempdir().unwrap();
        let e = write_atomic(&dir.path().join("none/fig.png"), b"x").unwrap_err();
        let text = printed(e);
        assert!(text.starts_with("cannot write "), "{text}");
        assert!(text.contains("none/fig.png"), "{text}");
        assert_eq!(text.matches("(os error 2)").count(), 1, "{text}");
        let e = super::super::run_curves(&[dir.path().join("missing")]).unwrap_err();
        let text = printed(e);
        assert!(text.contains("missing/metrics.jsonl"), "{text}");
        assert_eq!(text.matches("(os error 2)").count(), 1, "{text}");
    }

    #[test]
    fn ticks_cover_the_range() {
        let (t, step) = nice_ticks(0.0, 87.0, 5);
        assert_eq!(step, 20.0);
        assert_eq!(t, vec![0.0, 20.0, 40.0, 60.0, 80.0, 100.0]);
        let (t, step) = nice_ticks(0.0, 1.0, 5);
        assert_eq!(step, 0.2);
        assert_eq!(fmt_tick(t[2], step), "0.4");
        let (t, _) = nice_ticks(3.0, 3.0, 4);
        assert!(t[0] <= 3.0 && *t.last().unwrap() >= 4.0);
    }

    #[test]
    fn number_formats() {
        assert_eq!(fmt_tick(0.25, 0.25), "0.25");
        assert_eq!(fmt_tick(1500.0, 500.0), "1500");
        assert_eq!(fmt_tick(2e-5, 1e-5), "2e-5");
        assert_eq!(fmt_value(0.5), "0.5");
        assert_eq!(fmt_value(15.49), "15.5");
        assert_eq!(fmt_value(3.0), "3");
    }

    #[test]
    fn viridis_ends_and_contrast() {
        assert_eq!(viridis(0.0), RGBColor(68, 1, 84));
        assert_eq!(viridis(1.0), RGBColor(253, 231, 37));
        assert_eq!(viridis(f64::NAN), viridis(0.0));
        assert_eq!(ink_on(viridis(0.0)), WHITE);
        assert_eq!(ink_on(viridis(1.0)), INK);
    }

    #[test]
    fn downsample_averages() {
        let mut c = Canvas::new(4, 2).unwrap();
        c.buf.iter_mut().step_by(6).for_each(|b| *b = 0);
        let d = c.downsample(2);
        assert_eq!((d.w, d.h), (2, 1));
    }
}
