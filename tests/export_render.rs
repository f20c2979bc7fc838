//! GIF rendering checked by decoding what it wrote with the `gif` crate: frame count, size and
//! rate, the figure drawn in the chain colours, and a motion that walks more than 5 m staying in
//! frame with either camera.

#![allow(clippy::unwrap_used)] // Tests unwrap: a panic is a failure with its message.

mod common;

use common::cli::{fixture, m2dm, s, stderr};

use m2dm_core::synth::{Action, generate_actions};
use m2dm_core::{Joints, npy};
use m2dm_motion_io::export::render::{CameraMode, RenderOptions, View, encode_gif};

/// A decoded GIF: its size, and per frame the delay (1/100 s) and the composed RGBA image.
struct Decoded {
    width: usize,
    height: usize,
    repeat: gif::Repeat,
    frames: Vec<(u16, Vec<u8>)>,
}

fn decode(bytes: &[u8]) -> Decoded {
    let mut options = gif::DecodeOptions::new();
    options.set_color_output(gif::ColorOutput::RGBA);
    let mut dec = options.read_info(bytes).unwrap();
    let (width, height) = (dec.width() as usize, dec.height() as usize);
    let mut canvas = vec![255u8; width * height * 4];
    let mut frames = Vec::new();
    while let Some(f) = dec.read_next_frame().unwrap() {
        let (left, top, w) = (f.left as usize, f.top as usize, f.width as usize);
        for (i, px) in f.buffer.chunks_exact(4).enumerate() {
            if px[3] == 0 {
                continue;
            }
            let (x, y) = (left + i % w, top + i / w);
            canvas[(y * width + x) * 4..(y * width + x) * 4 + 4].copy_from_slice(px);
        }
        frames.push((f.delay, canvas.clone()));
    }
    Decoded { width, height, repeat: dec.repeat(), frames }
}

/// Which chain colour a pixel has, if it is drawn strongly in one: red (right side), blue (left
/// side) or black (spine). Faded past poses, the floor, the grid and the trajectory are none.
fn chain_colour(px: &[u8]) -> Option<char> {
    let (r, g, b) = (px[0] as i32, px[1] as i32, px[2] as i32);
    if r > 180 && g < 90 && b < 90 {
        Some('r')
    } else if b > 180 && r < 90 && g < 90 {
        Some('b')
    } else if r < 70 && g < 70 && b < 70 {
        Some('k')
    } else {
        None
    }
}

/// A clip that walks more than 5 m: three walks in a row (the first seed whose walks are long enough).
fn long_walk() -> Joints {
    (0..50)
        .map(|seed| generate_actions(&[Action::Walk, Action::Walk, Action::Walk], seed).unwrap().joints)
        .find(|j| {
            let (a, b) = (j.frame(0)[0], j.frame(j.frames() - 1)[0]);
            ((a[0] - b[0]).powi(2) + (a[2] - b[2]).powi(2)).sqrt() > 5.0
        })
        .expect("a synthetic walk of 5 m")
}

/// Every frame shows the figure in red and blue, and no chain-coloured pixel lies within
/// `border` pixels of the edge.
fn assert_figure_in_frame(d: &Decoded, border: usize, what: &str) {
    for (t, (_, img)) in d.frames.iter().enumerate() {
        let mut seen = [false; 2];
        for y in 0..d.height {
            for x in 0..d.width {
                let px = &img[(y * d.width + x) * 4..];
                let Some(c) = chain_colour(px) else { continue };
                let edge = x < border || y < border || x >= d.width - border || y >= d.height - border;
                assert!(!edge, "{what}: frame {t} has a {c} pixel at ({x}, {y}), on the border");
                seen[0] |= c == 'r';
                seen[1] |= c == 'b';
            }
        }
        assert!(seen[0] && seen[1], "{what}: frame {t} shows no red or no blue chain");
    }
}

#[test]
fn the_real_clip_has_every_frame_at_the_size_and_rate() {
    let joints = npy::read_joints(&fixture("012314_joints.npy"), 22).unwrap();
    let options = RenderOptions { size: 128, ..RenderOptions::default() };
    let d = decode(&encode_gif(&joints, &options).unwrap());
    assert_eq!((d.width, d.height), (128, 128));
    assert_eq!(d.frames.len(), 170);
    assert!(d.frames.iter().all(|(delay, _)| *delay == 5), "20 fps is 5/100 s a frame");
    assert_eq!(d.repeat, gif::Repeat::Infinite);
    assert_figure_in_frame(&d, 3, "012314");
    // The figure moves: frames differ.
    assert_ne!(d.frames[0].1, d.frames[100].1);
}

