//! Plots written as PNG: the codebook-usage histogram of `m2dm vq stats` (the paper's Fig. 6), and the priority
//! histogram and per-code schedule curves of `m2dm priority plot` (the paper's Fig. 4).

use tiny_skia::{Color, Paint, PathBuilder, Pixmap, Rect, Stroke, Transform};

use crate::error::{Error, Result};

/// Fails with an [`m2dm_core::Error::Invalid`] of the plot unless `holds`.
fn ensure(holds: bool, problem: impl FnOnce() -> String) -> Result<()> {
    if holds { Ok(()) } else { Err(Error::invalid("plot", problem())) }
}

/// Most bars drawn; larger codebooks are binned (consecutive codes summed).
pub const MAX_BARS: usize = 512;

/// A bar chart of per-code usage counts, `width × height` pixels, as PNG bytes.
///
/// Codes are in index order, left to right; with more than [`MAX_BARS`] codes, consecutive codes
/// are summed into `MAX_BARS` bins. Bars are scaled to the largest bin; unused codes leave gaps,
/// which is what the figure is for.
pub fn usage_histogram_png(counts: &[u64], width: u32, height: u32) -> Result<Vec<u8>> {
    ensure(!counts.is_empty(), || "no codes to plot".to_owned())?;
    ensure(width >= 64 && height >= 64, || "a plot needs at least 64 × 64 pixels".to_owned())?;
    let per_bin = counts.len().div_ceil(MAX_BARS);
    let bins: Vec<u64> = counts.chunks(per_bin).map(|c| c.iter().sum()).collect();
    let top = bins.iter().copied().max().unwrap_or(0).max(1) as f32;
    let mut pm =
        Pixmap::new(width, height).ok_or_else(|| Error::Image(format!("cannot allocate a {width}×{height} image")))?;
    pm.fill(Color::WHITE);
    let (left, right, bottom, top_margin) = (8.0f32, 8.0f32, 12.0f32, 8.0f32);
    let plot_w = width as f32 - left - right;
    let plot_h = height as f32 - bottom - top_margin;
    let bar_w = plot_w / bins.len() as f32;
    let mut bar = Paint::default();
    bar.set_color_rgba8(40, 70, 160, 255);
    for (i, &n) in bins.iter().enumerate() {
        if n == 0 {
            continue;
        }
        let h = (n as f32 / top * plot_h).max(1.0);
        let x = left + i as f32 * bar_w;
        if let Some(r) = Rect::from_xywh(x, top_margin + plot_h - h, bar_w.max(1.0), h) {
            pm.fill_rect(r, &bar, Transform::identity(), None);
        }
    }
    let mut axis = Paint::default();
    axis.set_color_rgba8(0, 0, 0, 255);
    let mut pb = PathBuilder::new();
    pb.move_to(left, top_margin);
    pb.line_to(left, top_margin + plot_h);
    pb.line_to(left + plot_w, top_margin + plot_h);
    if let Some(path) = pb.finish() {
        pm.stroke_path(&path, &axis, &Stroke { width: 1.0, ..Stroke::default() }, Transform::identity(), None);
    }
    pm.encode_png().map_err(|e| Error::Image(format!("cannot encode the plot as PNG: {e}")))
}

/// One curve of a [`curves_png`] panel: values at evenly spaced x, in `[0, 1]`.
#[derive(Debug, Clone)]
pub struct Curve {
    /// Legend text.
    pub label: String,
    /// Colour, RGB.
    pub color: [u8; 3],
    /// The y values (clamped to `[0, 1]`), at `x = 0..len−1`.
    pub values: Vec<f64>,
}

/// Draws `text` with the 8×8 bitmap font, top-left at `(x, y)`, `scale` pixels per font pixel.
fn draw_text(pm: &mut Pixmap, x: f32, y: f32, text: &str, color: [u8; 3], scale: f32) {
    use font8x8::UnicodeFonts;
    let mut paint = Paint::default();
    paint.set_color_rgba8(color[0], color[1], color[2], 255);
    for (i, ch) in text.chars().enumerate() {
        let glyph = font8x8::BASIC_FONTS.get(ch).or_else(|| font8x8::BASIC_FONTS.get('?')).unwrap_or([0; 8]);
        for (row, bits) in glyph.iter().enumerate() {
            for col in 0..8 {
                if bits & (1 << col) != 0 {
                    let px = x + (i as f32 * 8.0 + col as f32) * scale;
                    let py = y + row as f32 * scale;
                    if let Some(r) = Rect::from_xywh(px, py, scale, scale) {
                        pm.fill_rect(r, &paint, Transform::identity(), None);
                    }
                }
            }
        }
    }
}

