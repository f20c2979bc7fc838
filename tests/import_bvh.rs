//! BVH import (`m2dm motion from-bvh`, `m2dm data from-bvh`): the two shared BVH files of other
//! skeletons, round trips through m2dm's own BVH writer, malformed files, and a dataset from a
//! folder of BVH files that `m2dm data check` accepts.

#![allow(clippy::unwrap_used)] // Tests unwrap: a panic is a failure with its message.

mod common;

use std::path::{Path, PathBuf};

use common::cli::{fixture, m2dm, s, stderr};
use m2dm_core::features::features_from_joints;
use m2dm_core::synth::{Action, generate_actions};
use m2dm_core::{Joints, Skeleton, npy};
use m2dm_motion_io::export::bvh::{BvhOptions, Units, to_bvh_string};
use m2dm_motion_io::export::names::RigNames;
use m2dm_motion_io::import::bvh::{Bvh, resampled_frames};
use m2dm_motion_io::import::map::JointMap;
use m2dm_motion_io::import::{Error, Imported, import, import_file};

fn bvh_fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/bvh").join(name)
}

fn dist(a: [f32; 3], b: [f32; 3]) -> f32 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// Largest change over the clip of any bone's length, metres.
fn bone_length_spread(joints: &Joints) -> f32 {
    let skel = Skeleton::t2m();
    (1..skel.len())
        .map(|j| {
            let p = skel.parents[j].unwrap();
            let lengths: Vec<f32> =
                (0..joints.frames()).map(|t| dist(joints.frame(t)[j], joints.frame(t)[p])).collect();
            let (lo, hi) = lengths.iter().fold((f32::MAX, f32::MIN), |(lo, hi), l| (lo.min(*l), hi.max(*l)));
            hi - lo
        })
        .fold(0.0, f32::max)
}

/// Checks every imported clip must pass.
fn check_clip(name: &str, m: &Imported, bvh: &Bvh) {
    let frames = resampled_frames(bvh.frames(), bvh.frame_time, 20.0);
    assert_eq!(m.mapped.frames(), frames, "{name}");
    assert!((frames as f64 - bvh.duration() * 20.0).abs() <= 1.0, "{name}: {frames} frames for {} s", bvh.duration());
    assert_eq!(m.features.frames(), frames - 1, "{name}");
    assert_eq!(m.features.dim, 263);
    assert_eq!(m.joints.frames(), frames - 1);
    assert!(m.features.data.iter().all(|v| v.is_finite()), "{name}");
    let spread = bone_length_spread(&m.joints);
    assert!(spread < 1e-3, "{name}: a bone length varies by {spread} m");
    // Feet on the floor: the lowest ankle or toe over the clip.
    let skel = Skeleton::t2m();
    let feet = [skel.left_foot, skel.right_foot].concat();
    let lowest = (0..m.joints.frames())
        .flat_map(|t| feet.iter().map(move |&j| m.joints.frame(t)[j][1]))
        .fold(f32::MAX, f32::min);
    assert!(lowest.abs() < 0.02, "{name}: lowest foot joint at {lowest} m");
    // Upright, facing +Z with the toes in front of the ankles, left at +X.
    let f0 = m.joints.frame(0);
    assert!(f0[15][1] > f0[0][1] + 0.4 && f0[0][1] > f0[7][1] + 0.5, "{name}: not upright: {f0:?}");
    for (ankle, toe) in [(7, 10), (8, 11)] {
        assert!(f0[toe][2] > f0[ankle][2] + 0.05, "{name}: toe {toe} not in front of its ankle: {f0:?}");
    }
    assert!(f0[1][0] > f0[2][0], "{name}: left hip not at +X: {f0:?}");
}

#[test]
fn the_shared_bvh_files_import_with_built_in_maps() {
    for (name, map, fps) in [("pirouette.bvh", "cmu-poser", 120.0), ("mocapbank.bvh", "mocapbank", 30.0)] {
        let bvh = Bvh::read(&bvh_fixture(name)).unwrap();
        assert!((bvh.fps() - fps).abs() < 1e-2, "{name}: {}", bvh.fps());
        let m = import(&bvh, None).unwrap();
        assert_eq!(m.map, map);
        assert_eq!(m.filled_in, ["spine2"], "{name}");
        check_clip(name, &m, &bvh);
        // The mapped joints (source skeleton, metres) keep the bones that are BVH bones exactly, also
        // between resampled frames: knee to ankle, elbow to wrist.
        for (a, b) in [(4, 7), (18, 20), (2, 5)] {
            let l: Vec<f32> =
                (0..m.mapped.frames()).map(|t| dist(m.mapped.frame(t)[a], m.mapped.frame(t)[b])).collect();
            let spread = l.iter().cloned().fold(f32::MIN, f32::max) - l.iter().cloned().fold(f32::MAX, f32::min);
            assert!(spread < 1e-5, "{name}: bone {a}-{b} varies by {spread} m");
            assert!(l[0] > 0.2 && l[0] < 0.6, "{name}: bone {a}-{b} is {} m: units?", l[0]);
        }
    }
    assert_eq!(resampled_frames(592, 0.00833333, 20.0), 99);
}

