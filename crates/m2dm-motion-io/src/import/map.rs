//! Joint maps: which BVH joint is which of the 22 t2m joints, and the file's units and axes.
//!
//! # Built-in maps
//!
//! Chosen by the joint names of the file (the first map whose joints all exist):
//! - `t2m` — the t2m skeleton that `m2dm motion bvh` writes ([`crate::export::bvh`]): joints
//!   named after [`Skeleton::names`] (`Pelvis`, `L_Hip`, ...), the leaves as end sites
//!   (`L_Ankle.end` is `L_Foot`, `Neck.end` is `Head`, `L_Elbow.end` is `L_Wrist`), the zero-offset
//!   branch joints (`Pelvis_L_Hip`, ...) unused.
//! - `mixamo-m2dm` — the same skeleton under Mixamo's names, as `m2dm motion bvh --rig mixamo` writes it
//!   ([`crate::export::names`]: `mixamorig:Hips`, `mixamorig:LeftUpLeg`, ..., the leaves as end sites).
//! - `mixamo` — Mixamo's rig (`mixamorig:Hips`, `mixamorig:Spine`/`Spine1`/`Spine2`, `mixamorig:LeftUpLeg`,
//!   `LeftLeg`, `LeftFoot`, `LeftToeBase`, `LeftShoulder`, `LeftArm`, `LeftForeArm`, `LeftHand`, `Neck`,
//!   `Head`; the fingers and the head-top end unused).
//! - `cmu-poser` — the Poser/DAZ skeleton of cgspeed's CMU conversions (`hip`, `abdomen`, `chest`,
//!   `neck`, `head`, `rCollar`, `rShldr`, `rForeArm`, `rHand`, `rThigh`, `rShin`, `rFoot`, toes at
//!   `rFoot.end`; `rButtock` and the fingers unused).
//! - `mocapbank` — the simple skeleton of Mocapbank's files (`Hips`, `Chest`, `Chest2`, `Neck`,
//!   `Head`, `LeftCollar`, `LeftShoulder`, `LeftElbow`, `LeftWrist`, `LeftHip`, `LeftKnee`,
//!   `LeftAnkle`, toes at `LeftAnkle.end`).
//!
//! # Map files
//!
//! ```toml
//! name = "my rig"        # optional, for messages
//! units = "cm"           # "m", "cm" or "inch"; optional (see below)
//! up = "y"               # the file's up axis: "y" (default) or "z" (also "-y", "-z")
//! forward = "z"          # the way the rest pose faces: default "z" when Y is up, "-y" when Z is up
//!
//! [joints]               # t2m joint = BVH joint; t2m names as in Skeleton::t2m() or as m2dm's BVH writes them
//! pelvis = "hip"
//! left_hip = "lThigh"    # or L_Hip = "lThigh"
//! left_foot = "lFoot.end"  # an end site is PARENT.end
//! ...
//! ```
//!
//! Required: pelvis, both hips, knees, ankles, shoulders, elbows, wrists and the head. Every other
//! t2m joint may be left out, and is then filled in:
//! - **Spine, neck and collars** (spine1, spine2, spine3, neck, collars): on the straight line
//!   between the nearest given joints before and after it along its t2m chain
//!   (pelvis → spine1 → spine2 → spine3 → neck → head; spine3 → collar → shoulder), at the fraction
//!   of the t2m target bone lengths (spine2 between spine1 and spine3 sits at 0.71 of the way).
//! - **Toes** (left_foot, right_foot): the ankle plus a fixed offset carried by the ankle joint's
//!   rotation: [`TOE_FORWARD`] (0.13 m) along the rest pose's facing direction and [`TOE_DOWN`]
//!   (0.06 m) down, about the t2m foot length (0.143 m). The facing direction is that of the rest
//!   pose's hips, `(left hip − right hip) × up`.
//!
//! # Units and axes
//!
//! Positions are converted to metres with Y up and the rest pose facing +Z (t2m's axes, left at
//! +X). Without `units`, a file whose rest-pose leg (hip to knee to ankle) is shorter than 5 units
//! is taken to be in metres, otherwise in centimetres (set `units = "inch"` for inches). The
//! features do not depend on either: HumanML3D's `process_file` scales the root by the leg length
//! and turns frame 0 to face +Z. They matter for the mapped joints
//! ([`super::Imported::mapped`]).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use m2dm_core::Skeleton;
use m2dm_core::quat::{self, Vec3};
use serde::Deserialize;

