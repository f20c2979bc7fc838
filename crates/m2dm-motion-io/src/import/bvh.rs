//! A BVH parser and forward kinematics for any BVH skeleton.
//!
//! # What is read
//!
//! ```text
//! HIERARCHY
//! ROOT name            (one root)
//! {
//!   OFFSET x y z
//!   CHANNELS n c1 .. cn  (any of Xposition Yposition Zposition Xrotation Yrotation Zrotation, any order)
//!   JOINT name { ... }   (any number, nested)
//!   End Site { OFFSET x y z }
//! }
//! MOTION
//! Frames: N
//! Frame Time: dt
//! one line of values per frame, in hierarchy order
//! ```
//!
//! Line endings may be `\n` or `\r\n`; tokens are separated by any whitespace, so braces may share a
//! line with other tokens. A joint name is the rest of its `ROOT`/`JOINT` line (names with spaces
//! are kept). An `End Site` becomes a joint without channels named after its parent,
//! `PARENT.end` (`PARENT.end2`, ... for a second one), so joint maps can name it (the toes of many
//! skeletons are the end sites of their feet).
//!
//! Every malformed file is an [`m2dm_core::Error::Parse`] naming the file and the line: a missing `MOTION`
//! section, a frame line with the wrong number of values, a value that is not a number or not
//! finite, fewer (or more) frame lines than `Frames:` declares, no frames, a `Frame Time` that
//! is not positive.
//!
//! # Limits
//!
//! So that no file can make the importer run out of stack, memory or time, a file may hold at most
//! [`MAX_JOINTS`] joints (end sites included) nested at most [`MAX_DEPTH`] deep, and a clip may last at most
//! [`MAX_DURATION_S`] seconds (`(Frames − 1) · Frame Time`); beyond them the file is refused with the line at fault.
//! Memory for the frames is reserved for what the file holds, never for what `Frames:` claims.
//!
//! # Forward kinematics
//!
//! A joint's local transform is its translation, then its rotation channels multiplied in the
//! order listed: `CHANNELS 3 Zrotation Xrotation Yrotation` is `R = Rz·Rx·Ry`, angles in degrees,
//! right-handed (the BVH convention, also what [`crate::export::bvh`] writes). The translation is
//! the `OFFSET`, with each position channel replacing the offset component it names (so the
//! root's `Xposition Yposition Zposition` are its position in the file's axes, whatever its
//! offset; a joint with position channels moves by them). Global transforms chain from the root.
//!
//! Poses between frames ([`Bvh::pose_at`]) interpolate each joint's local rotation by slerp and its
//! translation linearly, then run the kinematics, so bone lengths stay exact at any frame rate.

use std::path::{Path, PathBuf};

use m2dm_core::quat::{self, Quat, Vec3};

use super::{Error, Result};

/// Most joints (end sites included) a BVH file may declare; skeletons with fingers and face have a few hundred.
pub const MAX_JOINTS: usize = 4096;
/// Deepest nesting of joints a BVH file may have (a human chain is about 10 deep).
pub const MAX_DEPTH: usize = 256;
/// Longest clip, in seconds, that is imported (an hour: 72 000 frames at 20 fps).
pub const MAX_DURATION_S: f64 = 3600.0;

/// A channel of a BVH joint.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Channel {
    /// `Xposition`, `Yposition`, `Zposition`: axis 0, 1, 2.
    Position(usize),
    /// `Xrotation`, `Yrotation`, `Zrotation` (degrees): axis 0, 1, 2.
    Rotation(usize),
}

impl Channel {
    /// The channel of a BVH channel name (case-insensitive), e.g. `Zrotation`.
    pub fn parse(name: &str) -> Option<Channel> {
        let lower = name.to_ascii_lowercase();
        let axis = match lower.as_bytes().first()? {
            b'x' => 0,
            b'y' => 1,
            b'z' => 2,
            _ => return None,
        };
        match &lower[1..] {
            "position" => Some(Channel::Position(axis)),
            "rotation" => Some(Channel::Rotation(axis)),
            _ => None,
        }
    }

