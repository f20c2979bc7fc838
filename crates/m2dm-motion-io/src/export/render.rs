//! Animated GIF previews of a motion: the skeleton from a fixed three-quarter view, over a floor
//! grid, with the root trajectory drawn on the floor, in the style of HumanML3D's `plot_script.py`.
//!
//! - **Colours.** The kinematic chains are coloured as HumanML3D's plots colour them: right leg
//!   red, left leg blue, spine black, right arm red, left arm blue (the first five of its list).
//! - **Time, light to dark.** As in Fig. 1 of the M2DM paper, time runs from light to dark: the
//!   current pose is drawn at full strength over a few fading past poses, and the trajectory
//!   walked so far darkens from its start to the current position.
//! - **Camera.** Orthographic, from azimuth 45° (front left of a body facing +Z) and elevation 20°
//!   by default. [`CameraMode::Follow`] keeps the root in place and moves the floor, as
//!   HumanML3D's plots do; [`CameraMode::Fixed`] shows the whole trajectory. Either way the scale is
//!   fitted once to every pose of the clip, so the figure never leaves the frame and does not
//!   change size (faded past poses may slide out of it behind a following camera).
//! - **Title.** An optional caption above the figure, word-wrapped, in an 8×8 bitmap font.
//! - **Encoding.** One global 256-colour palette of blends between the few colours drawn (exact
//!   for anti-aliased edges over the background and the floor), frames stored as the rectangle that
//!   changed, looping forever. GIF delays are hundredths of a second, so the played rate is
//!   `100 / round(100 / fps)` (20 fps exactly; 30 fps plays at 33.3).
//!
//! Works for the t2m (22 joints) and KIT-ML (21 joints) skeletons, in any length unit (the grid
//! spacing follows the body's height).

use std::borrow::Cow;
use std::path::Path;

use m2dm_core::quat::{self, Vec3};
use m2dm_core::{Joints, Skeleton};
use tiny_skia::{Color, FillRule, LineCap, LineJoin, Paint, PathBuilder, Pixmap, Stroke, Transform};

use super::{Error, Result, check_fps, check_motion, skeleton_of};

/// Smallest image side accepted, in pixels.
pub const MIN_SIZE: u32 = 64;
/// Largest image side accepted, in pixels.
pub const MAX_SIZE: u32 = 2048;
/// Highest frame rate a GIF can play (its delays are whole hundredths of a second).
pub const MAX_FPS: f64 = 100.0;

/// How the camera moves.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum CameraMode {
    /// The camera follows the root on the floor plane; the floor and trajectory move under it.
    #[default]
    Follow,
    /// The camera stays put and frames the whole motion.
    Fixed,
}

/// Options of the renderer.
#[derive(Clone, Debug, PartialEq)]
pub struct RenderOptions {
    /// Frames per second of the motion and of playback (HumanML3D: 20, KIT-ML: 12.5).
    pub fps: f64,
    /// Width and height of the image, pixels.
    pub size: u32,
    /// A caption drawn above the figure.
    pub title: Option<String>,
    /// Captions that replace `title` from a frame on, `(first frame, caption)` in frame order: the current
    /// prompt of a composed motion. Empty: `title` throughout.
    pub titles: Vec<(usize, String)>,
    /// How the camera moves.
    pub camera: CameraMode,
    /// Camera azimuth about the vertical, degrees; 0 looks at the body's front (from +Z), 90 from
    /// its left (+X).
    pub azimuth_deg: f64,
    /// Camera elevation above the floor plane, degrees.
    pub elevation_deg: f64,
    /// Number of faded past poses drawn behind the current one.
    pub trail: usize,
    /// Seconds between the faded past poses.
    pub trail_seconds: f64,
}

impl Default for RenderOptions {
    /// 20 fps, 480 px, no title, following camera at azimuth 45° and elevation 20°, three past
    /// poses 0.25 s apart.
    fn default() -> RenderOptions {
        RenderOptions {
            fps: 20.0,
            size: 480,
            title: None,
            titles: Vec::new(),
            camera: CameraMode::Follow,
            azimuth_deg: 45.0,
            elevation_deg: 20.0,
            trail: 3,
            trail_seconds: 0.25,
        }
    }
}

