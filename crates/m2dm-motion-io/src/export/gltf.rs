//! glTF 2.0 binary (`.glb`) export of t2m motions, for game engines (Unity, Unreal, Godot), three.js and Blender.
//!
//! # What the file holds
//!
//! - **A skeleton of nodes**: the hierarchy that the [BVH export](super::bvh) writes (the t2m target skeleton with
//!   a zero-offset helper node for each bone that leaves a branch, `Pelvis_L_Hip`, `Spine3_L_Collar`, ...), and
//!   the five leaves (`L_Foot`, `R_Foot`, `Head`, `L_Wrist`, `R_Wrist`) as nodes of their own, so that every one of
//!   the 22 t2m joints is a node named after it. The rest pose is the target skeleton's, every rotation the
//!   identity (HumanML3D's rest pose: arms out, a T-pose), in metres, Y up, facing +Z (glTF's front).
//! - **A skin** whose joints are those nodes, with inverse bind matrices of the rest pose.
//! - **One animation**, `motion`: a rotation channel per node that turns (linear interpolation of unit
//!   quaternions, sampled at the motion's frame rate) and a translation channel for the root (`Pelvis`).
//! - **A stick figure**: a box along each bone, skinned to the node that turns it, so that viewers that show
//!   meshes only (most of them) show the motion.
//!
//! Posing the skeleton with the animation puts every joint where the motion's joints are, to float precision,
//! for input with the target's bone lengths (HumanML3D clips, the synthetic set); other input keeps its bone
//! directions on the target's lengths, as in the BVH export.

use std::collections::BTreeMap;
use std::path::Path;

use gltf_json as json;
use json::validation::{Checked, USize64};
use json::{Index, accessor, animation, buffer, mesh};
use m2dm_core::Joints;
use m2dm_core::quat::{self, Quat, Vec3};

use super::names::RigNames;
use super::rig::Rig;
use super::{Error, Result, check_fps};

/// Options of the glTF writer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GltfOptions {
    /// Frames per second of the motion (HumanML3D: 20): keyframe `i` is at `i / fps` seconds.
    pub fps: f64,
    /// The joints' names: t2m's or Mixamo's.
    pub names: RigNames,
}

impl Default for GltfOptions {
    /// 20 fps, HumanML3D's rate; t2m names.
    fn default() -> GltfOptions {
        GltfOptions { fps: 20.0, names: RigNames::T2m }
    }
}

/// Three floats per element.
const VEC3: (accessor::Type, usize) = (accessor::Type::Vec3, 3);
/// Four floats per element.
const VEC4: (accessor::Type, usize) = (accessor::Type::Vec4, 4);

/// Half the width of a bone's box in the stick figure, metres.
const BONE_HALF_WIDTH: f64 = 0.02;

/// A node of the written skeleton: a rig node, or a leaf at a rig node's end site.
pub(crate) struct Joint {
    pub(crate) name: String,
    pub(crate) parent: Option<usize>,
    pub(crate) offset: Vec3,
    /// The rig node whose rotations it takes (`None` for a leaf, which does not turn).
    pub(crate) rig: Option<usize>,
}

/// The skeleton's nodes: the rig's, then a leaf per end site.
fn joints_of(rig: &Rig, names: RigNames) -> Vec<Joint> {
    let mut out: Vec<Joint> = rig
        .nodes
        .iter()
        .enumerate()
        .map(|(i, n)| Joint { name: n.name.clone(), parent: n.parent, offset: n.offset, rig: Some(i) })
        .collect();
    for (i, n) in rig.nodes.iter().enumerate() {
        if let (Some(end), Some(j)) = (n.end_site, n.end_joint) {
            let name = names.joint(&rig.skeleton, j);
            out.push(Joint { name, parent: Some(i), offset: end, rig: None });
        }
    }
    out
}

/// The binary chunk and its views and accessors, as they are added.
struct Builder {
    root: json::Root,
    bin: Vec<u8>,
}

impl Builder {
    /// Appends `bytes` (padded to 4) as a view of the buffer.
    fn view(&mut self, bytes: &[u8], target: Option<buffer::Target>) -> Index<buffer::View> {
        while !self.bin.len().is_multiple_of(4) {
            self.bin.push(0);
        }
        let offset = self.bin.len();
        self.bin.extend_from_slice(bytes);
        self.root.push(buffer::View {
            buffer: Index::new(0),
            byte_length: USize64::from(bytes.len()),
            byte_offset: Some(USize64::from(offset)),
            byte_stride: None,
            name: None,
            target: target.map(Checked::Valid),
            extensions: None,
            extras: Default::default(),
        })
    }