    /// The BVH name of the channel.
    pub fn name(self) -> String {
        let (axis, kind) = match self {
            Channel::Position(a) => (a, "position"),
            Channel::Rotation(a) => (a, "rotation"),
        };
        format!("{}{kind}", ["X", "Y", "Z"][axis])
    }
}

/// One joint of a BVH hierarchy (an `End Site` is a joint without channels).
#[derive(Clone, Debug, PartialEq)]
pub struct Joint {
    /// The name: as in the file, or `PARENT.end` for an end site.
    pub name: String,
    /// The parent joint, `None` for the root.
    pub parent: Option<usize>,
    /// Offset from the parent in the file's units and axes.
    pub offset: Vec3,
    /// The channels, in file order.
    pub channels: Vec<Channel>,
    /// Index of the first channel in a frame's values.
    pub first_channel: usize,
    /// Whether this is an `End Site`.
    pub end_site: bool,
    /// The 1-based line of its `ROOT`/`JOINT`/`End Site` keyword.
    pub line: usize,
}

/// A parsed BVH file: the hierarchy and the motion.
#[derive(Clone, Debug, PartialEq)]
pub struct Bvh {
    /// The file it was read from (used in error messages).
    pub path: PathBuf,
    /// Joints in file (depth-first) order: parents come before their children.
    pub joints: Vec<Joint>,
    /// Seconds per frame.
    pub frame_time: f64,
    /// Values per frame (the sum of all joints' channels).
    pub channels: usize,
    /// `frames · channels` values, frame-major, as in the file (degrees for rotations).
    pub values: Vec<f64>,
}

/// The global pose of every joint of a [`Bvh`] in one frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Pose {
    /// Joint positions, file units and axes.
    pub positions: Vec<Vec3>,
    /// Global joint rotations (a joint's rotation turns its children's offsets).
    pub rotations: Vec<Quat>,
}

/// A token of the hierarchy with its 1-based line.
struct Tokens<'a> {
    path: &'a Path,
    items: Vec<(&'a str, usize)>,
    pos: usize,
    /// Line of the last token, for "the file ends here" errors.
    last_line: usize,
}

impl<'a> Tokens<'a> {
    fn err(&self, line: usize, problem: impl Into<String>) -> Error {
        m2dm_core::Error::Parse { path: self.path.to_path_buf(), line, problem: problem.into() }.into()
    }

    fn next(&mut self, what: &str) -> Result<(&'a str, usize)> {
        let t = self.items.get(self.pos).copied();
        self.pos += 1;
        t.ok_or_else(|| self.err(self.last_line, format!("the hierarchy ends where {what} was expected")))
    }

    fn expect(&mut self, want: &str) -> Result<usize> {
        let (t, line) = self.next(&format!("`{want}`"))?;
        if t.eq_ignore_ascii_case(want) {
            Ok(line)
        } else {
            Err(self.err(line, format!("expected `{want}`, found `{t}`")))
        }
    }

    fn number(&mut self, what: &str) -> Result<f64> {
        let (t, line) = self.next(what)?;
        parse_number(t).ok_or_else(|| self.err(line, format!("{what}: `{t}` is not a finite number")))
    }

    fn vec3(&mut self, what: &str) -> Result<Vec3> {
        Ok([self.number(what)?, self.number(what)?, self.number(what)?])
    }

    /// The rest of line `line` from the current token, up to a `{`, joined by spaces.
    fn rest_of_line(&mut self, line: usize) -> String {
        let mut words = Vec::new();
        while let Some(&(t, l)) = self.items.get(self.pos) {
            if l != line || t == "{" {
                break;
            }
            words.push(t);
            self.pos += 1;
        }
        words.join(" ")
    }
}

fn parse_number(t: &str) -> Option<f64> {
    t.parse::<f64>().ok().filter(|v| v.is_finite())
}

impl Bvh {
    /// Read and parse a BVH file.
    ///
    /// # Errors
    /// [`m2dm_core::Error::Read`] if the file cannot be read, [`m2dm_core::Error::Parse`] (file and line) if it is
    /// malformed.
    pub fn read(path: &Path) -> Result<Bvh> {
        let bytes =
            std::fs::read(path).map_err(|source| m2dm_core::Error::Read { path: path.to_path_buf(), source })?;
        let text = String::from_utf8_lossy(&bytes);
        Bvh::parse(&text, path)
    }

