//! Text for the figures, laid out glyph by glyph at its true position.
//!
//! plotters' `ab_glyph` text (0.3.7) draws each glyph from the left edge of its ink box
//! placed at a whole-pixel pen position: every glyph loses its left side bearing and the
//! pen's fraction of a pixel, so letters with a wide bearing (`l`, `b`, `e`, `o` in the
//! embedded Ubuntu Light) move left onto their neighbours and others leave a gap:
//! `clipped` read `dipped`, `base` `b ase`. [`GlyphText`] wraps a drawing backend and
//! draws text itself: each glyph outlined at the pen position (bearing and sub-pixel
//! offset kept, kerning applied), with plotters' own box, anchors and rotations, so the
//! figures' layout is unchanged; every other drawing call goes to the wrapped backend.

use ab_glyph::{Font, FontRef, PxScale, ScaleFont, point};
use plotters::backend::DrawingBackend;
use plotters::style::text_anchor::{HPos, VPos};
use plotters_backend::{
    BackendColor, BackendCoord, BackendStyle, BackendTextStyle, DrawingErrorKind,
};
use std::sync::OnceLock;

/// The embedded face every figure uses (Ubuntu Light, from `epaint_default_fonts`).
fn face() -> Option<&'static FontRef<'static>> {
    static FACE: OnceLock<Option<FontRef<'static>>> = OnceLock::new();
    FACE.get_or_init(|| FontRef::try_from_slice(epaint_default_fonts::UBUNTU_LIGHT).ok())
        .as_ref()
}

/// Whether the embedded face parses (checked once before any figure is drawn).
pub(crate) fn face_available() -> bool {
    face().is_some()
}

/// One line of text laid out from pen position 0 on the baseline: the glyphs at their
/// pen positions (kerning applied) and the advance width, px.
fn layout(font: &FontRef<'static>, size: f32, text: &str) -> (Vec<ab_glyph::Glyph>, f32) {
    let scaled = font.as_scaled(PxScale::from(size));
    let mut pen = 0f32;
    let mut prev = None;
    let mut glyphs = Vec::with_capacity(text.len());
    for c in text.chars() {
        let id = scaled.glyph_id(c);
        if let Some(p) = prev {
            pen += scaled.kern(p, id);
        }
        glyphs.push(id.with_scale_and_position(size, point(pen, 0.0)));
        pen += scaled.h_advance(id);
        prev = Some(id);
    }
    (glyphs, pen)
}

/// The text box plotters uses for a font of `size` px: the advance width by the line
/// height `size / 1.24` (kept so that captions, tick labels and legends sit where the
/// layout of the figures expects them).
fn text_box(width: f32, size: f64) -> (i32, i32) {
    (width.round() as i32, (size / 1.24) as i32)
}

/// A drawing backend whose text is laid out glyph by glyph (see the module docs).
pub(crate) struct GlyphText<B>(pub B);

impl<B: DrawingBackend> DrawingBackend for GlyphText<B> {
    type ErrorType = B::ErrorType;