use super::bvh::{Bvh, Pose};
use super::{Error, Result};
use crate::export::bvh::bvh_joint_name;
use crate::export::names::MIXAMO;

/// Forward length of a filled-in toe, metres, in the ankle's rest frame.
pub const TOE_FORWARD: f64 = 0.13;
/// Downward length of a filled-in toe, metres, in the ankle's rest frame.
pub const TOE_DOWN: f64 = 0.06;

/// t2m joints (by index) a map must give.
pub const REQUIRED: [usize; 14] = [0, 1, 2, 4, 5, 7, 8, 15, 16, 17, 18, 19, 20, 21];

const T2M: &[(&str, &str)] = &[
    ("pelvis", "Pelvis"),
    ("left_hip", "L_Hip"),
    ("right_hip", "R_Hip"),
    ("spine1", "Spine1"),
    ("left_knee", "L_Knee"),
    ("right_knee", "R_Knee"),
    ("spine2", "Spine2"),
    ("left_ankle", "L_Ankle"),
    ("right_ankle", "R_Ankle"),
    ("spine3", "Spine3"),
    ("left_foot", "L_Ankle.end"),
    ("right_foot", "R_Ankle.end"),
    ("neck", "Neck"),
    ("left_collar", "L_Collar"),
    ("right_collar", "R_Collar"),
    ("head", "Neck.end"),
    ("left_shoulder", "L_Shoulder"),
    ("right_shoulder", "R_Shoulder"),
    ("left_elbow", "L_Elbow"),
    ("right_elbow", "R_Elbow"),
    ("left_wrist", "L_Elbow.end"),
    ("right_wrist", "R_Elbow.end"),
];

const CMU_POSER: &[(&str, &str)] = &[
    ("pelvis", "hip"),
    ("left_hip", "lThigh"),
    ("right_hip", "rThigh"),
    ("spine1", "abdomen"),
    ("left_knee", "lShin"),
    ("right_knee", "rShin"),
    ("left_ankle", "lFoot"),
    ("right_ankle", "rFoot"),
    ("spine3", "chest"),
    ("left_foot", "lFoot.end"),
    ("right_foot", "rFoot.end"),
    ("neck", "neck"),
    ("left_collar", "lCollar"),
    ("right_collar", "rCollar"),
    ("head", "head"),
    ("left_shoulder", "lShldr"),
    ("right_shoulder", "rShldr"),
    ("left_elbow", "lForeArm"),
    ("right_elbow", "rForeArm"),
    ("left_wrist", "lHand"),
    ("right_wrist", "rHand"),
];

const MOCAPBANK: &[(&str, &str)] = &[
    ("pelvis", "Hips"),
    ("left_hip", "LeftHip"),
    ("right_hip", "RightHip"),
    ("spine1", "Chest"),
    ("left_knee", "LeftKnee"),
    ("right_knee", "RightKnee"),
    ("left_ankle", "LeftAnkle"),
    ("right_ankle", "RightAnkle"),
    ("spine3", "Chest2"),
    ("left_foot", "LeftAnkle.end"),
    ("right_foot", "RightAnkle.end"),
    ("neck", "Neck"),
    ("left_collar", "LeftCollar"),
    ("right_collar", "RightCollar"),
    ("head", "Head"),
    ("left_shoulder", "LeftShoulder"),
    ("right_shoulder", "RightShoulder"),
    ("left_elbow", "LeftElbow"),
    ("right_elbow", "RightElbow"),
    ("left_wrist", "LeftWrist"),
    ("right_wrist", "RightWrist"),
];

/// Length unit of a BVH file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Units {
    /// Metres.
    Metres,
    /// Centimetres.
    Centimetres,
    /// Inches.
    Inches,
}

impl Units {
    /// File units per metre.
    pub fn per_metre(self) -> f64 {
        match self {
            Units::Metres => 1.0,
            Units::Centimetres => 100.0,
            Units::Inches => 1.0 / 0.0254,
        }
    }

    fn parse(s: &str) -> Option<Units> {
        match s.to_ascii_lowercase().as_str() {
            "m" | "metre" | "metres" | "meter" | "meters" => Some(Units::Metres),
            "cm" | "centimetre" | "centimetres" | "centimeter" | "centimeters" => Some(Units::Centimetres),
            "in" | "inch" | "inches" => Some(Units::Inches),
            _ => None,
        }
    }
}