impl RenderOptions {
    /// Checks every option, with an error naming the one at fault.
    pub fn validate(&self) -> Result<()> {
        check_fps(self.fps)?;
        if self.fps > MAX_FPS {
            return Err(Error::invalid(
                "fps",
                format!("{} is above {MAX_FPS}, the most a GIF can play (delays are hundredths of a second)", self.fps),
            ));
        }
        if !(MIN_SIZE..=MAX_SIZE).contains(&self.size) {
            return Err(Error::invalid("size", format!("must be {MIN_SIZE} to {MAX_SIZE} pixels, got {}", self.size)));
        }
        if !self.azimuth_deg.is_finite() {
            return Err(Error::invalid("azimuth", format!("must be finite, got {}", self.azimuth_deg)));
        }
        if !(self.elevation_deg.is_finite() && self.elevation_deg.abs() < 90.0) {
            return Err(Error::invalid(
                "elevation",
                format!("must be between −90° and 90° (exclusive), got {}", self.elevation_deg),
            ));
        }
        if !(self.trail_seconds.is_finite() && self.trail_seconds > 0.0) {
            return Err(Error::invalid("trail seconds", format!("must be positive, got {}", self.trail_seconds)));
        }
        if self.titles.windows(2).any(|w| w[1].0 < w[0].0) {
            return Err(Error::invalid("titles", "must be in frame order"));
        }
        Ok(())
    }

    /// Frames between the faded past poses (at least one).
    fn trail_step(&self) -> usize {
        ((self.trail_seconds * self.fps).round() as usize).max(1)
    }

    /// Pixels of one title glyph cell (the 8×8 font scaled by a whole factor).
    fn glyph(&self) -> u32 {
        8 * (self.size / 240).max(1)
    }

    /// Width of the bones of the current pose, pixels.
    fn line_width(&self) -> f64 {
        (self.size as f64 / 150.0).max(1.5)
    }

    /// Edge margin, pixels.
    fn margin(&self) -> f64 {
        (self.size as f64 * 0.05).max(4.0)
    }
}

/// HumanML3D's chain colours (`plot_script.py`): red, blue, black, red, blue, then dark blues
/// and dark reds.
const CHAIN_COLOURS: [[u8; 3]; 7] =
    [[255, 0, 0], [0, 0, 255], [0, 0, 0], [255, 0, 0], [0, 0, 255], [0, 0, 139], [139, 0, 0]];
const BACKGROUND: [u8; 3] = [255, 255, 255];
const FLOOR: [u8; 3] = [226, 226, 226];
const GRID: [u8; 3] = [176, 176, 176];
const TRAJECTORY: [u8; 3] = [0, 140, 120];
const TEXT: [u8; 3] = [0, 0, 0];

/// The fitted camera of a clip: a projection per frame onto the image, in pixels.
#[derive(Clone, Debug)]
pub struct View {
    right: Vec3,
    up: Vec3,
    forward: Vec3,
    /// The world point under the image anchor, per frame (the root on the floor when following).
    centres: Vec<Vec3>,
    scale: f64,
    anchor: [f64; 2],
    floor: f64,
    /// Height of the tallest pose above the floor.
    height: f64,
}

