//! Text for the figures, laid out and rasterised here rather than by plotters.
//!
//! plotters 0.3's ab_glyph text path places each glyph at its pen position truncated to whole
//! pixels and drops the glyph's left side bearing, so the gaps between letters vary by a pixel or
//! two with the glyphs' shapes: "20 of 20" prints as "20 of 2 0" and "max 20" as "ma x 20"
//! (issue 12, item 9). [`GlyphBackend`] wraps the bitmap backend and draws every string itself,
//! titles, labels and the chart meshes' tick labels alike: the pen advances in fractional pixels
//! (advance widths plus kerning), each glyph is outlined at its exact sub-pixel position, bearing
//! included, and its coverage is blended into the bitmap. The vertical convention is the one the
//! rest of the report code was written against (the baseline half a font size below the anchor's
//! top, a layout box `size / 1.24` high), so only the horizontal spacing changes.

use ab_glyph::{point, Font, FontRef, PxScale, ScaleFont};
use plotters::prelude::*;
use plotters_backend::text_anchor::{HPos, VPos};
use plotters_backend::{
    BackendColor, BackendCoord, BackendStyle, BackendTextStyle, DrawingBackend, DrawingErrorKind,
    FontStyle,
};

/// DejaVu Sans (Bitstream Vera licence, `assets/fonts/LICENSE-DejaVu.txt`). The web explorer
/// draws no PNG figures, so its build does not carry the fonts.
#[cfg(not(target_arch = "wasm32"))]
static FONT_REGULAR: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");
/// DejaVu Sans Bold.
#[cfg(not(target_arch = "wasm32"))]
static FONT_BOLD: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans-Bold.ttf");

/// The embedded fonts, parsed once.
struct Fonts {
    regular: FontRef<'static>,
    bold: FontRef<'static>,
}

#[cfg(target_arch = "wasm32")]
fn fonts() -> Option<&'static Fonts> {
    None
}

#[cfg(not(target_arch = "wasm32"))]
fn fonts() -> Option<&'static Fonts> {
    static FONTS: std::sync::OnceLock<Option<Fonts>> = std::sync::OnceLock::new();
    FONTS
        .get_or_init(|| {
            Some(Fonts {
                regular: FontRef::try_from_slice(FONT_REGULAR).ok()?,
                bold: FontRef::try_from_slice(FONT_BOLD).ok()?,
            })
        })
        .as_ref()
}

/// The raw font bytes (for plotters' registry, which the chart builders consult for sizes).
#[cfg(not(target_arch = "wasm32"))]
pub(crate) fn font_bytes(bold: bool) -> &'static [u8] {
    if bold {
        FONT_BOLD
    } else {
        FONT_REGULAR
    }
}

fn face(bold: bool) -> Result<&'static FontRef<'static>, String> {
    let f =
        fonts().ok_or_else(|| "the embedded DejaVu Sans fonts could not be parsed".to_string())?;
    Ok(if bold { &f.bold } else { &f.regular })
}

/// One glyph of a laid-out line: the glyph and its pen position (x from the line's start, in
/// fractional pixels).
struct Placed {
    id: ab_glyph::GlyphId,
    x: f32,
}

/// Lays `text` out on one line: each glyph's pen position and the line's advance width.
fn layout(font: &FontRef<'static>, size: f32, text: &str) -> (Vec<Placed>, f32) {
    let scaled = font.as_scaled(PxScale::from(size));
    let mut pen = 0f32;
    let mut prev = None;
    let mut out = Vec::with_capacity(text.len());
    for c in text.chars() {
        let id = scaled.glyph_id(c);
        if let Some(p) = prev {
            pen += scaled.kern(p, id);
        }
        out.push(Placed { id, x: pen });
        pen += scaled.h_advance(id);
        prev = Some(id);
    }
    (out, pen)
}

/// The width of `text` in pixels (its advance, rounded) and the layout box's height.
pub(crate) fn measure(text: &str, size: f64, bold: bool) -> Result<(u32, u32), String> {
    let (_, w) = layout(face(bold)?, size as f32, text);
    Ok((w.round().max(0.0) as u32, (size / 1.24) as u32))
}