/// A signed coordinate axis of the file.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Axis {
    /// 0 = X, 1 = Y, 2 = Z.
    pub index: usize,
    /// +1 or −1.
    pub sign: f64,
}

impl Axis {
    /// `x`, `-y`, `+z`, ... (case-insensitive).
    pub fn parse(s: &str) -> Option<Axis> {
        let s = s.trim().to_ascii_lowercase();
        let (sign, rest) = match s.strip_prefix('-') {
            Some(r) => (-1.0, r),
            None => (1.0, s.strip_prefix('+').unwrap_or(&s)),
        };
        let index = ["x", "y", "z"].iter().position(|a| *a == rest)?;
        Some(Axis { index, sign })
    }

    /// The unit vector.
    pub fn vector(self) -> Vec3 {
        let mut v = [0.0; 3];
        v[self.index] = self.sign;
        v
    }
}

/// A joint map: BVH joint names for t2m joints, and the file's units and axes.
#[derive(Clone, Debug, PartialEq)]
pub struct JointMap {
    /// A name for messages (`t2m`, `mixamo-m2dm`, `mixamo`, `cmu-poser`, `mocapbank`, or the map file's).
    pub name: String,
    /// The BVH joint of each t2m joint (index as in [`Skeleton::t2m`]); `None` is filled in.
    pub joints: Vec<Option<String>>,
    /// The file's unit; `None` guesses metres or centimetres from the leg length.
    pub units: Option<Units>,
    /// The file's up axis.
    pub up: Axis,
    /// The direction the rest pose faces, in the file's axes.
    pub forward: Axis,
}

/// The map file's contents, as written.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct MapFile {
    name: Option<String>,
    units: Option<String>,
    up: Option<String>,
    forward: Option<String>,
    joints: BTreeMap<String, String>,
}

/// The t2m joint a map key names: `left_hip` or `L_Hip`, any case.
fn t2m_index(key: &str) -> Option<usize> {
    let skel = Skeleton::t2m();
    skel.names.iter().position(|n| n.eq_ignore_ascii_case(key) || bvh_joint_name(n).eq_ignore_ascii_case(key))
}

const Y_UP: Axis = Axis { index: 1, sign: 1.0 };
const Z_FORWARD: Axis = Axis { index: 2, sign: 1.0 };