#[test]
fn our_own_export_imports_back_to_the_same_features() {
    let real = npy::read_joints(&fixture("012314_joints.npy"), 22).unwrap();
    let walk = generate_actions(&[Action::Walk, Action::TurnLeft, Action::Kick], 2).unwrap().joints;
    for (name, joints) in [("012314", real), ("synthetic", walk)] {
        let want = features_from_joints(&joints, &Skeleton::t2m()).unwrap();
        let rigs = [
            (Units::Metres, RigNames::T2m, "t2m"),
            (Units::Centimetres, RigNames::T2m, "t2m"),
            (Units::Metres, RigNames::Mixamo, "mixamo-m2dm"),
        ];
        for (units, names, map) in rigs {
            let text = to_bvh_string(&joints, &BvhOptions { fps: 20.0, units, names }).unwrap();
            assert_eq!(text.contains("mixamorig:LeftUpLeg"), names == RigNames::Mixamo);
            let bvh = Bvh::parse(&text, Path::new("export.bvh")).unwrap();
            let m = import(&bvh, None).unwrap();
            assert_eq!(m.map, map);
            assert!(m.filled_in.is_empty(), "{:?}", m.filled_in);
            check_clip(name, &m, &bvh);
            // The mapped joints are the input (the writer keeps 6 decimals of metres, 4 of cm).
            let err = m.mapped.positions.iter().zip(&joints.positions).map(|(a, b)| dist(*a, *b)).fold(0.0, f32::max);
            assert!(err < 5e-6, "{name} {units:?}: joints differ by {err} m");
            assert_eq!(m.features.frames(), want.frames());
            let diff = m.features.data.iter().zip(&want.data).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
            assert!(diff < 2e-5, "{name} {units:?}: features differ by {diff}");
        }
    }
}

#[test]
fn slower_files_are_resampled_to_20_fps() {
    let joints = generate_actions(&[Action::Walk], 4).unwrap().joints;
    // The same frames, written 0.1 s apart: the import has twice as many frames less one, the even
    // ones the input's, the odd ones in between.
    let text = to_bvh_string(&joints, &BvhOptions { fps: 10.0, ..BvhOptions::default() }).unwrap();
    let m = import(&Bvh::parse(&text, Path::new("slow.bvh")).unwrap(), None).unwrap();
    let n = joints.frames();
    assert_eq!(m.mapped.frames(), 2 * n - 1);
    for t in 0..n {
        for j in 0..22 {
            let d = dist(m.mapped.frame(2 * t)[j], joints.frame(t)[j]);
            assert!(d < 5e-6, "frame {t} joint {j}: {d} m");
        }
    }
    let mid = m.mapped.frame(1)[0];
    let (a, b) = (joints.frame(0)[0], joints.frame(1)[0]);
    assert!(dist(mid, [0, 1, 2].map(|k| (a[k] + b[k]) / 2.0)) < 1e-4, "the root moves linearly between frames");
}

#[test]
fn malformed_files_name_the_file_and_line() {
    let path = bvh_fixture("mocapbank.bvh");
    let text = std::fs::read_to_string(&path).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    let p = Path::new("bad.bvh");
    // Truncated at a line boundary, and in the middle of a frame line.
    let cut = lines[..200].join("\n");
    let e = Bvh::parse(&cut, p).unwrap_err().to_string();
    assert!(e.starts_with("bad.bvh:200: truncated") && e.contains("declares 455 frames"), "{e}");
    let partial: Vec<&str> = lines[149].split_whitespace().take(10).collect();
    let half = format!("{}\n{}", lines[..149].join("\n"), partial.join(" "));
    let e = Bvh::parse(&half, p).unwrap_err().to_string();
    assert!(e.starts_with("bad.bvh:150: frame 31 has 10 values, but the hierarchy declares 60 channels"), "{e}");
    // One value missing on line 150.
    let mut broken: Vec<String> = lines.iter().map(|l| l.to_string()).collect();
    let line = broken[149].clone();
    broken[149] = line[..line.trim_end().rfind(' ').unwrap()].to_owned();
    let e = Bvh::parse(&broken.join("\r\n"), p).unwrap_err().to_string();
    assert!(e.starts_with("bad.bvh:150: frame 31 has 59 values"), "{e}");
    broken[149] = line.replacen(' ', " NaN ", 1);
    let e = Bvh::parse(&broken.join("\n"), p).unwrap_err().to_string();
    assert!(e.starts_with("bad.bvh:150: frame 31, channel 2 (Hips Yposition)"), "{e}");
    let e = Bvh::parse(&lines[..116].join("\n"), p).unwrap_err().to_string();
    assert!(e.contains("no MOTION section"), "{e}");
    // From the file: the error names it.
    let e = import_file(Path::new("tests/fixtures/bvh/missing.bvh"), None).unwrap_err();
    assert!(matches!(e, Error::Core(m2dm_core::Error::Read { .. })) && e.to_string().contains("missing.bvh"), "{e}");
}