fn axes(pm: &mut Pixmap, left: f32, top: f32, w: f32, h: f32) {
    let mut axis = Paint::default();
    axis.set_color_rgba8(0, 0, 0, 255);
    let mut pb = PathBuilder::new();
    pb.move_to(left, top);
    pb.line_to(left, top + h);
    pb.line_to(left + w, top + h);
    if let Some(path) = pb.finish() {
        pm.stroke_path(&path, &axis, &Stroke { width: 1.0, ..Stroke::default() }, Transform::identity(), None);
    }
}

fn new_pixmap(width: u32, height: u32) -> Result<Pixmap> {
    ensure(width >= 64 && height >= 64, || "a plot needs at least 64 × 64 pixels".to_owned())?;
    let mut pm =
        Pixmap::new(width, height).ok_or_else(|| Error::Image(format!("cannot allocate a {width}×{height} image")))?;
    pm.fill(Color::WHITE);
    Ok(pm)
}

/// A histogram of `values` in `bins` equal bins between their minimum and maximum, `width × height` pixels, as PNG
/// bytes, titled `title`, with the range written under the x axis.
pub fn histogram_png(values: &[f32], bins: usize, title: &str, width: u32, height: u32) -> Result<Vec<u8>> {
    ensure(!values.is_empty(), || "no values to plot".to_owned())?;
    ensure(bins > 0, || "a histogram needs at least one bin".to_owned())?;
    ensure(values.iter().all(|v| v.is_finite()), || "a value to plot is not finite".to_owned())?;
    let lo = values.iter().copied().fold(f32::INFINITY, f32::min);
    let hi = values.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let span = (hi - lo).max(1e-6);
    let mut counts = vec![0u64; bins];
    for &v in values {
        counts[(((v - lo) / span * bins as f32) as usize).min(bins - 1)] += 1;
    }
    let top = counts.iter().copied().max().unwrap_or(1).max(1) as f32;
    let mut pm = new_pixmap(width, height)?;
    let (left, right, bottom, top_margin) = (8.0f32, 8.0f32, 24.0f32, 20.0f32);
    let plot_w = width as f32 - left - right;
    let plot_h = height as f32 - bottom - top_margin;
    let bar_w = plot_w / bins as f32;
    let mut bar = Paint::default();
    bar.set_color_rgba8(40, 70, 160, 255);
    for (i, &n) in counts.iter().enumerate() {
        if n == 0 {
            continue;
        }
        let h = (n as f32 / top * plot_h).max(1.0);
        if let Some(r) = Rect::from_xywh(left + i as f32 * bar_w, top_margin + plot_h - h, (bar_w - 1.0).max(1.0), h) {
            pm.fill_rect(r, &bar, Transform::identity(), None);
        }
    }
    axes(&mut pm, left, top_margin, plot_w, plot_h);
    draw_text(&mut pm, left, 4.0, &format!("{title} (max bin {})", top as u64), [0, 0, 0], 1.0);
    let y = top_margin + plot_h + 6.0;
    draw_text(&mut pm, left, y, &format!("{lo:.3}"), [0, 0, 0], 1.0);
    let hi_text = format!("{hi:.3}");
    draw_text(&mut pm, width as f32 - right - 8.0 * hi_text.len() as f32, y, &hi_text, [0, 0, 0], 1.0);
    pm.encode_png().map_err(|e| Error::Image(format!("cannot encode the plot as PNG: {e}")))
}