impl View {
    /// Fits the camera to every pose of `joints`, inside the image less its margins and title
    /// band. (The faded past poses are not fitted: with a following camera they may slide out of
    /// the frame.)
    pub fn fit(joints: &Joints, options: &RenderOptions) -> Result<View> {
        options.validate()?;
        check_motion(joints)?;
        let (az, el) = (options.azimuth_deg.to_radians(), options.elevation_deg.to_radians());
        let towards_camera = [az.sin() * el.cos(), el.sin(), az.cos() * el.cos()];
        let forward = quat::scale(towards_camera, -1.0);
        let right = quat::normalize(quat::cross(forward, [0.0, 1.0, 0.0]));
        let up = quat::cross(right, forward);

        let n = joints.joints;
        let pos = |t: usize, j: usize| -> Vec3 {
            let p = joints.positions[t * n + j];
            [p[0] as f64, p[1] as f64, p[2] as f64]
        };
        let frames = joints.frames();
        let floor = joints.positions.iter().map(|p| p[1] as f64).fold(f64::INFINITY, f64::min);
        let height =
            (0..frames).map(|t| (0..n).map(|j| pos(t, j)[1] - floor).fold(0.0, f64::max)).fold(0.0, f64::max).max(1e-6);
        let centres: Vec<Vec3> = match options.camera {
            CameraMode::Follow => (0..frames).map(|t| [pos(t, 0)[0], floor, pos(t, 0)[2]]).collect(),
            CameraMode::Fixed => {
                let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
                for p in &joints.positions {
                    for (k, axis) in [0, 2].into_iter().enumerate() {
                        lo[k] = lo[k].min(p[axis] as f64);
                        hi[k] = hi[k].max(p[axis] as f64);
                    }
                }
                vec![[(lo[0] + hi[0]) / 2.0, floor, (lo[1] + hi[1]) / 2.0]; frames]
            }
        };

        // Screen extent (world units) of every pose of the clip.
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for (t, c) in centres.iter().enumerate() {
            for j in 0..n {
                let d = quat::sub(pos(t, j), *c);
                let xy = [quat::dot(d, right), quat::dot(d, up)];
                for i in 0..2 {
                    lo[i] = lo[i].min(xy[i]);
                    hi[i] = hi[i].max(xy[i]);
                }
            }
        }
        let size = options.size as f64;
        let margin = options.margin();
        let top = title_band(options) as f64 + margin;
        let (avail_w, avail_h) = (size - 2.0 * margin, size - top - margin);
        if avail_h < 8.0 {
            return Err(Error::invalid("title", format!("leaves no room for the figure in a {size} px image")));
        }
        let span = [(hi[0] - lo[0]).max(height * 0.25), (hi[1] - lo[1]).max(height * 0.25)];
        let scale = (avail_w / span[0]).min(avail_h / span[1]);
        // The middle of the extent goes to the middle of the free area.
        let anchor = [
            margin + avail_w / 2.0 - (lo[0] + hi[0]) / 2.0 * scale,
            top + avail_h / 2.0 + (lo[1] + hi[1]) / 2.0 * scale,
        ];
        Ok(View { right, up, forward, centres, scale, anchor, floor, height })
    }

    /// Number of frames.
    pub fn frames(&self) -> usize {
        self.centres.len()
    }

    /// Pixel coordinates `[x, y]` (y down) of the world point `p` as seen in frame `t`.
    pub fn project(&self, t: usize, p: Vec3) -> [f64; 2] {
        let d = quat::sub(p, self.centres[t]);
        [self.anchor[0] + quat::dot(d, self.right) * self.scale, self.anchor[1] - quat::dot(d, self.up) * self.scale]
    }

    /// Distance of `p` from the camera plane along the view direction (larger is farther).
    fn depth(&self, p: Vec3) -> f64 {
        quat::dot(p, self.forward)
    }
}

/// Height of the title band, pixels (0 without a title).
fn title_band(options: &RenderOptions) -> u32 {
    let captions = options.title.iter().chain(options.titles.iter().map(|(_, t)| t));
    let lines = captions.filter(|t| !t.trim().is_empty()).map(|t| wrap(t, chars_per_line(options)).len()).max();
    match lines {
        Some(lines) => lines as u32 * (options.glyph() + options.glyph() / 4) + options.glyph() / 2,
        None => 0,
    }
}

fn chars_per_line(options: &RenderOptions) -> usize {
    ((options.size as f64 - 2.0 * options.margin()) / options.glyph() as f64).max(1.0) as usize
}

/// Greedy word wrap into at most three lines of `width` characters; what does not fit ends in "...".
fn wrap(text: &str, width: usize) -> Vec<String> {
    const MAX_LINES: usize = 3;
    let mut lines: Vec<String> = Vec::new();
    let mut line = String::new();
    for word in text.split_whitespace() {
        let mut word: Vec<char> = word.chars().collect();
        loop {
            let used = line.chars().count();
            let need = word.len() + usize::from(used > 0);
            if used + need <= width {
                if used > 0 {
                    line.push(' ');
                }
                line.extend(word.iter());
                break;
            }
            if used > 0 {
                lines.push(std::mem::take(&mut line));
            } else {
                // A word longer than a line is split.
                let rest = word.split_off(width);
                lines.push(word.iter().collect());
                word = rest;
            }
        }
    }
    if !line.is_empty() {
        lines.push(line);
    }
    if lines.len() > MAX_LINES {
        lines.truncate(MAX_LINES);
        let last = &mut lines[MAX_LINES - 1];
        let keep = width.saturating_sub(3).min(last.chars().count());
        *last = last.chars().take(keep).collect::<String>() + "...";
    }
    lines
}