    /// Parse BVH text; `path` names the file in errors.
    ///
    /// # Errors
    /// [`m2dm_core::Error::Parse`] with the line at fault (see the [module documentation](self)).
    pub fn parse(text: &str, path: &Path) -> Result<Bvh> {
        let lines: Vec<&str> = text.lines().collect();
        let err = |line: usize, problem: String| m2dm_core::Error::Parse { path: path.to_path_buf(), line, problem };
        let motion_line = lines.iter().position(|l| l.trim().eq_ignore_ascii_case("MOTION")).ok_or_else(|| {
            err(lines.len().max(1), "no MOTION section: the file has a hierarchy but no motion".into())
        })?;
        let items: Vec<(&str, usize)> = lines[..motion_line]
            .iter()
            .enumerate()
            .flat_map(|(i, l)| l.split_whitespace().map(move |t| (t, i + 1)))
            .collect();
        let last_line = items.last().map_or(1, |t| t.1);
        let mut tokens = Tokens { path, items, pos: 0, last_line };
        tokens.expect("HIERARCHY")?;
        let (root, line) = tokens.next("`ROOT`")?;
        if !root.eq_ignore_ascii_case("ROOT") {
            return Err(err(line, format!("expected `ROOT`, found `{root}`")).into());
        }
        let mut joints = Vec::new();
        let mut channels = 0;
        parse_hierarchy(&mut tokens, line, &mut joints, &mut channels)?;
        if let Some(&(t, line)) = tokens.items.get(tokens.pos) {
            let problem = if t.eq_ignore_ascii_case("ROOT") {
                "a second ROOT: only files with one root are supported".to_owned()
            } else {
                format!("unexpected `{t}` after the root joint's closing brace")
            };
            return Err(err(line, problem).into());
        }
        if channels == 0 {
            return Err(err(1, "the hierarchy declares no channels, so there is no motion".into()).into());
        }

        // Motion section: `Frames:` and `Frame Time:`, then one line per frame.
        let mut rest = lines.iter().enumerate().skip(motion_line + 1).filter(|(_, l)| !l.trim().is_empty());
        let header = |rest: &mut dyn Iterator<Item = (usize, &&str)>, key: &str| -> Result<(String, usize)> {
            let (i, l) =
                rest.next().ok_or_else(|| err(lines.len(), format!("truncated: the file ends before `{key}`")))?;
            let t = l.trim();
            // Bytes, not a `str` slice: the key's length need not fall on a character boundary of the line.
            match t.get(..key.len()) {
                Some(head) if head.eq_ignore_ascii_case(key) => Ok((t[key.len()..].trim().to_owned(), i + 1)),
                _ => Err(err(i + 1, format!("expected `{key} ...`, found `{t}`")).into()),
            }
        };
        let (frames_text, frames_line) = header(&mut rest, "Frames:")?;
        let frames: usize = frames_text
            .parse()
            .map_err(|_| err(frames_line, format!("`Frames: {frames_text}` is not a whole number of frames")))?;
        if frames == 0 {
            return Err(err(frames_line, "the file has no frames (`Frames: 0`)".into()).into());
        }
        let (time_text, time_line) = header(&mut rest, "Frame Time:")?;
        let frame_time = parse_number(&time_text)
            .filter(|t| *t > 0.0)
            .ok_or_else(|| err(time_line, format!("`Frame Time: {time_text}` is not a positive number of seconds")))?;
        // Reserve for the frame lines the file holds, not for what `Frames:` claims.
        let held = lines.len().saturating_sub(motion_line);
        let mut values = Vec::with_capacity(frames.min(held).saturating_mul(channels));
        let mut found = 0usize;
        let mut last = time_line;
        for (i, l) in rest {
            let line = i + 1;
            found += 1;
            if found > frames {
                return Err(err(
                    line,
                    format!("more frame lines than the {frames} that `Frames:` (line {frames_line}) declares"),
                )
                .into());
            }
            let start = values.len();
            for (k, t) in l.split_whitespace().enumerate() {
                match t.parse::<f64>() {
                    Ok(v) if v.is_finite() => values.push(v),
                    _ => {
                        let what = channel_name(&joints, k).unwrap_or_else(|| format!("value {}", k + 1));
                        let problem = if t.parse::<f64>().is_ok() { "is not finite" } else { "is not a number" };
                        return Err(err(line, format!("frame {found}, {what}: `{t}` {problem}")).into());
                    }
                }
            }
            let n = values.len() - start;
            if n != channels {
                return Err(err(
                    line,
                    format!("frame {found} has {n} values, but the hierarchy declares {channels} channels"),
                )
                .into());
            }
            last = line;
        }
        if found < frames {
            return Err(err(
                last,
                format!(
                    "truncated: `Frames:` (line {frames_line}) declares {frames} frames, but the file ends after {found}"
                ),
            ).into());
        }
        // Checked once the frames are known to be there, so a false `Frames:` is reported as what it is.
        let duration = (frames - 1) as f64 * frame_time;
        if duration > MAX_DURATION_S {
            return Err(err(
                time_line,
                format!(
                    "{frames} frames of {frame_time} s last {duration:.0} s; m2dm imports clips of at most \
                     {MAX_DURATION_S} s (is `Frame Time` in seconds?)"
                ),
            )
            .into());
        }

        Ok(Bvh { path: path.to_path_buf(), joints, frame_time, channels, values })
    }

