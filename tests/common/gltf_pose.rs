//! Loading a GLB with an independent reader (gltf-rs) and posing it with forward kinematics written from the
//! glTF 2.0 specification (a node's local transform is translation · rotation · scale, its world transform the
//! product down the node hierarchy): what the glTF export tests and the retarget tests check files with.

#![allow(clippy::unwrap_used)] // Test helpers unwrap: a panic is a failure with its message.

use std::collections::HashMap;

use gltf::animation::util::ReadOutputs;
use m2dm_core::{Joints, Skeleton};
use m2dm_motion_io::export::names::RigNames;

pub type V3 = [f64; 3];
pub type Q = [f64; 4]; // x, y, z, w, as glTF

pub fn qrot(q: Q, v: V3) -> V3 {
    let [x, y, z, w] = q;
    let u = [x, y, z];
    let cross = |a: V3, b: V3| [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
    let t = cross(u, v).map(|c| 2.0 * c);
    let ut = cross(u, t);
    [v[0] + w * t[0] + ut[0], v[1] + w * t[1] + ut[1], v[2] + w * t[2] + ut[2]]
}

pub fn qmul(a: Q, b: Q) -> Q {
    let [ax, ay, az, aw] = a;
    let [bx, by, bz, bw] = b;
    [
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ]
}

pub fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

pub fn dist(a: V3, b: V3) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// A loaded file: nodes (name, parent, rest translation and rotation), the animation's keyframe times and
/// per-node tracks, the skin's joints and inverse bind matrices, and the skinned mesh.
pub struct Loaded {
    pub names: Vec<String>,
    pub parents: Vec<Option<usize>>,
    pub rest: Vec<(V3, Q)>,
    pub times: Vec<f32>,
    pub translations: HashMap<usize, Vec<V3>>,
    pub rotations: HashMap<usize, Vec<Q>>,
    pub skin_joints: Vec<usize>,
    pub inverse_bind: Vec<[[f32; 4]; 4]>,
    pub vertices: Vec<(V3, usize)>,
}

pub fn load(bytes: &[u8]) -> Loaded {
    let g = gltf::Gltf::from_slice(bytes).unwrap();
    let blob = g.blob.clone().expect("a GLB binary chunk");
    let buffers = |b: gltf::Buffer<'_>| (b.index() == 0).then_some(&blob[..]);
    let n = g.nodes().count();
    let mut parents = vec![None; n];
    for node in g.nodes() {
        for c in node.children() {
            parents[c.index()] = Some(node.index());
        }
    }
    let names = g.nodes().map(|n| n.name().unwrap_or("").to_owned()).collect();
    let rest = g
        .nodes()
        .map(|n| {
            let (t, r, s) = n.transform().decomposed();
            assert_eq!(s, [1.0; 3], "no scale");
            (t.map(f64::from), r.map(f64::from))
        })
        .collect();
    let animation = g.animations().next().expect("one animation");
    assert_eq!(animation.name(), Some("motion"));
    let (mut times, mut translations, mut rotations) = (Vec::new(), HashMap::new(), HashMap::new());
    for channel in animation.channels() {
        let reader = channel.reader(buffers);
        times = reader.read_inputs().unwrap().collect();
        let node = channel.target().node().index();
        match reader.read_outputs().unwrap() {
            ReadOutputs::Translations(t) => {
                translations.insert(node, t.map(|v| v.map(f64::from)).collect());
            }
            ReadOutputs::Rotations(r) => {
                rotations.insert(node, r.into_f32().map(|q| q.map(f64::from)).collect());
            }
            _ => panic!("only translations and rotations are animated"),
        }
    }
    let skin = g.skins().next().expect("one skin");
    let skin_joints: Vec<usize> = skin.joints().map(|j| j.index()).collect();
    let inverse_bind = skin.reader(buffers).read_inverse_bind_matrices().unwrap().collect();
    let mesh_node = g.nodes().find(|n| n.mesh().is_some()).expect("a mesh node");
    assert_eq!(mesh_node.skin().map(|s| s.index()), Some(0), "the mesh is skinned");
    assert!(parents[mesh_node.index()].is_none(), "a skinned mesh node is a root node");
    let primitive = mesh_node.mesh().unwrap().primitives().next().unwrap();
    let reader = primitive.reader(buffers);
    let positions: Vec<[f32; 3]> = reader.read_positions().unwrap().collect();
    let joints: Vec<[u16; 4]> = reader.read_joints(0).unwrap().into_u16().collect();
    let weights: Vec<[f32; 4]> = reader.read_weights(0).unwrap().into_f32().collect();
    let vertices = positions
        .iter()
        .zip(&joints)
        .zip(&weights)
        .map(|((p, j), w)| {
            assert_eq!(*w, [1.0, 0.0, 0.0, 0.0], "each vertex follows one joint");
            (p.map(f64::from), usize::from(j[0]))
        })
        .collect();
    Loaded { names, parents, rest, times, translations, rotations, skin_joints, inverse_bind, vertices }
}

impl Loaded {
    /// Every node's world position and rotation at keyframe `k`.
    pub fn pose(&self, k: usize) -> Vec<(V3, Q)> {
        let mut world: Vec<Option<(V3, Q)>> = vec![None; self.names.len()];
        fn at(l: &Loaded, k: usize, i: usize, world: &mut Vec<Option<(V3, Q)>>) -> (V3, Q) {
            if let Some(w) = world[i] {
                return w;
            }
            let t = l.translations.get(&i).map_or(l.rest[i].0, |v| v[k]);
            let r = l.rotations.get(&i).map_or(l.rest[i].1, |v| v[k]);
            let w = match l.parents[i] {
                None => (t, r),
                Some(p) => {
                    let (pt, pr) = at(l, k, p, world);
                    (add(pt, qrot(pr, t)), qmul(pr, r))
                }
            };
            world[i] = Some(w);
            w
        }
        (0..self.names.len()).map(|i| at(self, k, i, &mut world)).collect()
    }

    /// The largest distance between the posed t2m joints (nodes named by `rig`) and `joints`, over every frame.
    pub fn max_error(&self, joints: &Joints, rig: RigNames) -> f64 {
        let skel = Skeleton::t2m();
        let index: Vec<usize> = (0..skel.len())
            .map(|j| {
                let name = rig.joint(&skel, j);
                self.names.iter().position(|m| *m == name).unwrap_or_else(|| panic!("no node {name}"))
            })
            .collect();
        let frames = joints.to_frames_f64();
        assert_eq!(self.times.len(), frames.len());
        let mut worst = 0.0f64;
        for (k, frame) in frames.iter().enumerate() {
            let pose = self.pose(k);
            for (j, &node) in index.iter().enumerate() {
                worst = worst.max(dist(pose[node].0, frame[j]));
            }
        }
        worst
    }
}