impl JointMap {
    fn builtin<'a>(name: &str, pairs: impl IntoIterator<Item = (&'a str, String)>) -> JointMap {
        let mut joints = vec![None; Skeleton::t2m().len()];
        for (t2m, bvh) in pairs {
            if let Some(i) = t2m_index(t2m) {
                joints[i] = Some(bvh);
            }
        }
        JointMap { name: name.to_owned(), joints, units: None, up: Y_UP, forward: Z_FORWARD }
    }

    /// The built-in maps, in the order they are tried: `t2m`, `mixamo-m2dm`, `mixamo`, `cmu-poser`, `mocapbank`.
    ///
    /// `mixamo` reads Mixamo's rig (`mixamorig:Hips`, ..., toes, head and hands as joints); `mixamo-m2dm` the
    /// BVH that `m2dm motion bvh --rig mixamo` writes, whose toes, head and wrists are end sites as in the t2m
    /// export.
    pub fn builtins() -> Vec<JointMap> {
        // Ours names a leaf as the end site of its parent, as the t2m map does.
        let ours = T2M.iter().map(|(t, bvh)| {
            let renamed = match bvh.strip_suffix(".end") {
                Some(parent) => t2m_index(parent).map(|p| format!("{}.end", MIXAMO[p])),
                None => t2m_index(t).map(|j| MIXAMO[j].to_owned()),
            };
            (*t, renamed.unwrap_or_default())
        });
        let mixamo = Skeleton::t2m().names.iter().zip(MIXAMO).map(|(t, m)| (*t, m.to_owned())).collect::<Vec<_>>();
        vec![
            JointMap::builtin("t2m", T2M.iter().map(|(t, b)| (*t, (*b).to_owned()))),
            JointMap::builtin("mixamo-m2dm", ours),
            JointMap::builtin("mixamo", mixamo),
            JointMap::builtin("cmu-poser", CMU_POSER.iter().map(|(t, b)| (*t, (*b).to_owned()))),
            JointMap::builtin("mocapbank", MOCAPBANK.iter().map(|(t, b)| (*t, (*b).to_owned()))),
        ]
    }

    /// Parse a map file's TOML (see the [module documentation](self)); `path` names it in errors.
    ///
    /// # Errors
    /// [`Error::MapFile`] for TOML that does not parse or has unknown keys, [`Error::Map`] for an
    /// unknown t2m joint, unit or axis, or a forward axis along the up axis.
    pub fn from_toml(text: &str, path: &Path) -> Result<JointMap> {
        let file: MapFile =
            toml::from_str(text).map_err(|source| Error::MapFile { path: path.to_path_buf(), source })?;
        let name = file.name.unwrap_or_else(|| path.display().to_string());
        let bad = |problem: String| Error::Map { map: path.display().to_string(), problem };
        let mut joints = vec![None; Skeleton::t2m().len()];
        for (key, bvh) in &file.joints {
            let i = t2m_index(key).ok_or_else(|| {
                bad(format!("`{key}` is not a t2m joint; the t2m joints are {}", Skeleton::t2m().names.join(", ")))
            })?;
            if joints[i].is_some() {
                return Err(bad(format!("t2m joint `{}` is given twice", Skeleton::t2m().names[i])));
            }
            joints[i] = Some(bvh.clone());
        }
        let units = match &file.units {
            None => None,
            Some(u) => {
                Some(Units::parse(u).ok_or_else(|| bad(format!("units `{u}`: expected \"m\", \"cm\" or \"inch\"")))?)
            }
        };
        let axis = |s: &str, what: &str| {
            Axis::parse(s)
                .ok_or_else(|| bad(format!("{what} `{s}`: expected an axis, \"x\", \"y\", \"z\", \"-x\", ...")))
        };
        let up = file.up.as_deref().map_or(Ok(Y_UP), |s| axis(s, "up"))?;
        let forward = match file.forward.as_deref() {
            Some(s) => axis(s, "forward")?,
            None if up.index == 2 => Axis { index: 1, sign: -1.0 },
            None => Z_FORWARD,
        };
        if forward.index == up.index {
            return Err(bad(format!("forward `{}` is along the up axis", file.forward.unwrap_or_default())));
        }
        Ok(JointMap { name, joints, units, up, forward })
    }

    /// Read a map file.
    ///
    /// # Errors
    /// [`m2dm_core::Error::Read`], and those of [`JointMap::from_toml`].
    pub fn read(path: &Path) -> Result<JointMap> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| m2dm_core::Error::Read { path: path.to_path_buf(), source })?;
        JointMap::from_toml(&text, path)
    }

    /// The first built-in map whose joints all exist in `bvh`.
    ///
    /// # Errors
    /// [`Error::UnknownSkeleton`], listing the file's joints and how to write a map.
    pub fn detect(bvh: &Bvh) -> Result<JointMap> {
        JointMap::builtins()
            .into_iter()
            .find(|m| m.joints.iter().flatten().all(|name| bvh.joint(name).is_some()))
            .ok_or_else(|| Error::UnknownSkeleton {
                path: bvh.path.clone(),
                joints: bvh.joint_names().join(", "),
                template: map_template(),
            })
    }

    /// The BVH joint index of each t2m joint, checking the map against the file.
    ///
    /// # Errors
    /// [`Error::Map`] when a required t2m joint is not mapped or a mapped BVH joint is not in the file.
    pub fn resolve(&self, bvh: &Bvh) -> Result<Vec<Option<usize>>> {
        let names = Skeleton::t2m().names;
        let bad = |problem: String| Error::Map { map: self.name.clone(), problem };
        let missing: Vec<&str> = REQUIRED.iter().filter(|&&j| self.joints[j].is_none()).map(|&j| names[j]).collect();
        if !missing.is_empty() {
            return Err(bad(format!(
                "no BVH joint for the required t2m joint(s) {}; required are {}",
                missing.join(", "),
                REQUIRED.iter().map(|&j| names[j]).collect::<Vec<_>>().join(", ")
            )));
        }
        self.joints
            .iter()
            .enumerate()
            .map(|(j, name)| {
                let Some(name) = name else { return Ok(None) };
                bvh.joint(name).map(Some).ok_or_else(|| {
                    bad(format!(
                        "t2m joint {} is mapped to `{name}`, which is not in {} (its joints: {}; end sites are PARENT.end)",
                        names[j],
                        bvh.path.display(),
                        bvh.joint_names().join(", ")
                    ))
                })
            })
            .collect()
    }
}