    /// Number of frames.
    pub fn frames(&self) -> usize {
        self.values.len() / self.channels.max(1)
    }

    /// Frames per second (`1 / Frame Time`).
    pub fn fps(&self) -> f64 {
        1.0 / self.frame_time
    }

    /// Seconds from the first frame to the last, `(frames − 1) · frame_time`.
    pub fn duration(&self) -> f64 {
        self.frames().saturating_sub(1) as f64 * self.frame_time
    }

    /// Index of the joint (or end site, `PARENT.end`) called `name`, matched exactly, else ignoring case.
    pub fn joint(&self, name: &str) -> Option<usize> {
        self.joints
            .iter()
            .position(|j| j.name == name)
            .or_else(|| self.joints.iter().position(|j| j.name.eq_ignore_ascii_case(name)))
    }

    /// Names of the joints that are not end sites, in file order.
    pub fn joint_names(&self) -> Vec<&str> {
        self.joints.iter().filter(|j| !j.end_site).map(|j| j.name.as_str()).collect()
    }

    /// Values of frame `t`.
    pub fn frame(&self, t: usize) -> &[f64] {
        &self.values[t * self.channels..(t + 1) * self.channels]
    }

    /// Local rotation and translation of every joint in frame `t`.
    pub fn local(&self, t: usize) -> (Vec<Quat>, Vec<Vec3>) {
        let values = self.frame(t);
        let mut rotations = Vec::with_capacity(self.joints.len());
        let mut translations = Vec::with_capacity(self.joints.len());
        for j in &self.joints {
            let mut q = quat::IDENTITY;
            let mut p = j.offset;
            for (k, c) in j.channels.iter().enumerate() {
                let v = values[j.first_channel + k];
                match *c {
                    Channel::Position(a) => p[a] = v,
                    Channel::Rotation(a) => {
                        let mut axis = [0.0; 3];
                        axis[a] = 1.0;
                        q = quat::qmul(q, quat::from_axis_angle(axis, v.to_radians()));
                    }
                }
            }
            rotations.push(q);
            translations.push(p);
        }
        (rotations, translations)
    }

    /// Global pose from local rotations and translations.
    pub fn forward(&self, local_rotations: &[Quat], translations: &[Vec3]) -> Pose {
        let n = self.joints.len();
        let mut positions = vec![[0.0; 3]; n];
        let mut rotations = vec![quat::IDENTITY; n];
        for (i, j) in self.joints.iter().enumerate() {
            match j.parent {
                None => {
                    positions[i] = translations[i];
                    rotations[i] = local_rotations[i];
                }
                Some(p) => {
                    positions[i] = quat::add(positions[p], quat::qrot(rotations[p], translations[i]));
                    rotations[i] = quat::qnormalize(quat::qmul(rotations[p], local_rotations[i]));
                }
            }
        }
        Pose { positions, rotations }
    }