/// The GIF palette: background and floor, and blends of each ink over each of them.
struct Palette {
    colours: Vec<[u8; 3]>,
    /// Nearest palette index per colour quantised to 6 bits a channel; `u16::MAX` = not yet known.
    lookup: Vec<u16>,
}

impl Palette {
    const LEVELS: usize = 24;

    fn new() -> Palette {
        let inks = [CHAIN_COLOURS[0], CHAIN_COLOURS[1], CHAIN_COLOURS[2], GRID, TRAJECTORY];
        let mut colours = vec![BACKGROUND, FLOOR];
        for paper in [BACKGROUND, FLOOR] {
            for ink in inks {
                for l in 1..=Self::LEVELS {
                    let c = mix(ink, paper, l as f64 / Self::LEVELS as f64);
                    if !colours.contains(&c) {
                        colours.push(c);
                    }
                }
            }
        }
        debug_assert!(colours.len() <= 256);
        Palette { colours, lookup: vec![u16::MAX; 1 << 18] }
    }

    fn rgb_bytes(&self) -> Vec<u8> {
        let mut bytes: Vec<u8> = self.colours.iter().flatten().copied().collect();
        bytes.resize(256 * 3, 0);
        bytes
    }

    fn index(&mut self, r: u8, g: u8, b: u8) -> u8 {
        let key = ((r as usize >> 2) << 12) | ((g as usize >> 2) << 6) | (b as usize >> 2);
        if self.lookup[key] == u16::MAX {
            let centre = [(r & !3) | 2, (g & !3) | 2, (b & !3) | 2].map(i32::from);
            let nearest = self
                .colours
                .iter()
                .enumerate()
                .min_by_key(|(_, c)| (0..3).map(|k| (c[k] as i32 - centre[k]).pow(2)).sum::<i32>())
                .map_or(0, |(i, _)| i);
            self.lookup[key] = nearest as u16;
        }
        self.lookup[key] as u8
    }
}

/// `ink` over `paper` at opacity `a`.
fn mix(ink: [u8; 3], paper: [u8; 3], a: f64) -> [u8; 3] {
    [0, 1, 2].map(|k| (paper[k] as f64 * (1.0 - a) + ink[k] as f64 * a).round() as u8)
}

fn paint(rgb: [u8; 3], alpha: f64) -> Paint<'static> {
    let mut p = Paint::default();
    p.set_color(Color::from_rgba8(rgb[0], rgb[1], rgb[2], (alpha.clamp(0.0, 1.0) * 255.0).round() as u8));
    p.anti_alias = true;
    p
}

fn stroke(width: f64) -> Stroke {
    Stroke { width: width as f32, line_cap: LineCap::Round, line_join: LineJoin::Round, ..Stroke::default() }
}

/// Everything that stays the same from frame to frame.
struct Scene<'a> {
    joints: &'a Joints,
    skeleton: Skeleton,
    view: View,
    options: &'a RenderOptions,
    grid_step: f64,
    /// Floor rectangle on XZ: `[x0, z0, x1, z1]`, on grid lines.
    floor_rect: [f64; 4],
    /// The caption's lines from a frame on: `(first frame, lines)`, in frame order.
    titles: Vec<(usize, Vec<String>)>,
}