/// A map file to start from, every t2m joint with a placeholder.
pub fn map_template() -> String {
    let mut s = String::from("units = \"cm\"\nup = \"y\"\nforward = \"z\"\n\n[joints]\n");
    let names = Skeleton::t2m().names;
    for (j, name) in names.iter().enumerate() {
        let note = if REQUIRED.contains(&j) { "" } else { "   # optional: filled in when left out" };
        let _ = writeln!(s, "{name} = \"...\"{note}");
    }
    s
}

/// How the file's positions become metres with Y up, facing +Z.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Conversion {
    /// Rows: the file's left, up and forward axes (a rotation).
    pub axes: [Vec3; 3],
    /// Metres per file unit.
    pub scale: f64,
}

impl Conversion {
    /// The conversion of a map for a file (guessing the units when the map has none).
    pub fn new(map: &JointMap, bvh: &Bvh, sources: &[Option<usize>]) -> Conversion {
        let up = map.up.vector();
        let forward = map.forward.vector();
        let axes = [quat::cross(up, forward), up, forward];
        let units = map.units.unwrap_or_else(|| {
            let rest = bvh.rest_pose().positions;
            let at = |j: usize| sources[j].map_or([0.0; 3], |i| rest[i]);
            let leg = quat::norm(quat::sub(at(4), at(1))) + quat::norm(quat::sub(at(7), at(4)));
            if leg < 5.0 { Units::Metres } else { Units::Centimetres }
        });
        Conversion { axes, scale: 1.0 / units.per_metre() }
    }

    /// A direction (no scaling).
    pub fn rotate(&self, v: Vec3) -> Vec3 {
        self.axes.map(|a| quat::dot(a, v))
    }

    /// The inverse of [`Conversion::rotate`].
    pub fn unrotate(&self, v: Vec3) -> Vec3 {
        let [l, u, f] = self.axes;
        [0, 1, 2].map(|k| l[k] * v[0] + u[k] * v[1] + f[k] * v[2])
    }

    /// A position, in metres.
    pub fn position(&self, p: Vec3) -> Vec3 {
        quat::scale(self.rotate(p), self.scale)
    }
}

/// The t2m joints of a file, frame by frame: mapped joints converted, the others filled in (the
/// rules are in the [module documentation](self)).
#[derive(Clone, Debug)]
pub struct Mapper {
    sources: Vec<Option<usize>>,
    conversion: Conversion,
    /// The toe offset in the file's axes (metres), per side: `[left, right]`.
    toe: [Vec3; 2],
}

impl Mapper {
    /// A mapper for `bvh` with `map`.
    ///
    /// # Errors
    /// Those of [`JointMap::resolve`].
    pub fn new(map: &JointMap, bvh: &Bvh) -> Result<Mapper> {
        let sources = map.resolve(bvh)?;
        let conversion = Conversion::new(map, bvh, &sources);
        let rest = bvh.rest_pose();
        let at = |j: usize| sources[j].map_or([0.0; 3], |i| conversion.position(rest.positions[i]));
        let across = quat::sub(at(1), at(2));
        let mut forward = quat::cross(across, [0.0, 1.0, 0.0]);
        forward[1] = 0.0;
        let forward = if quat::norm(forward) > 1e-9 { quat::normalize(forward) } else { [0.0, 0.0, 1.0] };
        let offset = quat::add(quat::scale(forward, TOE_FORWARD), [0.0, -TOE_DOWN, 0.0]);
        // The ankle joint's rest rotation is the identity, so the rest-frame offset is the offset in
        // the file's axes that its rotation then carries.
        let toe = [offset, offset].map(|o| conversion.unrotate(o));
        Ok(Mapper { sources, conversion, toe })
    }

    /// Indices of the t2m joints that are filled in rather than mapped.
    pub fn filled_in(&self) -> Vec<usize> {
        (0..self.sources.len()).filter(|&j| self.sources[j].is_none()).collect()
    }

    /// The conversion to metres, Y up.
    pub fn conversion(&self) -> &Conversion {
        &self.conversion
    }