    /// The global pose of frame `t`.
    pub fn pose(&self, t: usize) -> Pose {
        let (r, p) = self.local(t);
        self.forward(&r, &p)
    }

    /// The rest pose: offsets only, no channels applied.
    pub fn rest_pose(&self) -> Pose {
        let n = self.joints.len();
        let offsets: Vec<Vec3> = self.joints.iter().map(|j| j.offset).collect();
        self.forward(&vec![quat::IDENTITY; n], &offsets)
    }

    /// The global pose at `time` seconds after the first frame (clamped to the clip): local
    /// rotations slerped and translations interpolated linearly between the two nearest frames.
    pub fn pose_at(&self, time: f64) -> Pose {
        let last = self.frames().saturating_sub(1);
        let s = (time / self.frame_time).clamp(0.0, last as f64);
        // A time on a source frame (up to rounding) is that frame.
        let s = if (s - s.round()).abs() < 1e-6 { s.round() } else { s };
        let i = (s.floor() as usize).min(last);
        let a = s - i as f64;
        if i == last || a < 1e-9 {
            return self.pose(i);
        }
        let (r0, p0) = self.local(i);
        let (r1, p1) = self.local(i + 1);
        let r: Vec<Quat> = r0.iter().zip(&r1).map(|(q0, q1)| slerp(*q0, *q1, a)).collect();
        let p: Vec<Vec3> =
            p0.iter().zip(&p1).map(|(x, y)| quat::add(quat::scale(*x, 1.0 - a), quat::scale(*y, a))).collect();
        self.forward(&r, &p)
    }

    /// The poses resampled to `fps`: [`resampled_frames`] frames at `k / fps` seconds.
    pub fn resample(&self, fps: f64) -> Vec<Pose> {
        (0..resampled_frames(self.frames(), self.frame_time, fps)).map(|k| self.pose_at(k as f64 / fps)).collect()
    }
}

/// Frames of a clip of `frames` frames `frame_time` apart resampled to `fps`: the frames at
/// `0, 1/fps, 2/fps, ...` up to the last source frame, `floor((frames − 1) · frame_time · fps) + 1`
/// (a tolerance of 1e-6 frame absorbs rounding in `Frame Time`, so 20 fps stays 20 fps).
pub fn resampled_frames(frames: usize, frame_time: f64, fps: f64) -> usize {
    if frames == 0 {
        return 0;
    }
    ((frames - 1) as f64 * frame_time * fps + 1e-6).floor() as usize + 1
}

/// Spherical linear interpolation of unit quaternions, along the shorter arc.
pub fn slerp(q0: Quat, q1: Quat, a: f64) -> Quat {
    let mut d = q0.iter().zip(&q1).map(|(x, y)| x * y).sum::<f64>();
    let q1 = if d < 0.0 {
        d = -d;
        q1.map(|v| -v)
    } else {
        q1
    };
    if d > 0.9995 {
        let q: Vec<f64> = q0.iter().zip(&q1).map(|(x, y)| x + a * (y - x)).collect();
        return quat::qnormalize([q[0], q[1], q[2], q[3]]);
    }
    let theta = d.clamp(-1.0, 1.0).acos();
    let (w0, w1) = (((1.0 - a) * theta).sin() / theta.sin(), (a * theta).sin() / theta.sin());
    quat::qnormalize([0, 1, 2, 3].map(|k| w0 * q0[k] + w1 * q1[k]))
}

/// `joint.Channel` of the `k`-th value of a frame.
fn channel_name(joints: &[Joint], k: usize) -> Option<String> {
    joints.iter().find_map(|j| {
        (k >= j.first_channel && k < j.first_channel + j.channels.len())
            .then(|| format!("channel {} ({} {})", k + 1, j.name, j.channels[k - j.first_channel].name()))
    })
}