impl Scene<'_> {
    fn pos(&self, t: usize, j: usize) -> Vec3 {
        let p = self.joints.positions[t * self.joints.joints + j];
        [p[0] as f64, p[1] as f64, p[2] as f64]
    }

    fn pt(&self, t: usize, p: Vec3) -> (f32, f32) {
        let [x, y] = self.view.project(t, p);
        (x as f32, y as f32)
    }

    fn draw(&self, pm: &mut Pixmap, t: usize) {
        let id = Transform::identity();
        let width = self.options.line_width();
        pm.fill(Color::from_rgba8(BACKGROUND[0], BACKGROUND[1], BACKGROUND[2], 255));

        // The floor and its grid.
        let y = self.view.floor;
        let [x0, z0, x1, z1] = self.floor_rect;
        let mut pb = PathBuilder::new();
        for (i, (x, z)) in [(x0, z0), (x1, z0), (x1, z1), (x0, z1)].into_iter().enumerate() {
            let (px, py) = self.pt(t, [x, y, z]);
            if i == 0 { pb.move_to(px, py) } else { pb.line_to(px, py) }
        }
        pb.close();
        if let Some(path) = pb.finish() {
            pm.fill_path(&path, &paint(FLOOR, 1.0), FillRule::Winding, id, None);
        }
        let mut pb = PathBuilder::new();
        let lines = |a0: f64, a1: f64| {
            let n = ((a1 - a0) / self.grid_step).round() as usize;
            (0..=n).map(move |k| a0 + k as f64 * self.grid_step)
        };
        for x in lines(x0, x1) {
            let ((ax, ay), (bx, by)) = (self.pt(t, [x, y, z0]), self.pt(t, [x, y, z1]));
            pb.move_to(ax, ay);
            pb.line_to(bx, by);
        }
        for z in lines(z0, z1) {
            let ((ax, ay), (bx, by)) = (self.pt(t, [x0, y, z]), self.pt(t, [x1, y, z]));
            pb.move_to(ax, ay);
            pb.line_to(bx, by);
        }
        if let Some(path) = pb.finish() {
            pm.stroke_path(&path, &paint(GRID, 1.0), &stroke(1.0), id, None);
        }

        // The trajectory so far, on the floor, light (old) to dark (now), in a few bands.
        const BANDS: usize = 8;
        if t > 0 {
            for band in 0..BANDS {
                let (s0, s1) = (t * band / BANDS, t * (band + 1) / BANDS);
                if s1 <= s0 {
                    continue;
                }
                let mut pb = PathBuilder::new();
                for s in s0..=s1 {
                    let r = self.pos(s, 0);
                    let (px, py) = self.pt(t, [r[0], y, r[2]]);
                    if s == s0 { pb.move_to(px, py) } else { pb.line_to(px, py) }
                }
                if let Some(path) = pb.finish() {
                    let alpha = 0.15 + 0.8 * (band + 1) as f64 / BANDS as f64;
                    pm.stroke_path(&path, &paint(TRAJECTORY, alpha), &stroke(width * 0.6), id, None);
                }
            }
        }

        // Faded past poses, oldest first, one path per chain. They are drawn in opaque tints
        // (the chain colour mixed with the background) so that overlapping poses never add up
        // to a strong colour.
        let step = self.options.trail_step();
        for k in (1..=self.options.trail).rev() {
            let Some(s) = t.checked_sub(k * step) else { continue };
            let strength = 0.55 * (self.options.trail + 1 - k) as f64 / (self.options.trail + 1) as f64;
            for (c, chain) in self.skeleton.chains.iter().enumerate() {
                let mut pb = PathBuilder::new();
                for (i, &j) in chain.iter().enumerate() {
                    let (px, py) = self.pt(t, self.pos(s, j));
                    if i == 0 { pb.move_to(px, py) } else { pb.line_to(px, py) }
                }
                if let Some(path) = pb.finish() {
                    let colour = mix(CHAIN_COLOURS[c % CHAIN_COLOURS.len()], BACKGROUND, strength);
                    pm.stroke_path(&path, &paint(colour, 1.0), &stroke(width * 0.7), id, None);
                }
            }
        }

        // The current pose, bones far to near.
        let mut bones: Vec<(f64, usize, usize, usize)> = Vec::new();
        for (c, chain) in self.skeleton.chains.iter().enumerate() {
            for pair in chain.windows(2) {
                let mid = quat::scale(quat::add(self.pos(t, pair[0]), self.pos(t, pair[1])), 0.5);
                bones.push((self.view.depth(mid), c, pair[0], pair[1]));
            }
        }
        bones.sort_by(|a, b| b.0.total_cmp(&a.0));
        for (_, c, a, b) in bones {
            let mut pb = PathBuilder::new();
            let ((ax, ay), (bx, by)) = (self.pt(t, self.pos(t, a)), self.pt(t, self.pos(t, b)));
            pb.move_to(ax, ay);
            pb.line_to(bx, by);
            if let Some(path) = pb.finish() {
                pm.stroke_path(&path, &paint(CHAIN_COLOURS[c % CHAIN_COLOURS.len()], 1.0), &stroke(width), id, None);
            }
        }

        self.draw_title(pm, t);
    }

    fn draw_title(&self, pm: &mut Pixmap, t: usize) {
        use font8x8::UnicodeFonts;
        let Some((_, title)) = self.titles.iter().rev().find(|(from, _)| *from <= t) else { return };
        let cell = self.options.glyph();
        let scale = cell / 8;
        let size = self.options.size;
        let line_h = cell + cell / 4;
        let mut y0 = (cell / 2).max(2);
        let pixels = pm.pixels_mut();
        let Some(ink) = tiny_skia::PremultipliedColorU8::from_rgba(TEXT[0], TEXT[1], TEXT[2], 255) else { return };
        for line in title {
            let n = line.chars().count() as u32;
            let x0 = size.saturating_sub(n * cell) / 2;
            for (i, ch) in line.chars().enumerate() {
                let glyph = font8x8::BASIC_FONTS
                    .get(ch)
                    .or_else(|| font8x8::LATIN_FONTS.get(ch))
                    .or_else(|| font8x8::GREEK_FONTS.get(ch))
                    .or_else(|| font8x8::BASIC_FONTS.get('?'))
                    .unwrap_or([0; 8]);
                for (row, bits) in glyph.iter().enumerate() {
                    for col in 0..8u32 {
                        if bits & (1 << col) == 0 {
                            continue;
                        }
                        for dy in 0..scale {
                            for dx in 0..scale {
                                let x = x0 + i as u32 * cell + col * scale + dx;
                                let y = y0 + row as u32 * scale + dy;
                                if x < size && y < size {
                                    pixels[(y * size + x) as usize] = ink;
                                }
                            }
                        }
                    }
                }
            }
            y0 += line_h;
        }
    }
}