    fn get_size(&self) -> (u32, u32) {
        self.0.get_size()
    }
    fn ensure_prepared(&mut self) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.0.ensure_prepared()
    }
    fn present(&mut self) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.0.present()
    }
    fn draw_pixel(
        &mut self,
        point: BackendCoord,
        color: BackendColor,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.0.draw_pixel(point, color)
    }
    fn draw_line<S: BackendStyle>(
        &mut self,
        from: BackendCoord,
        to: BackendCoord,
        style: &S,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.0.draw_line(from, to, style)
    }
    fn draw_rect<S: BackendStyle>(
        &mut self,
        upper_left: BackendCoord,
        bottom_right: BackendCoord,
        style: &S,
        fill: bool,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.0.draw_rect(upper_left, bottom_right, style, fill)
    }
    fn draw_path<S: BackendStyle, I: IntoIterator<Item = BackendCoord>>(
        &mut self,
        path: I,
        style: &S,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.0.draw_path(path, style)
    }
    fn draw_circle<S: BackendStyle>(
        &mut self,
        center: BackendCoord,
        radius: u32,
        style: &S,
        fill: bool,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.0.draw_circle(center, radius, style, fill)
    }
    fn fill_polygon<S: BackendStyle, I: IntoIterator<Item = BackendCoord>>(
        &mut self,
        vert: I,
        style: &S,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.0.fill_polygon(vert, style)
    }
    fn blit_bitmap(
        &mut self,
        pos: BackendCoord,
        size: (u32, u32),
        src: &[u8],
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.0.blit_bitmap(pos, size, src)
    }

    fn estimate_text_size<S: BackendTextStyle>(
        &self,
        text: &str,
        style: &S,
    ) -> Result<(u32, u32), DrawingErrorKind<Self::ErrorType>> {
        let Some(font) = face() else {
            return self.0.estimate_text_size(text, style);
        };
        let (_, width) = layout(font, style.size() as f32, text);
        let (w, h) = text_box(width, style.size());
        Ok((w.max(0) as u32, h.max(0) as u32))
    }

    fn draw_text<S: BackendTextStyle>(
        &mut self,
        text: &str,
        style: &S,
        pos: BackendCoord,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        let color = style.color();
        if color.alpha == 0.0 {
            return Ok(());
        }
        let Some(font) = face() else {
            return self.0.draw_text(text, style, pos);
        };
        let size = style.size();
        let (glyphs, width) = layout(font, size as f32, text);
        let (w, h) = text_box(width, size);
        // Anchors as plotters places its text box.
        let dx = match style.anchor().h_pos {
            HPos::Left => 0,
            HPos::Right => -w,
            HPos::Center => -w / 2,
        };
        let dy = match style.anchor().v_pos {
            VPos::Top => 0,
            VPos::Center => -h / 2,
            VPos::Bottom => -h,
        };
        // plotters' baseline: half the font size below the top of the box.
        let baseline = (size / 2.0) as i32;
        let trans = style.transform();
        let (bw, bh) = self.get_size();
        let mut ink = Vec::new();
        for g in glyphs {
            let Some(outline) = font.outline_glyph(g) else {
                continue; // a space
            };
            let bounds = outline.px_bounds();
            let (x0, y0) = (bounds.min.x as i32, bounds.min.y as i32 + baseline);
            ink.clear();
            outline.draw(|x, y, coverage| ink.push((x0 + x as i32, y0 + y as i32, coverage)));
            for &(x, y, coverage) in &ink {
                if coverage <= 0.0 {
                    continue;
                }
                let (x, y) = trans.transform(x + dx, y + dy);
                let (x, y) = (pos.0 + x, pos.1 + y);
                if x >= 0 && y >= 0 && (x as u32) < bw && (y as u32) < bh {
                    let alpha = color.alpha * f64::from(coverage.min(1.0));
                    self.0.draw_pixel((x, y), BackendColor { alpha, ..color })?;
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use plotters::prelude::*;

    const W: u32 = 400;
    const H: u32 = 120;

    /// `text` drawn in black at `size` px with its left edge at x = 100, through
    /// [`GlyphText`] on a white bitmap: which columns hold ink (a pixel darker than mid grey).
    fn ink_columns(text: &str, size: u32) -> Vec<bool> {
        let mut buf = vec![255u8; (W * H * 3) as usize];
        {
            let root = GlyphText(BitMapBackend::with_buffer(&mut buf, (W, H))).into_drawing_area();
            let font = ("sans-serif", size).into_font().color(&BLACK);
            root.draw(&Text::new(text.to_string(), (100, 10), font))
                .unwrap();
            root.present().unwrap();
        }
        (0..W as usize)
            .map(|x| (0..H as usize).any(|y| buf[(y * W as usize + x) * 3] < 128))
            .collect()
    }

    /// The inked column runs: (first, last) column of each.
    fn ink_runs(text: &str, size: u32) -> Vec<(usize, usize)> {
        let cols = ink_columns(text, size);
        let mut runs = Vec::new();
        let mut start = None;
        for (x, &c) in cols.iter().enumerate() {
            match (c, start) {
                (true, None) => start = Some(x),
                (false, Some(s)) => {
                    runs.push((s, x - 1));
                    start = None;
                }
                _ => {}
            }
        }
        runs
    }

    #[test]
    fn a_glyph_starts_at_its_left_side_bearing() {
        // The font's own metric (hmtx): where the ink of a glyph starts after the pen.
        // plotters' text started every glyph's ink at the pen.
        let font = face().expect("the embedded face parses");
        for c in ['l', 'b', 'o'] {
            let lsb = font
                .as_scaled(PxScale::from(80.0))
                .h_side_bearing(font.glyph_id(c));
            assert!(lsb > 3.0, "{c}: bearing {lsb} px is too small to see");
            let first = ink_runs(&c.to_string(), 80)[0].0 as f32;
            assert!(
                (first - (100.0 + lsb)).abs() <= 1.0,
                "{c}: ink starts at x = {first}, the pen at 100 plus the bearing {lsb} px"
            );
        }
    }

    #[test]
    fn letters_at_legend_size_stay_apart() {
        // `cl` of `clipped` at the legends' 18 px: two shapes, not a `d`.
        let runs = ink_runs("cl", 18);
        assert_eq!(runs.len(), 2, "{runs:?}");
    }

    #[test]
    fn text_box_is_the_advance_width() {
        let font = face().expect("the embedded face parses");
        let (_, width) = layout(font, 40.0, "clipped");
        let style: TextStyle = ("sans-serif", 40).into_font().into();
        let root_w = GlyphText(BitMapBackend::with_buffer(&mut [0u8; 3], (1, 1)))
            .estimate_text_size("clipped", &style)
            .unwrap();
        assert_eq!(root_w, (width.round() as u32, (40.0 / 1.24) as u32));
        assert!(width > 100.0 && width < 160.0, "{width}");
    }
}