/// Parse the hierarchy from the root joint (its `ROOT` keyword on `line`) to its closing brace: for each joint its
/// name, `{`, `OFFSET`, `CHANNELS`, children and end sites, `}`.
///
/// The walk keeps the open joints on a stack of its own instead of recursing, so no nesting can overflow the
/// program's stack; [`MAX_DEPTH`] and [`MAX_JOINTS`] bound the hierarchy.
fn parse_hierarchy(tokens: &mut Tokens<'_>, line: usize, joints: &mut Vec<Joint>, channels: &mut usize) -> Result<()> {
    let mut names = std::collections::HashMap::new();
    // The open joints, innermost last, each with its count of end sites so far.
    let mut open: Vec<(usize, usize)> = Vec::new();
    open_joint(tokens, line, None, &mut open, joints, &mut names, channels)?;
    while let Some(&(me, _)) = open.last() {
        let (t, l) = tokens.next("`}`")?;
        match t.to_ascii_uppercase().as_str() {
            "CHANNELS" => {
                if !joints[me].channels.is_empty() {
                    return Err(tokens.err(l, format!("joint `{}` has a second CHANNELS line", joints[me].name)));
                }
                let (n, nl) = tokens.next("the channel count")?;
                let n: usize = n.parse().map_err(|_| tokens.err(nl, format!("channel count `{n}` is not a number")))?;
                for _ in 0..n {
                    let (c, cl) = tokens.next("a channel name")?;
                    let channel = Channel::parse(c).ok_or_else(|| {
                        tokens.err(
                            cl,
                            format!("`{c}` is not a channel (Xposition .. Zrotation); CHANNELS {n} lists fewer names?"),
                        )
                    })?;
                    if joints[me].channels.contains(&channel) {
                        return Err(tokens.err(cl, format!("channel {c} is listed twice for `{}`", joints[me].name)));
                    }
                    joints[me].channels.push(channel);
                }
                *channels += n;
            }
            "JOINT" => open_joint(tokens, l, Some(me), &mut open, joints, &mut names, channels)?,
            "END" => {
                tokens.expect("Site")?;
                tokens.expect("{")?;
                tokens.expect("OFFSET")?;
                let parent_name = joints[me].name.clone();
                let offset = tokens.vec3(&format!("OFFSET of the end site of `{parent_name}`"))?;
                tokens.expect("}")?;
                if joints.len() >= MAX_JOINTS {
                    return Err(tokens.err(l, format!("more than {MAX_JOINTS} joints")));
                }
                let end_sites = match open.last_mut() {
                    Some((_, n)) => {
                        *n += 1;
                        *n
                    }
                    None => 1,
                };
                let suffix = if end_sites == 1 { String::new() } else { end_sites.to_string() };
                let name = format!("{parent_name}.end{suffix}");
                names.entry(name.clone()).or_insert(l);
                joints.push(Joint {
                    name,
                    parent: Some(me),
                    offset,
                    channels: Vec::new(),
                    first_channel: *channels,
                    end_site: true,
                    line: l,
                });
            }
            "}" => {
                open.pop();
            }
            _ => return Err(tokens.err(l, format!("unexpected `{t}` in joint `{}`", joints[me].name))),
        }
    }
    Ok(())
}