#[test]
fn a_five_metre_walk_stays_in_frame_with_either_camera() {
    let joints = long_walk();
    for camera in [CameraMode::Follow, CameraMode::Fixed] {
        let options = RenderOptions { size: 120, camera, ..RenderOptions::default() };
        // Every projected joint of every frame lies inside the image, margins kept.
        let view = View::fit(&joints, &options).unwrap();
        for t in 0..joints.frames() {
            for p in joints.frame(t) {
                let [x, y] = view.project(t, p.map(f64::from));
                assert!((4.0..116.0).contains(&x) && (4.0..116.0).contains(&y), "{camera:?} frame {t}: ({x}, {y})");
            }
        }
        let d = decode(&encode_gif(&joints, &options).unwrap());
        assert_eq!(d.frames.len(), joints.frames());
        assert_figure_in_frame(&d, 3, &format!("{camera:?}"));
    }
}

#[test]
fn the_title_is_drawn_above_a_smaller_figure() {
    let joints = generate_actions(&[Action::WaveLeftHand], 2).unwrap().joints;
    let plain = RenderOptions { size: 160, ..RenderOptions::default() };
    let titled = RenderOptions { title: Some("a person waves with the left hand".into()), ..plain.clone() };
    let dark_rows = |o: &RenderOptions, rows: usize| {
        let d = decode(&encode_gif(&joints, o).unwrap());
        let img = &d.frames[0].1;
        (0..rows).filter(|y| (0..160).any(|x| chain_colour(&img[(y * 160 + x) * 4..]) == Some('k'))).count()
    };
    assert_eq!(dark_rows(&plain, 6), 0, "nothing is drawn in the top margin without a title");
    assert!(dark_rows(&titled, 14) >= 6, "the title's glyphs are at the top");

    // The figure makes room for the title: it lies below the title and is smaller.
    let extent = |o: &RenderOptions| {
        let v = View::fit(&joints, o).unwrap();
        let ys: Vec<f64> = joints.frame(0).iter().map(|p| v.project(0, p.map(f64::from))[1]).collect();
        (ys.iter().cloned().fold(f64::MAX, f64::min), ys.iter().cloned().fold(f64::MIN, f64::max))
    };
    let (top, bottom) = extent(&titled);
    assert!(top > 14.0, "the figure starts below the title: {top}");
    let (plain_top, plain_bottom) = extent(&plain);
    assert!(bottom - top < plain_bottom - plain_top);
}

#[test]
fn bad_options_and_motions_are_refused() {
    let joints = generate_actions(&[Action::Idle], 1).unwrap().joints;
    let err = |j: &Joints, o: RenderOptions| encode_gif(j, &o).unwrap_err().to_string();
    let e = err(&joints, RenderOptions { size: 16, ..RenderOptions::default() });
    assert!(e.contains("size") && e.contains("16"), "{e}");
    let e = err(&joints, RenderOptions { fps: 0.0, ..RenderOptions::default() });
    assert!(e.contains("fps") && e.contains("positive"), "{e}");
    let e = err(&joints, RenderOptions { fps: 400.0, ..RenderOptions::default() });
    assert!(e.contains("fps"), "{e}");
    let ten = Joints::new(10, vec![[0.0; 3]; 30]).unwrap();
    let e = err(&ten, RenderOptions::default());
    assert!(e.contains("10 joints"), "{e}");
    let mut nan = joints.clone();
    nan.positions[5][1] = f32::NAN;
    let e = err(&nan, RenderOptions::default());
    assert!(e.contains("not finite"), "{e}");
    let empty = Joints::new(22, Vec::new()).unwrap();
    let e = err(&empty, RenderOptions::default());
    assert!(e.contains("no frames"), "{e}");
}

#[test]
fn cli_renders_features_with_a_title_and_refuses_a_tiny_size() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("m.gif");
    let features = fixture("012314_features.npy");
    let o = m2dm(&["motion", "render", "--features", s(&features), "--out", s(&out), "--size", "96", "--title", "hi"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let d = decode(&std::fs::read(&out).unwrap());
    assert_eq!((d.width, d.height, d.frames.len()), (96, 96, 170));

    let tiny = tmp.path().join("tiny.gif");
    let o = m2dm(&["motion", "render", "--features", s(&features), "--out", s(&tiny), "--size", "10"]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(e.contains("size") && e.contains("012314_features.npy"), "{e}");
    assert!(!tiny.exists(), "no output on error");
}