    /// An accessor of `count` elements of `type_` over the view of `bytes`, with `min`/`max` when given.
    #[allow(clippy::too_many_arguments)]
    fn accessor(
        &mut self,
        bytes: &[u8],
        target: Option<buffer::Target>,
        count: usize,
        component: accessor::ComponentType,
        type_: accessor::Type,
        bounds: Option<(Vec<f32>, Vec<f32>)>,
        name: &str,
    ) -> Index<json::Accessor> {
        let view = self.view(bytes, target);
        let (min, max) = match bounds {
            Some((lo, hi)) => (Some(json::Value::from(lo)), Some(json::Value::from(hi))),
            None => (None, None),
        };
        self.root.push(json::Accessor {
            buffer_view: Some(view),
            byte_offset: None,
            count: USize64::from(count),
            component_type: Checked::Valid(accessor::GenericComponentType(component)),
            type_: Checked::Valid(type_),
            min,
            max,
            name: Some(name.to_owned()),
            normalized: false,
            sparse: None,
            extensions: None,
            extras: Default::default(),
        })
    }

    /// A float accessor of `values`, `width` per element (per-component bounds when `bounds`), in a view of
    /// `target`.
    fn floats(
        &mut self,
        values: &[f32],
        (type_, width): (accessor::Type, usize),
        bounds: bool,
        target: Option<buffer::Target>,
        name: &str,
    ) -> Index<json::Accessor> {
        let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        let bounds = bounds.then(|| {
            let mut lo = vec![f32::INFINITY; width];
            let mut hi = vec![f32::NEG_INFINITY; width];
            for chunk in values.chunks(width) {
                for (k, &v) in chunk.iter().enumerate() {
                    lo[k] = lo[k].min(v);
                    hi[k] = hi[k].max(v);
                }
            }
            (lo, hi)
        });
        self.accessor(&bytes, target, values.len() / width, accessor::ComponentType::F32, type_, bounds, name)
    }
}

/// A glTF quaternion (`x, y, z, w`), normalised in f32.
fn gltf_quat(q: Quat) -> [f32; 4] {
    let v = [q[1] as f32, q[2] as f32, q[3] as f32, q[0] as f32];
    let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
    if n > 0.0 { v.map(|x| x / n) } else { [0.0, 0.0, 0.0, 1.0] }
}

/// The 8 corners and 12 triangles of a box from `a` to `b`, `BONE_HALF_WIDTH` across.
fn bone_box(a: Vec3, b: Vec3) -> ([Vec3; 8], [[u16; 3]; 12]) {
    let d = quat::normalize(quat::sub(b, a));
    let helper = if d[1].abs() < 0.9 { [0.0, 1.0, 0.0] } else { [1.0, 0.0, 0.0] };
    let u = quat::normalize(quat::cross(d, helper));
    let v = quat::cross(d, u);
    let w = BONE_HALF_WIDTH;
    let corner = |base: Vec3, su: f64, sv: f64| {
        quat::add(
            base,
            quat::add([u[0] * su * w, u[1] * su * w, u[2] * su * w], [v[0] * sv * w, v[1] * sv * w, v[2] * sv * w]),
        )
    };
    let signs = [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)];
    let mut corners = [[0.0; 3]; 8];
    for (k, &(su, sv)) in signs.iter().enumerate() {
        corners[k] = corner(a, su, sv);
        corners[k + 4] = corner(b, su, sv);
    }
    // Outward-facing (counter-clockwise) triangles: the two ends and the four sides.
    let faces = [
        [0, 2, 1],
        [0, 3, 2],
        [4, 5, 6],
        [4, 6, 7],
        [0, 1, 5],
        [0, 5, 4],
        [1, 2, 6],
        [1, 6, 5],
        [2, 3, 7],
        [2, 7, 6],
        [3, 0, 4],
        [3, 4, 7],
    ];
    (corners, faces)
}

/// The `.glb` bytes of a t2m motion (see the [module documentation](self)).
///
/// # Errors
/// [`Error::Skeleton`] unless the joints have the 22 joints of the t2m skeleton; [`m2dm_core::Error::Invalid`]
/// for an empty motion, a non-finite position or a frame rate that is not positive.
pub fn to_glb(joints: &Joints, options: &GltfOptions) -> Result<Vec<u8>> {
    let rig = Rig::for_motion(joints, "glTF export", options.names)?;
    check_fps(options.fps)?;
    let nodes = joints_of(&rig, options.names);
    let rig_rotations = rig.local_rotations(joints);
    let rotations: Vec<Vec<Option<Quat>>> =
        rig_rotations.iter().map(|frame| nodes.iter().map(|n| n.rig.map(|r| frame[r])).collect()).collect();
    let root: Vec<Vec3> = joints.to_frames_f64().iter().map(|f| f[0]).collect();
    let skin = match options.names {
        RigNames::T2m => "t2m",
        RigNames::Mixamo => "mixamorig",
    };
    encode(&Animated { nodes, rotations, root, skin: skin.into() }, options.fps)
}