#[test]
fn an_unknown_skeleton_needs_a_map_and_the_error_says_how() {
    let text = std::fs::read_to_string(bvh_fixture("mocapbank.bvh")).unwrap();
    let renamed = text.replace("Hips", "Root").replace("Chest", "Torso").replace("Left", "L").replace("Right", "R");
    let bvh = Bvh::parse(&renamed, Path::new("rig.bvh")).unwrap();
    let e = import(&bvh, None).unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e, Error::UnknownSkeleton { .. }), "{msg}");
    for needle in ["rig.bvh", "Root, Torso, Torso2, LCollar", "LAnkle", "--map", "[joints]", "pelvis = "] {
        assert!(msg.contains(needle), "{needle}: {msg}");
    }
    // A map with only the required joints: spine, neck, collars and toes are filled in.
    let toml = "name = \"rig\"\nunits = \"cm\"\n[joints]\npelvis = \"Root\"\nL_Hip = \"LHip\"\nR_Hip = \"RHip\"\n\
                L_Knee = \"LKnee\"\nR_Knee = \"RKnee\"\nL_Ankle = \"LAnkle\"\nR_Ankle = \"RAnkle\"\nhead = \"Head\"\n\
                left_shoulder = \"LShoulder\"\nright_shoulder = \"RShoulder\"\nleft_elbow = \"LElbow\"\n\
                right_elbow = \"RElbow\"\nleft_wrist = \"LWrist\"\nright_wrist = \"RWrist\"\n";
    let map = JointMap::from_toml(toml, Path::new("rig.toml")).unwrap();
    let m = import(&bvh, Some(&map)).unwrap();
    assert_eq!(m.map, "rig");
    assert_eq!(
        m.filled_in,
        ["spine1", "spine2", "spine3", "left_foot", "right_foot", "neck", "left_collar", "right_collar"]
    );
    check_clip("rig", &m, &bvh);
    // Filled-in spine joints lie between their neighbours; the toe is 0.143 m from the ankle.
    let f = m.mapped.frame(10);
    let (pelvis, head, spine2) = (f[0], f[15], f[6]);
    assert!(dist(pelvis, spine2) + dist(spine2, head) - dist(pelvis, head) < 1e-5);
    assert!((dist(f[7], f[10]) - 0.143).abs() < 1e-3, "{}", dist(f[7], f[10]));
    // A map naming a joint the file lacks.
    let map = JointMap::from_toml(&toml.replace("\"LWrist\"", "\"LHand\""), Path::new("rig.toml")).unwrap();
    let e = import(&bvh, Some(&map)).unwrap_err().to_string();
    assert!(e.contains("left_wrist is mapped to `LHand`") && e.contains("LWrist"), "{e}");
    let map = JointMap::from_toml(&toml.replace("head = \"Head\"\n", ""), Path::new("rig.toml")).unwrap();
    let e = import(&bvh, Some(&map)).unwrap_err().to_string();
    assert!(e.contains("required t2m joint(s) head"), "{e}");
}