/// A "nice" grid spacing (1, 2 or 5 times a power of ten) near a quarter of the body height.
fn grid_step(height: f64) -> f64 {
    let target = height / 4.0;
    let p = 10f64.powf(target.log10().floor());
    [1.0, 2.0, 5.0, 10.0]
        .into_iter()
        .map(|m| m * p)
        .min_by(|a, b| (a - target).abs().total_cmp(&(b - target).abs()))
        .unwrap_or(p)
}

/// Encode the motion as an animated GIF in memory.
///
/// # Errors
/// [`Error::Skeleton`] unless the joints are t2m (22) or KIT-ML (21); [`m2dm_core::Error::Invalid`] for an
/// empty motion, non-finite positions or an option out of range ([`RenderOptions::validate`]).
pub fn encode_gif(joints: &Joints, options: &RenderOptions) -> Result<Vec<u8>> {
    let skeleton = skeleton_of(joints).ok_or(Error::Skeleton {
        exporter: "rendering",
        expected: "the t2m (22 joints) or KIT-ML (21 joints) skeleton",
        found: joints.joints,
        hint: "",
    })?;
    let view = View::fit(joints, options)?;
    let mut step = grid_step(view.height);
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for t in 0..joints.frames() {
        let r = joints.positions[t * joints.joints];
        for (k, v) in [r[0] as f64, r[2] as f64].into_iter().enumerate() {
            lo[k] = lo[k].min(v);
            hi[k] = hi[k].max(v);
        }
    }
    let pad = (0.6 * view.height).max(step);
    while ((hi[0] - lo[0] + 2.0 * pad) / step).max((hi[1] - lo[1] + 2.0 * pad) / step) > 200.0 {
        step *= 2.0;
    }
    let snap = |v: f64, up: bool| if up { (v / step).ceil() * step } else { (v / step).floor() * step };
    let floor_rect =
        [snap(lo[0] - pad, false), snap(lo[1] - pad, false), snap(hi[0] + pad, true), snap(hi[1] + pad, true)];
    let lines = |t: &str| wrap(t, chars_per_line(options));
    let mut titles: Vec<(usize, Vec<String>)> = options.title.iter().map(|t| (0, lines(t))).collect();
    titles.extend(options.titles.iter().map(|(f, t)| (*f, lines(t))));
    let scene = Scene { joints, skeleton, view, options, grid_step: step, floor_rect, titles };

    let size = options.size;
    let side = u16::try_from(size).map_err(|_| Error::invalid("size", "too large for a GIF"))?;
    let mut pm = Pixmap::new(size, size).ok_or_else(|| Error::invalid("size", format!("cannot allocate {size} px")))?;
    let mut palette = Palette::new();
    let delay = (100.0 / options.fps).round().max(1.0) as u16;
    let mut out = Vec::new();
    {
        let mut enc = gif::Encoder::new(&mut out, side, side, &palette.rgb_bytes()).map_err(Error::Gif)?;
        enc.set_repeat(gif::Repeat::Infinite).map_err(Error::Gif)?;
        let n = (size * size) as usize;
        let mut prev: Vec<u8> = Vec::new();
        let mut cur = vec![0u8; n];
        for t in 0..joints.frames() {
            scene.draw(&mut pm, t);
            for (dst, px) in cur.iter_mut().zip(pm.pixels()) {
                *dst = palette.index(px.red(), px.green(), px.blue());
            }
            let (x0, y0, x1, y1) =
                if prev.is_empty() { (0, 0, size - 1, size - 1) } else { changed(&prev, &cur, size) };
            let (w, h) = (x1 - x0 + 1, y1 - y0 + 1);
            let mut buffer = Vec::with_capacity((w * h) as usize);
            for y in y0..=y1 {
                let row = (y * size) as usize;
                buffer.extend_from_slice(&cur[row + x0 as usize..=row + x1 as usize]);
            }
            let frame = gif::Frame {
                delay,
                dispose: gif::DisposalMethod::Keep,
                left: x0 as u16,
                top: y0 as u16,
                width: w as u16,
                height: h as u16,
                buffer: Cow::Owned(buffer),
                ..gif::Frame::default()
            };
            enc.write_frame(&frame).map_err(Error::Gif)?;
            std::mem::swap(&mut prev, &mut cur);
            if cur.is_empty() {
                cur = vec![0u8; n];
            }
        }
    }
    Ok(out)
}