    /// The 22 t2m joints of one pose, metres, Y up.
    pub fn frame(&self, pose: &Pose) -> Vec<Vec3> {
        let skel = Skeleton::t2m();
        let lengths = skel.bone_lengths.unwrap_or(&[]);
        let mut known: Vec<Option<Vec3>> =
            self.sources.iter().map(|s| s.map(|i| self.conversion.position(pose.positions[i]))).collect();
        for chain in skel.chains {
            for c in 1..chain.len() {
                let j = chain[c];
                if known[j].is_some() {
                    continue;
                }
                let prev = (0..c).rev().find(|&k| known[chain[k]].is_some());
                let next = (c + 1..chain.len()).find(|&k| known[chain[k]].is_some());
                known[j] = match (prev, next) {
                    (Some(a), Some(b)) => {
                        let len = |from: usize, to: usize| (from + 1..=to).map(|k| lengths[chain[k]]).sum::<f64>();
                        let f = len(a, c) / len(a, b).max(1e-12);
                        let (pa, pb) = (known[chain[a]].unwrap_or_default(), known[chain[b]].unwrap_or_default());
                        Some(quat::add(pa, quat::scale(quat::sub(pb, pa), f)))
                    }
                    _ => self.toe_of(j, pose, &known),
                };
            }
        }
        known.into_iter().map(Option::unwrap_or_default).collect()
    }

    /// A filled-in toe: the ankle plus the toe offset turned by the ankle's rotation.
    fn toe_of(&self, j: usize, pose: &Pose, known: &[Option<Vec3>]) -> Option<Vec3> {
        let skel = Skeleton::t2m();
        let (side, ankle) = if j == skel.left_foot[1] {
            (0, skel.left_foot[0])
        } else if j == skel.right_foot[1] {
            (1, skel.right_foot[0])
        } else {
            return None;
        };
        let src = self.sources[ankle]?;
        let turned = quat::qrot(pose.rotations[src], self.toe[side]);
        Some(quat::add(known[ankle]?, self.conversion.rotate(turned)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtins_map_every_required_joint_to_a_distinct_joint() {
        for map in JointMap::builtins() {
            for &j in &REQUIRED {
                assert!(map.joints[j].is_some(), "{} {j}", map.name);
            }
            let named: Vec<&String> = map.joints.iter().flatten().collect();
            for (i, a) in named.iter().enumerate() {
                assert!(!named[i + 1..].contains(a), "{}: {a} twice", map.name);
            }
        }
    }

    #[test]
    fn map_files_parse_and_report_mistakes() {
        let p = Path::new("m.toml");
        let m = JointMap::from_toml("units = \"inch\"\nup = \"z\"\n[joints]\nL_Hip = \"lh\"\npelvis = \"root\"\n", p)
            .unwrap();
        assert_eq!(m.joints[1].as_deref(), Some("lh"));
        assert_eq!(m.joints[0].as_deref(), Some("root"));
        assert_eq!(m.units, Some(Units::Inches));
        assert_eq!((m.up, m.forward), (Axis { index: 2, sign: 1.0 }, Axis { index: 1, sign: -1.0 }));
        let cases = [
            ("[joints]\nleft_hand = \"x\"\n", "not a t2m joint"),
            ("units = \"ft\"\n[joints]\n", "units `ft`"),
            ("up = \"w\"\n[joints]\n", "up `w`"),
            ("up = \"z\"\nforward = \"-z\"\n[joints]\n", "along the up axis"),
            ("[joints]\nL_Hip = \"a\"\nleft_hip = \"b\"\n", "given twice"),
        ];
        for (text, needle) in cases {
            let e = JointMap::from_toml(text, p).unwrap_err().to_string();
            assert!(e.contains(needle) && e.contains("m.toml"), "{e}");
        }
        let e = JointMap::from_toml("[joints]\npelvis = 3\n", p).unwrap_err();
        assert!(matches!(e, Error::MapFile { .. }), "{e}");
        let e = JointMap::from_toml("scale = 2\n[joints]\n", p).unwrap_err();
        let source = std::error::Error::source(&e).map(ToString::to_string).unwrap_or_default();
        assert!(e.to_string().contains("m.toml") && source.contains("scale"), "{e}: {source}");
    }

    #[test]
    fn z_up_conversion_is_a_rotation_to_y_up() {
        let m = JointMap::from_toml("units = \"m\"\nup = \"z\"\n[joints]\n", Path::new("m")).unwrap();
        let c = Conversion {
            axes: [quat::cross(m.up.vector(), m.forward.vector()), m.up.vector(), m.forward.vector()],
            scale: 1.0,
        };
        assert_eq!(c.rotate([0.0, 0.0, 1.0]), [0.0, 1.0, 0.0]);
        assert_eq!(c.rotate([0.0, -1.0, 0.0]), [0.0, 0.0, 1.0]);
        assert_eq!(c.unrotate(c.rotate([0.3, -0.2, 0.7])), [0.3, -0.2, 0.7]);
    }
}