#[test]
fn motion_from_bvh_writes_features_and_joints() {
    let dir = tempfile::tempdir().unwrap();
    let (f, j) = (dir.path().join("f.npy"), dir.path().join("j.npy"));
    let o =
        m2dm(&["motion", "from-bvh", "--bvh", s(&bvh_fixture("pirouette.bvh")), "--out", s(&f), "--joints-out", s(&j)]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("cmu-poser") && stderr(&o).contains("spine2"), "{}", stderr(&o));
    assert_eq!(npy::read_f32(&f).unwrap().shape, [98, 263]);
    assert_eq!(npy::read_f32(&j).unwrap().shape, [98, 22, 3]);
    // An unknown skeleton fails with the joints named; a map file fixes it.
    let text = std::fs::read_to_string(bvh_fixture("mocapbank.bvh")).unwrap();
    let rig = dir.path().join("rig.bvh");
    std::fs::write(&rig, text.replace("Hips", "Root")).unwrap();
    let o = m2dm(&["motion", "from-bvh", "--bvh", s(&rig), "--out", s(&f)]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("unknown skeleton") && stderr(&o).contains("Root, Chest"), "{}", stderr(&o));
    let map = dir.path().join("rig.toml");
    let mut toml = String::from("[joints]\npelvis = \"Root\"\n");
    for (t2m, bvh) in [("hip", "Hip"), ("knee", "Knee"), ("ankle", "Ankle"), ("shoulder", "Shoulder")] {
        toml += &format!("left_{t2m} = \"Left{bvh}\"\nright_{t2m} = \"Right{bvh}\"\n");
    }
    toml += "left_elbow = \"LeftElbow\"\nright_elbow = \"RightElbow\"\nleft_wrist = \"LeftWrist\"\n";
    toml += "right_wrist = \"RightWrist\"\nhead = \"Head\"\n";
    std::fs::write(&map, toml).unwrap();
    let o = m2dm(&["motion", "from-bvh", "--bvh", s(&rig), "--out", s(&f), "--map", s(&map)]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(npy::read_f32(&f).unwrap().shape, [302, 263]);
}

#[test]
fn data_from_bvh_builds_a_dataset_that_data_check_accepts() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("bvh");
    std::fs::create_dir_all(src.join("more")).unwrap();
    for (from, to) in [
        ("pirouette.bvh", "spin_a.bvh"),
        ("pirouette.bvh", "more/spin_b.bvh"),
        ("mocapbank.bvh", "moves_a.bvh"),
        ("mocapbank.bvh", "more/moves_b.bvh"),
    ] {
        std::fs::copy(bvh_fixture(from), src.join(to)).unwrap();
    }
    std::fs::write(src.join("spin_a.txt"), "a person does a pirouette.\nsomeone spins around on one leg.\n").unwrap();
    std::fs::write(src.join("more/spin_b.txt"), "a dancer turns on the spot\n").unwrap();
    std::fs::write(src.join("moves_a.txt"), "a person moves.\na man walks.#a/DET man/NOUN walk/VERB#2.0#5.0\n")
        .unwrap();
    let out = dir.path().join("data");
    // A clip without captions is refused, naming it.
    let args = ["data", "from-bvh", "--bvh-dir", s(&src), "--out", s(&out), "--seed", "1"];
    let o = m2dm(&args);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("moves_b.bvh"), "{}", stderr(&o));
    std::fs::write(src.join("more/moves_b.txt"), "a person stretches\n").unwrap();
    let o = m2dm(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(err.contains("4 clips") && err.contains("2 cmu-poser, 2 mocapbank"), "{err}");
    assert!(err.contains("moves_a (302)"), "the long clips are named: {err}");
    let o = m2dm(&["data", "check", s(&out)]);
    assert!(o.status.success(), "{}\n{}", common::cli::stdout(&o), stderr(&o));
    let texts = std::fs::read_to_string(out.join("texts/spin_a.txt")).unwrap();
    assert_eq!(
        texts.lines().next().unwrap(),
        "a person does a pirouette.#a/DET person/NOUN do/VERB a/DET pirouette/OTHER#0.0#0.0"
    );
    assert!(std::fs::read_to_string(out.join("texts/moves_a.txt")).unwrap().contains("#2.0#5.0"));
    let ids: Vec<String> = ["train", "val", "test"]
        .iter()
        .flat_map(|sp| {
            std::fs::read_to_string(out.join(format!("{sp}.txt")))
                .unwrap()
                .lines()
                .map(str::to_owned)
                .collect::<Vec<_>>()
        })
        .collect();
    assert_eq!(ids.len(), 4);
    // Features and joints match a direct import; again refuses a non-empty output without --force.
    let direct = import_file(&src.join("spin_a.bvh"), None).unwrap();
    let written = npy::read_features(&out.join("new_joint_vecs/spin_a.npy"), 263).unwrap();
    assert_eq!(written, direct.features);
    let o = m2dm(&args);
    assert!(!o.status.success() && stderr(&o).contains("--force"), "{}", stderr(&o));
    // The captions can also come from one file.
    let captions = dir.path().join("captions.tsv");
    std::fs::write(
        &captions,
        "# stem\tcaption\nspin_a\ta spin\nspin_b.bvh\tanother spin\nmoves_a\tmoves\nmoves_b\tmoves too\n",
    )
    .unwrap();
    let o = m2dm(&[&args[..], &["--captions", s(&captions), "--force", "--split", "2,1,1"]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("train 2, val 1, test 1"), "{}", stderr(&o));
    assert_eq!(
        std::fs::read_to_string(out.join("texts/spin_b.txt")).unwrap(),
        "another spin#another/OTHER spin/OTHER#0.0#0.0\n"
    );
    let o = m2dm(&["data", "check", s(&out)]);
    assert!(o.status.success(), "{}", stderr(&o));
}