/// Calls `pixel(x, y, coverage)` for every covered pixel of `text`, with (0, 0) at the top left
/// of its layout box (the baseline at `size / 2`).
fn raster(
    text: &str,
    size: f64,
    bold: bool,
    mut pixel: impl FnMut(i32, i32, f32),
) -> Result<(), String> {
    let font = face(bold)?;
    let size = size as f32;
    let (glyphs, _) = layout(font, size, text);
    let baseline = size / 2.0;
    for g in glyphs {
        let glyph =
            g.id.with_scale_and_position(PxScale::from(size), point(g.x, baseline));
        if let Some(outline) = font.outline_glyph(glyph) {
            let b = outline.px_bounds();
            let (x0, y0) = (b.min.x as i32, b.min.y as i32);
            outline.draw(|x, y, c| pixel(x0 + x as i32, y0 + y as i32, c));
        }
    }
    Ok(())
}

/// The bitmap backend, with text drawn by [`raster`] (see the module's documentation).
pub(crate) struct GlyphBackend<'a>(pub BitMapBackend<'a>);

type Err<'a> = DrawingErrorKind<<BitMapBackend<'a> as DrawingBackend>::ErrorType>;

fn font_err<E: std::error::Error + Send + Sync>(msg: String) -> DrawingErrorKind<E> {
    DrawingErrorKind::FontError(msg.into())
}

impl<'a> DrawingBackend for GlyphBackend<'a> {
    type ErrorType = <BitMapBackend<'a> as DrawingBackend>::ErrorType;

    fn get_size(&self) -> (u32, u32) {
        self.0.get_size()
    }

    fn ensure_prepared(&mut self) -> Result<(), Err<'a>> {
        self.0.ensure_prepared()
    }

    fn present(&mut self) -> Result<(), Err<'a>> {
        self.0.present()
    }

    fn draw_pixel(&mut self, point: BackendCoord, color: BackendColor) -> Result<(), Err<'a>> {
        self.0.draw_pixel(point, color)
    }

    fn draw_line<S: BackendStyle>(
        &mut self,
        from: BackendCoord,
        to: BackendCoord,
        style: &S,
    ) -> Result<(), Err<'a>> {
        self.0.draw_line(from, to, style)
    }

    fn draw_rect<S: BackendStyle>(
        &mut self,
        upper_left: BackendCoord,
        bottom_right: BackendCoord,
        style: &S,
        fill: bool,
    ) -> Result<(), Err<'a>> {
        self.0.draw_rect(upper_left, bottom_right, style, fill)
    }

    fn blit_bitmap(
        &mut self,
        pos: BackendCoord,
        size: (u32, u32),
        src: &[u8],
    ) -> Result<(), Err<'a>> {
        self.0.blit_bitmap(pos, size, src)
    }

    fn estimate_text_size<S: BackendTextStyle>(
        &self,
        text: &str,
        style: &S,
    ) -> Result<(u32, u32), Err<'a>> {
        measure(text, style.size(), is_bold(style.style())).map_err(font_err)
    }

    fn draw_text<S: BackendTextStyle>(
        &mut self,
        text: &str,
        style: &S,
        pos: BackendCoord,
    ) -> Result<(), Err<'a>> {
        let color = style.color();
        if color.alpha == 0.0 || text.is_empty() {
            return Ok(());
        }
        let bold = is_bold(style.style());
        let (w, h) = measure(text, style.size(), bold).map_err(font_err)?;
        let (w, h) = (w as i32, h as i32);
        let anchor = style.anchor();
        let dx = match anchor.h_pos {
            HPos::Left => 0,
            HPos::Right => -w,
            HPos::Center => -w / 2,
        };
        let dy = match anchor.v_pos {
            VPos::Top => 0,
            VPos::Center => -h / 2,
            VPos::Bottom => -h,
        };
        let trans = style.transform();
        let (cw, ch) = self.get_size();
        let mut failed = None;
        raster(text, style.size(), bold, |x, y, c| {
            if failed.is_some() || c <= 0.0 {
                return;
            }
            let (x, y) = trans.transform(x + dx, y + dy);
            let (x, y) = (pos.0 + x, pos.1 + y);
            if x < 0 || y < 0 || x >= cw as i32 || y >= ch as i32 {
                return;
            }
            let px = BackendColor {
                alpha: color.alpha * c.min(1.0) as f64,
                rgb: color.rgb,
            };
            if let Err(e) = self.0.draw_pixel((x, y), px) {
                failed = Some(e);
            }
        })
        .map_err(font_err)?;
        failed.map_or(Ok(()), Err)
    }
}