/// A skeleton and its motion, ready to encode: nodes (parents first), each frame's local rotation of every
/// node that turns, the root's path (metres, Y up), and the skin's name.
pub(crate) struct Animated {
    pub(crate) nodes: Vec<Joint>,
    pub(crate) rotations: Vec<Vec<Option<Quat>>>,
    pub(crate) root: Vec<Vec3>,
    pub(crate) skin: String,
}

/// The `.glb` of an animated skeleton (see the [module documentation](self)).
pub(crate) fn encode(animated: &Animated, fps: f64) -> Result<Vec<u8>> {
    check_fps(fps)?;
    let Animated { nodes, rotations, root, skin: skin_name } = animated;
    if root.is_empty() || nodes.is_empty() {
        return Err(Error::invalid("motion", "has no frames"));
    }

    // Rest (bind) pose: the root at the first frame's position, every rotation the identity, so a node's rest
    // position is the root's plus the offsets above it (parents come first in the list). The nodes' own
    // transforms are this pose, and the inverse bind matrices undo it.
    let mut rest: Vec<Vec3> = Vec::with_capacity(nodes.len());
    for n in nodes {
        rest.push(n.parent.map_or(root[0], |p| quat::add(rest[p], n.offset)));
    }

    let mut b = Builder { root: json::Root::default(), bin: Vec::new() };
    b.root.asset = json::Asset {
        generator: Some(format!("m2dm {}", env!("CARGO_PKG_VERSION"))),
        version: "2.0".into(),
        copyright: None,
        min_version: None,
        extensions: None,
        extras: Default::default(),
    };

    // The skeleton's nodes; the root starts at the first frame's position.
    let children = |i: usize| -> Option<Vec<Index<json::Node>>> {
        let c: Vec<Index<json::Node>> =
            (0..nodes.len()).filter(|&k| nodes[k].parent == Some(i)).map(|k| Index::new(k as u32)).collect();
        (!c.is_empty()).then_some(c)
    };
    for (i, n) in nodes.iter().enumerate() {
        let t = if n.parent.is_none() { root[0] } else { n.offset };
        b.root.push(json::Node {
            camera: None,
            children: children(i),
            extensions: None,
            extras: Default::default(),
            matrix: None,
            mesh: None,
            name: Some(n.name.clone()),
            rotation: None,
            scale: None,
            translation: Some([t[0] as f32, t[1] as f32, t[2] as f32]),
            skin: None,
            weights: None,
        });
    }

    // The stick figure, in the rest pose's world coordinates (the bind space).
    let (mut positions, mut joint_ids, mut weights, mut indices) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for (i, n) in nodes.iter().enumerate() {
        let Some(p) = n.parent else { continue };
        if quat::norm(n.offset) < 1e-9 {
            continue;
        }
        let (corners, faces) = bone_box(rest[p], rest[i]);
        let first = (positions.len() / 3) as u16;
        for c in corners {
            positions.extend(c.map(|x| x as f32));
            joint_ids.extend([p as u8, 0, 0, 0]);
            weights.extend([1.0f32, 0.0, 0.0, 0.0]);
        }
        for f in faces {
            indices.extend(f.map(|k| first + k));
        }
    }
    let vertices = positions.len() / 3;
    let position = b.floats(&positions, VEC3, true, Some(buffer::Target::ArrayBuffer), "POSITION");
    let joints_0 = b.accessor(
        &joint_ids,
        Some(buffer::Target::ArrayBuffer),
        vertices,
        accessor::ComponentType::U8,
        accessor::Type::Vec4,
        None,
        "JOINTS_0",
    );
    let weights_0 = b.floats(&weights, VEC4, false, Some(buffer::Target::ArrayBuffer), "WEIGHTS_0");
    let index_bytes: Vec<u8> = indices.iter().flat_map(|i: &u16| i.to_le_bytes()).collect();
    let index = b.accessor(
        &index_bytes,
        Some(buffer::Target::ElementArrayBuffer),
        indices.len(),
        accessor::ComponentType::U16,
        accessor::Type::Scalar,
        None,
        "indices",
    );
    let attributes = BTreeMap::from([
        (Checked::Valid(mesh::Semantic::Positions), position),
        (Checked::Valid(mesh::Semantic::Joints(0)), joints_0),
        (Checked::Valid(mesh::Semantic::Weights(0)), weights_0),
    ]);
    let figure = b.root.push(json::Mesh {
        extensions: None,
        extras: Default::default(),
        name: Some("stick figure".into()),
        primitives: vec![mesh::Primitive {
            attributes,
            extensions: None,
            extras: Default::default(),
            indices: Some(index),
            material: None,
            mode: Checked::Valid(mesh::Mode::Triangles),
            targets: None,
        }],
        weights: None,
    });

    // The skin: every skeleton node, with the inverse of its rest transform (a translation).
    let ibm: Vec<f32> = rest
        .iter()
        .flat_map(|p| {
            let t = p.map(|x| -x as f32);
            [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, t[0], t[1], t[2], 1.0]
        })
        .collect();
    let ibm = b.floats(&ibm, (accessor::Type::Mat4, 16), false, None, "inverse bind matrices");
    let skin = b.root.push(json::Skin {
        extensions: None,
        extras: Default::default(),
        inverse_bind_matrices: Some(ibm),
        joints: (0..nodes.len()).map(|k| Index::new(k as u32)).collect(),
        name: Some(skin_name.clone()),
        skeleton: Some(Index::new(0)),
    });
    let figure_node = b.root.push(json::Node {
        camera: None,
        children: None,
        extensions: None,
        extras: Default::default(),
        matrix: None,
        mesh: Some(figure),
        name: Some("stick figure".into()),
        rotation: None,
        scale: None,
        translation: None,
        skin: Some(skin),
        weights: None,
    });

    // The animation: one time input, the root's translation, every turning node's rotation.
    let times: Vec<f32> = (0..root.len()).map(|i| (i as f64 / fps) as f32).collect();
    let input = b.floats(&times, (accessor::Type::Scalar, 1), true, None, "times");
    let mut samplers = Vec::new();
    let mut channels = Vec::new();
    let mut channel = |node: usize, path: animation::Property, output: Index<json::Accessor>| {
        samplers.push(animation::Sampler {
            extensions: None,
            extras: Default::default(),
            input,
            interpolation: Checked::Valid(animation::Interpolation::Linear),
            output,
        });
        channels.push(animation::Channel {
            sampler: Index::new((samplers.len() - 1) as u32),
            target: animation::Target {
                extensions: None,
                extras: Default::default(),
                node: Index::new(node as u32),
                path: Checked::Valid(path),
            },
            extensions: None,
            extras: Default::default(),
        });
    };
    let root_path: Vec<f32> = root.iter().flat_map(|p| p.map(|x| x as f32)).collect();
    let translation = b.floats(&root_path, VEC3, false, None, "translation Pelvis");
    channel(0, animation::Property::Translation, translation);
    for (i, n) in nodes.iter().enumerate() {
        if rotations[0][i].is_none() {
            continue;
        }
        let values: Vec<f32> =
            rotations.iter().flat_map(|frame| gltf_quat(frame[i].unwrap_or(quat::IDENTITY))).collect();
        let output = b.floats(&values, VEC4, false, None, &format!("rotation {}", n.name));
        channel(i, animation::Property::Rotation, output);
    }
    b.root.push(json::Animation {
        extensions: None,
        extras: Default::default(),
        channels,
        name: Some("motion".into()),
        samplers,
    });

    b.root.push(json::Scene {
        extensions: None,
        extras: Default::default(),
        name: Some("m2dm motion".into()),
        nodes: vec![Index::new(0), figure_node],
    });
    b.root.scene = Some(Index::new(0));
    while !b.bin.len().is_multiple_of(4) {
        b.bin.push(0);
    }
    b.root.push(json::Buffer {
        byte_length: USize64::from(b.bin.len()),
        name: None,
        uri: None,
        extensions: None,
        extras: Default::default(),
    });
    let json = json::serialize::to_vec(&b.root).map_err(|e| Error::invalid("glTF document", e.to_string()))?;
    Ok(glb(json, &b.bin))
}

/// The GLB container (glTF 2.0 §4.4): the 12-byte header, the JSON chunk padded with spaces, the binary chunk
/// padded with zeros.
fn glb(mut json: Vec<u8>, bin: &[u8]) -> Vec<u8> {
    while !json.len().is_multiple_of(4) {
        json.push(b' ');
    }
    let total = 12 + 8 + json.len() + 8 + bin.len();
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(json.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&json);
    out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
    out.extend_from_slice(b"BIN\0");
    out.extend_from_slice(bin);
    out
}

/// Write a t2m motion as a `.glb` file, atomically (see [`to_glb`] for the errors; a failed write names the
/// file).
pub fn write_glb(path: &Path, joints: &Joints, options: &GltfOptions) -> Result<()> {
    let bytes = to_glb(joints, options)?;
    m2dm_core::npy::write_atomic(path, &bytes)?;
    Ok(())
}