/// Panels of curves side by side, each titled, y from 0 (bottom) to 1 (top), x over the curve's samples; the
/// legend (one line per curve of the first panel, in its colour) is written under the panels. `width × height`
/// pixels, as PNG bytes.
pub fn curves_png(panels: &[(&str, Vec<Curve>)], width: u32, height: u32) -> Result<Vec<u8>> {
    ensure(!panels.is_empty(), || "no panel to plot".to_owned())?;
    let mut pm = new_pixmap(width, height)?;
    let legend_lines = panels[0].1.len() as f32;
    let (margin, top_margin, bottom) = (10.0f32, 20.0f32, 16.0 + 12.0 * legend_lines);
    let panel_w = (width as f32 - margin) / panels.len() as f32 - margin;
    let plot_h = height as f32 - top_margin - bottom;
    ensure(panel_w > 16.0 && plot_h > 16.0, || format!("the plot is too small for {} panels", panels.len()))?;
    for (i, (title, curves)) in panels.iter().enumerate() {
        let left = margin + i as f32 * (panel_w + margin);
        axes(&mut pm, left, top_margin, panel_w, plot_h);
        draw_text(&mut pm, left + 4.0, 4.0, title, [0, 0, 0], 1.0);
        for curve in curves {
            ensure(curve.values.len() >= 2, || "a curve needs at least two points".to_owned())?;
            let step = panel_w / (curve.values.len() - 1) as f32;
            let mut pb = PathBuilder::new();
            for (x, &v) in curve.values.iter().enumerate() {
                let px = left + x as f32 * step;
                let py = top_margin + plot_h * (1.0 - v.clamp(0.0, 1.0) as f32);
                if x == 0 { pb.move_to(px, py) } else { pb.line_to(px, py) }
            }
            let mut paint = Paint::default();
            paint.set_color_rgba8(curve.color[0], curve.color[1], curve.color[2], 255);
            paint.anti_alias = true;
            if let Some(path) = pb.finish() {
                pm.stroke_path(&path, &paint, &Stroke { width: 2.0, ..Stroke::default() }, Transform::identity(), None);
            }
        }
    }
    for (j, curve) in panels[0].1.iter().enumerate() {
        draw_text(&mut pm, margin, top_margin + plot_h + 8.0 + 12.0 * j as f32, &curve.label, curve.color, 1.0);
    }
    pm.encode_png().map_err(|e| Error::Image(format!("cannot encode the plot as PNG: {e}")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn used_codes_are_drawn_and_unused_ones_leave_gaps() {
        let mut counts = vec![0u64; 100];
        counts[10] = 50;
        counts[90] = 25;
        let png = usage_histogram_png(&counts, 400, 200).unwrap();
        let pm = Pixmap::decode_png(&png).unwrap();
        assert_eq!((pm.width(), pm.height()), (400, 200));
        let blue = |x: u32, y: u32| {
            let p = pm.pixel(x, y).unwrap();
            p.blue() > 120 && p.red() < 100
        };
        // Code 10 sits at x ≈ 8 + 10.5 · 3.84; code 90 at about 8 + 90.5 · 3.84, half as tall.
        let plot_bottom = 180; // a few pixels above the axis line at y = 188
        assert!(blue(48, plot_bottom), "code 10's bar");
        assert!(blue(48, 20), "code 10 is the tallest");
        assert!(blue(355, plot_bottom));
        assert!(!blue(355, 40), "code 90 is half as tall");
        assert!(!blue(200, plot_bottom), "unused codes leave a gap");
        assert!(usage_histogram_png(&[], 400, 200).is_err());
    }

    #[test]
    fn large_codebooks_are_binned() {
        let mut counts = vec![0u64; 8192];
        counts[8191] = 7;
        let pm = Pixmap::decode_png(&usage_histogram_png(&counts, 600, 150).unwrap()).unwrap();
        let p = pm.pixel(600 - 8 - 1, 150 - 12 - 2).unwrap();
        assert!(p.blue() > 120 && p.red() < 100, "the last bin holds the last code");
    }

    #[test]
    fn priority_histogram_bins_values_between_min_and_max() {
        // 9 values at 0 and 1 at 2: the first bin is full height, the last a ninth of it, the middle empty.
        let mut values = vec![0.0f32; 9];
        values.push(2.0);
        let pm = Pixmap::decode_png(&histogram_png(&values, 10, "F", 400, 200).unwrap()).unwrap();
        let blue = |x: u32, y: u32| {
            let p = pm.pixel(x, y).unwrap();
            p.blue() > 120 && p.red() < 100
        };
        let plot_bottom = 200 - 24 - 2;
        assert!(blue(20, plot_bottom) && blue(20, 30), "first bin, full height");
        assert!(blue(380, plot_bottom) && !blue(380, 100), "last bin, short");
        assert!(!blue(200, plot_bottom), "empty middle bins");
        assert!(histogram_png(&[], 10, "F", 400, 200).is_err());
        assert!(histogram_png(&[f32::NAN], 10, "F", 400, 200).is_err());
    }

    #[test]
    fn curves_are_drawn_in_their_colours_where_their_values_say() {
        let red = Curve { label: "high".into(), color: [220, 0, 0], values: vec![1.0, 1.0] };
        let green = Curve { label: "low".into(), color: [0, 160, 0], values: vec![0.0, 0.0] };
        let png = curves_png(&[("a", vec![red.clone(), green.clone()]), ("b", vec![green])], 420, 240).unwrap();
        let pm = Pixmap::decode_png(&png).unwrap();
        // Panel width (420 − 10)/2 − 10 = 195; plot from y = 20 to 240 − 16 − 24 = 200.
        let at = |x: u32, y: u32| pm.pixel(x, y).unwrap();
        let (r, g) = (at(100, 20), at(100, 200));
        assert!(r.red() > 150 && r.green() < 80, "the red curve at the top of panel a");
        assert!(g.green() > 100 && g.red() < 80, "the green curve at the bottom of panel a");
        let top_b = at(310, 20);
        assert!(!(top_b.red() > 150 && top_b.green() < 80), "no red curve in panel b");
        assert!(curves_png(&[("a", vec![Curve { values: vec![0.5], ..red }])], 420, 240).is_err());
    }
}