/// Read a joint's header after its `ROOT`/`JOINT` keyword on `line` (name, `{`, `OFFSET`) and open it.
fn open_joint(
    tokens: &mut Tokens<'_>,
    line: usize,
    parent: Option<usize>,
    open: &mut Vec<(usize, usize)>,
    joints: &mut Vec<Joint>,
    names: &mut std::collections::HashMap<String, usize>,
    channels: &mut usize,
) -> Result<()> {
    if open.len() >= MAX_DEPTH {
        return Err(tokens.err(line, format!("joints are nested more than {MAX_DEPTH} deep")));
    }
    if joints.len() >= MAX_JOINTS {
        return Err(tokens.err(line, format!("more than {MAX_JOINTS} joints")));
    }
    let name = tokens.rest_of_line(line);
    if name.is_empty() {
        return Err(tokens.err(line, "a joint without a name"));
    }
    if let Some(first) = names.get(&name) {
        return Err(tokens.err(line, format!("joint `{name}` is defined twice (first on line {first})")));
    }
    names.insert(name.clone(), line);
    tokens.expect("{")?;
    tokens.expect("OFFSET")?;
    let offset = tokens.vec3(&format!("OFFSET of joint `{name}`"))?;
    open.push((joints.len(), 0));
    joints.push(Joint { name, parent, offset, channels: Vec::new(), first_channel: *channels, end_site: false, line });
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const SMALL: &str = "HIERARCHY\r\nROOT Hips\r\n{\r\n  OFFSET 0 0 0\r\n  CHANNELS 6 Xposition Yposition Zposition \
                         Yrotation Xrotation Zrotation\r\n  JOINT Leg\r\n  {\r\n    OFFSET 0 -10 0\r\n    CHANNELS 3 \
                         Xrotation Zrotation Yrotation\r\n    End Site\r\n    {\r\n      OFFSET 0 0 5\r\n    }\r\n  \
                         }\r\n}\r\nMOTION\r\nFrames: 2\r\nFrame Time: 0.5\r\n1 2 3 0 0 0 90 0 0\r\n1 2 3 90 0 0 0 0 0\r\n";

    fn parse(text: &str) -> Result<Bvh> {
        Bvh::parse(text, Path::new("t.bvh"))
    }

    fn close(a: Vec3, b: Vec3) -> bool {
        (0..3).all(|k| (a[k] - b[k]).abs() < 1e-9)
    }

    #[test]
    fn parses_hierarchy_channels_and_end_sites_with_crlf() {
        let b = parse(SMALL).unwrap();
        assert_eq!(b.joints.len(), 3);
        assert_eq!(b.joints[2].name, "Leg.end");
        assert!(b.joints[2].end_site);
        assert_eq!(b.joint_names(), ["Hips", "Leg"]);
        assert_eq!(b.channels, 9);
        assert_eq!(b.frames(), 2);
        assert_eq!(b.joints[1].channels, [Channel::Rotation(0), Channel::Rotation(2), Channel::Rotation(1)]);
        assert_eq!(b.joints[1].first_channel, 6);
        assert!((b.fps() - 2.0).abs() < 1e-12);
    }

    #[test]
    fn forward_kinematics_follows_the_channel_order() {
        let b = parse(SMALL).unwrap();
        // Frame 0: the leg turns 90° about X: its end site (0, 0, 5) goes to (0, -5, 0).
        let p = b.pose(0);
        assert!(close(p.positions[0], [1.0, 2.0, 3.0]));
        assert!(close(p.positions[1], [1.0, -8.0, 3.0]));
        assert!(close(p.positions[2], [1.0, -13.0, 3.0]), "{:?}", p.positions[2]);
        // Frame 1: the root turns 90° about Y: (0, 0, 5) goes to (5, 0, 0).
        let p = b.pose(1);
        assert!(close(p.positions[2], [6.0, -8.0, 3.0]), "{:?}", p.positions[2]);
        // Halfway, the slerp keeps the bone length.
        let p = b.pose_at(0.25);
        let d = quat::norm(quat::sub(p.positions[2], p.positions[1]));
        assert!((d - 5.0).abs() < 1e-9, "{d}");
    }

    #[test]
    fn rotation_order_matters() {
        // `Xrotation Zrotation Yrotation` = 90 0 90 is Rx(90)·Ry(90): Ry turns +Z to +X, which Rx
        // keeps (the other order would give -Y).
        let text = SMALL.replace("1 2 3 0 0 0 90 0 0", "0 0 0 0 0 0 90 0 90");
        let b = parse(&text).unwrap();
        let end = quat::sub(b.pose(0).positions[2], b.pose(0).positions[1]);
        assert!(close(end, [5.0, 0.0, 0.0]), "{end:?}");
    }

    #[test]
    fn resampling_counts_frames_over_the_duration() {
        assert_eq!(resampled_frames(592, 0.00833333, 20.0), 99);
        assert_eq!(resampled_frames(455, 0.033333, 20.0), 303);
        assert_eq!(resampled_frames(170, 0.05, 20.0), 170);
        assert_eq!(resampled_frames(1, 0.05, 20.0), 1);
    }

    #[test]
    fn errors_name_the_line() {
        let cases = [
            (SMALL.replace("1 2 3 90 0 0 0 0 0", "1 2 3 90 0 0 0 0"), 20, "frame 2 has 8 values"),
            (SMALL.replace("1 2 3 90 0 0 0 0 0", "1 2 3 90 0 x 0 0 0"), 20, "Hips Zrotation"),
            (SMALL.replace("1 2 3 90 0 0 0 0 0", "1 2 3 90 0 nan 0 0 0"), 20, "not finite"),
            (SMALL.replace("1 2 3 90 0 0 0 0 0\r\n", ""), 19, "truncated"),
            (SMALL.replace("Frames: 2", "Frames: 0"), 17, "no frames"),
            (SMALL.replace("Frame Time: 0.5", "Frame Time: 0"), 18, "Frame Time"),
            (SMALL.replace("MOTION", "MOTON"), 20, "no MOTION"),
            (SMALL.replace("OFFSET 0 -10 0", "OFFSET 0 -1O 0"), 8, "not a finite number"),
            (SMALL.replace("Zrotation Yrotation", "Zrotation Yrotaton"), 9, "not a channel"),
            (SMALL.replace("Frames: 2", "Frames: 1"), 20, "more frame lines"),
            // A multi-byte character across the key's length (found by tests/fuzz.rs): an error, not a panic.
            (SMALL.replace("Frame Time: 0.5", "Frame Tim\u{fffd}: 0.5"), 18, "expected `Frame Time: ...`"),
            (SMALL.replace("Frames: 2", "Frame\u{e9}: 2"), 17, "expected `Frames: ...`"),
        ];
        for (text, line, needle) in cases {
            let e = parse(&text).unwrap_err();
            let msg = e.to_string();
            assert!(msg.starts_with(&format!("t.bvh:{line}: ")), "{msg}");
            assert!(msg.contains(needle), "{msg}");
        }
    }

    #[test]
    fn hostile_headers_are_refused_before_any_large_allocation_or_deep_recursion() {
        // 100 000 nested joints: refused at the first joint past the limit, without overflowing the stack.
        let mut deep = String::from("HIERARCHY\nROOT J0\n{\nOFFSET 0 0 0\nCHANNELS 3 Xrotation Yrotation Zrotation\n");
        for i in 1..100_000 {
            deep.push_str(&format!("JOINT J{i}\n{{\nOFFSET 0 1 0\n"));
        }
        deep.push_str("MOTION\nFrames: 1\nFrame Time: 0.05\n0 0 0\n");
        let msg = parse(&deep).unwrap_err().to_string();
        let line = 6 + 3 * (MAX_DEPTH - 1);
        assert!(msg.starts_with(&format!("t.bvh:{line}: ")) && msg.contains("nested more than"), "{msg}");

        // `Frames:` far beyond what the file holds: the truncation is reported, nothing huge is reserved.
        let msg = parse(&SMALL.replace("Frames: 2", "Frames: 1000000000")).unwrap_err().to_string();
        assert!(msg.contains("truncated") && msg.contains("1000000000"), "{msg}");

        // A Frame Time in milliseconds would resample to millions of frames.
        let long = SMALL.replace("Frame Time: 0.5", "Frame Time: 4000");
        let msg = parse(&long).unwrap_err().to_string();
        assert!(msg.starts_with("t.bvh:18: ") && msg.contains("at most 3600 s"), "{msg}");

        // More joints than any skeleton has, side by side (no depth), each a few bytes.
        let mut wide = String::from("HIERARCHY\nROOT R\n{\nOFFSET 0 0 0\nCHANNELS 3 Xrotation Yrotation Zrotation\n");
        for i in 0..MAX_JOINTS + 10 {
            wide.push_str(&format!("JOINT W{i}\n{{\nOFFSET 0 1 0\n}}\n"));
        }
        wide.push_str("}\nMOTION\nFrames: 1\nFrame Time: 0.05\n0 0 0\n");
        let msg = parse(&wide).unwrap_err().to_string();
        assert!(msg.contains(&format!("more than {MAX_JOINTS} joints")), "{msg}");
    }
}