fn is_bold(s: FontStyle) -> bool {
    matches!(s, FontStyle::Bold)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The columns of a rendered line that hold ink (coverage above a threshold).
    fn ink_columns(text: &str, size: f64) -> Vec<bool> {
        let (w, _) = measure(text, size, false).unwrap();
        let mut cols = vec![false; w as usize + 8];
        raster(text, size, false, |x, _, c| {
            if c > 0.35 && x >= 0 && (x as usize) < cols.len() {
                cols[x as usize] = true;
            }
        })
        .unwrap();
        cols
    }

    /// Gaps (runs of empty columns) between inked runs.
    fn gaps(cols: &[bool]) -> Vec<usize> {
        let first = cols.iter().position(|&c| c).unwrap();
        let last = cols.iter().rposition(|&c| c).unwrap();
        let mut out = Vec::new();
        let mut run = 0;
        for &c in &cols[first..=last] {
            if c {
                if run > 0 {
                    out.push(run);
                }
                run = 0;
            } else {
                run += 1;
            }
        }
        out
    }

    #[test]
    fn digits_are_evenly_spaced_item9() {
        // Tabular digits: the same gap between every pair of "0"s, at sizes where plotters'
        // truncated pen positions made it vary.
        for size in [13.0, 15.0, 17.0, 22.0, 27.0] {
            let g = gaps(&ink_columns("00000000", size));
            assert_eq!(g.len(), 7, "size {size}: {g:?}");
            let (lo, hi) = (g.iter().min().unwrap(), g.iter().max().unwrap());
            assert!(
                hi - lo <= 1,
                "size {size}: uneven gaps between digits {g:?}"
            );
        }
    }

    #[test]
    fn a_word_has_no_gap_wider_than_a_space_item9() {
        // "max" must not split: every gap inside the word is narrower than the gap of a space.
        for size in [13.0, 16.0, 20.0] {
            let word = gaps(&ink_columns("max", size));
            let spaced = gaps(&ink_columns("m x", size));
            let space = *spaced.iter().max().unwrap();
            assert!(
                word.iter().all(|&g| g * 2 < space),
                "size {size}: gaps in 'max' {word:?} vs a space {space}"
            );
        }
    }

    #[test]
    fn figures_draw_text_through_the_glyph_backend_item9() {
        // The whole path a figure takes: a canvas, its drawing area, render::text.
        use crate::report::render::{text, Align, Canvas, INK};
        let mut canvas = Canvas::new(400, 60).unwrap();
        canvas
            .draw(|area| {
                text(
                    area,
                    "20 of 20 max 20",
                    (10, 30),
                    20.0,
                    false,
                    INK,
                    Align::Left,
                )
            })
            .unwrap();
        let dark = |x: usize| (0..60).any(|y| canvas.buf[(y * 400 + x) * 3] < 140);
        let cols: Vec<bool> = (0..400).map(dark).collect();
        let g = gaps(&cols);
        // "20", "of", "20", "max", "20": 4 word gaps, each wider than every gap inside a word.
        let mut sorted = g.clone();
        sorted.sort_unstable();
        let inner_max = sorted[sorted.len() - 5];
        let word_min = sorted[sorted.len() - 4];
        assert!(
            word_min >= 2 * inner_max.max(1),
            "gaps {g:?}: a gap inside a word is as wide as a space"
        );
    }

    #[test]
    fn measure_is_the_sum_of_advances_item9() {
        let (w1, _) = measure("ab", 20.0, false).unwrap();
        let (wa, _) = measure("a", 20.0, false).unwrap();
        let (wb, _) = measure("b", 20.0, false).unwrap();
        assert!((w1 as i32 - (wa + wb) as i32).abs() <= 1);
        assert!(
            measure("ab", 20.0, true).unwrap().0 >= w1,
            "bold is not narrower"
        );
        assert_eq!(measure("", 20.0, false).unwrap().0, 0);
    }
}