/// The bounding box `(x0, y0, x1, y1)` (inclusive) of the pixels that differ; a 1×1 box at the
/// origin when none do.
fn changed(prev: &[u8], cur: &[u8], size: u32) -> (u32, u32, u32, u32) {
    let s = size as usize;
    let rows: Vec<usize> = (0..s).filter(|&y| prev[y * s..(y + 1) * s] != cur[y * s..(y + 1) * s]).collect();
    let (Some(&y0), Some(&y1)) = (rows.first(), rows.last()) else { return (0, 0, 0, 0) };
    let (mut x0, mut x1) = (s - 1, 0);
    for y in y0..=y1 {
        let (a, b) = (&prev[y * s..(y + 1) * s], &cur[y * s..(y + 1) * s]);
        if let Some(first) = (0..s).find(|&x| a[x] != b[x]) {
            x0 = x0.min(first);
            x1 = x1.max((0..s).rev().find(|&x| a[x] != b[x]).unwrap_or(first));
        }
    }
    (x0 as u32, y0 as u32, x1 as u32, y1 as u32)
}

/// Render the motion as an animated GIF and write it atomically (see [`encode_gif`] for the
/// errors; a failed write names the file).
pub fn render_gif(path: &Path, joints: &Joints, options: &RenderOptions) -> Result<()> {
    let bytes = encode_gif(joints, options)?;
    m2dm_core::npy::write_atomic(path, &bytes)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrap_fits_words_and_marks_overflow() {
        assert_eq!(wrap("a person walks forward", 10), ["a person", "walks", "forward"]);
        assert_eq!(wrap("abcdefghijkl", 5), ["abcde", "fghij", "kl"]);
        let long = wrap("one two three four five six seven eight", 9);
        assert_eq!(long.len(), 3);
        assert!(long[2].ends_with("...") && long[2].chars().count() <= 9, "{long:?}");
        assert!(wrap("   ", 10).is_empty());
    }

    #[test]
    fn grid_steps_are_round_and_follow_the_unit() {
        assert_eq!(grid_step(1.7), 0.5);
        assert!((grid_step(1700.0) - 500.0).abs() < 1e-9, "KIT-ML millimetres");
        assert!((grid_step(0.8) - 0.2).abs() < 1e-12);
    }

    #[test]
    fn palette_holds_the_inks_exactly() {
        let mut p = Palette::new();
        assert!(p.colours.len() <= 256);
        for c in [BACKGROUND, FLOOR, GRID, TRAJECTORY, CHAIN_COLOURS[0], CHAIN_COLOURS[1], CHAIN_COLOURS[2]] {
            let i = p.index(c[0], c[1], c[2]) as usize;
            let got = p.colours[i];
            assert!((0..3).all(|k| (got[k] as i32 - c[k] as i32).abs() <= 4), "{c:?} -> {got:?}");
        }
    }

    /// A KIT-ML pose in millimetres (rest directions times 250 mm) renders, fitted to the frame.
    #[test]
    fn kit_motion_renders_in_millimetres() {
        let skel = Skeleton::kit();
        let mut frame = vec![[0.0f64; 3]; skel.len()];
        for j in 1..skel.len() {
            let p = skel.parents[j].unwrap();
            frame[j] = quat::add(frame[p], quat::scale(skel.raw_offsets[j], 250.0));
        }
        let positions: Vec<[f32; 3]> = (0..6)
            .flat_map(|t| {
                frame.iter().map(move |p| [p[0] as f32 + 100.0 * t as f32, p[1] as f32 + 1000.0, p[2] as f32])
            })
            .collect();
        let joints = Joints::new(21, positions).unwrap();
        let options = RenderOptions { size: 96, fps: 12.5, ..RenderOptions::default() };
        let view = View::fit(&joints, &options).unwrap();
        for t in 0..6 {
            for p in joints.frame(t) {
                let [x, y] = view.project(t, [p[0] as f64, p[1] as f64, p[2] as f64]);
                assert!((3.0..93.0).contains(&x) && (3.0..93.0).contains(&y), "{x} {y}");
            }
        }
        let gif = encode_gif(&joints, &options).unwrap();
        assert_eq!(&gif[..6], b"GIF89a");
    }

    /// The regions each frame of a GIF redraws (`left, top, width, height`).
    fn redrawn(gif: &[u8]) -> Vec<(u16, u16, u16, u16)> {
        let mut decoder = gif::DecodeOptions::new().read_info(gif).unwrap();
        let mut out = Vec::new();
        while let Some(frame) = decoder.read_next_frame().unwrap() {
            out.push((frame.left, frame.top, frame.width, frame.height));
        }
        out
    }

    /// A caption of `titles` shows from its frame on: a still pose redraws the title band only when it changes.
    #[test]
    fn titles_change_at_their_frames() {
        let skel = Skeleton::t2m();
        let mut frame = vec![[0.0f64; 3]; skel.len()];
        for j in 1..skel.len() {
            let p = skel.parents[j].unwrap();
            frame[j] = quat::add(frame[p], quat::scale(skel.raw_offsets[j], 0.25));
        }
        let still: Vec<[f32; 3]> =
            (0..4).flat_map(|_| frame.iter().map(|p| [p[0] as f32, p[1] as f32 + 1.0, p[2] as f32])).collect();
        let joints = Joints::new(22, still).unwrap();
        let titles = vec![(0, "a person walks".to_owned()), (2, "a person jumps".to_owned())];
        let options = RenderOptions { size: 96, titles, ..RenderOptions::default() };
        let frames = redrawn(&encode_gif(&joints, &options).unwrap());
        let band = title_band(&options) as u16;
        assert!(band > 0);
        // A redrawn region reaches into the title band (rows above `band`) only where the caption changes.
        let in_band = |f: (u16, u16, u16, u16)| f.3 > 1 && f.1 < band;
        assert!(!in_band(frames[1]), "the title changed at frame 1: {:?}", frames[1]);
        assert!(in_band(frames[2]), "the new title is not drawn at frame 2: {:?}", frames[2]);
        assert!(!in_band(frames[3]), "the title changed at frame 3: {:?}", frames[3]);
        // Without the second caption, frame 2 leaves the band alone too.
        let options = RenderOptions { titles: options.titles[..1].to_vec(), ..options };
        assert!(!in_band(redrawn(&encode_gif(&joints, &options).unwrap())[2]));
        let unordered = RenderOptions { titles: vec![(2, "b".into()), (0, "a".into())], ..RenderOptions::default() };
        assert!(unordered.validate().is_err());
    }
}
