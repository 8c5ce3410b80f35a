//! What the camera shows, checked on the pixels (these tests need the GL libraries of README's
//! set-up line; CI installs them).
//!
//! The walker is found by its colours: the torso and right leg are tan (0.85, 0.62, 0.38), red
//! well above blue; the left leg is purple. The blue-grey floor, the black background and
//! white text are all far less saturated. Shading changes the tone, not the order of the
//! channels.

use std::sync::Mutex;

use super::scene::{dressed_builtin, CameraKind};
use crate::env::BUILTIN_MODEL_NAME;
use crate::mujoco::{Data, GlContext, Model, Quality, Rect, Renderer, View};

/// MuJoCo's GL loader fills process-global function pointers in `mjr_makeContext`: one GL test
/// at a time.
static GL: Mutex<()> = Mutex::new(());

fn model(w: usize, h: usize) -> Model {
    let mut m = Model::from_xml_str(&dressed_builtin(), BUILTIN_MODEL_NAME).unwrap();
    m.prepare_offscreen(w, h, Quality::Fast).unwrap();
    m
}

fn full(w: usize, h: usize) -> Rect {
    Rect {
        left: 0,
        bottom: 0,
        width: w,
        height: h,
    }
}

/// Renders `data` from `view` and returns the RGB frame.
fn frame(r: &mut Renderer<'_>, data: &mut Data<'_>, view: View) -> Vec<u8> {
    let (w, h) = r.size();
    r.draw(data, view, full(w, h), None).unwrap();
    let mut rgb = vec![0; 3 * w * h];
    r.read_rgb(&mut rgb).unwrap();
    rgb
}

/// Count and centroid `(x, y)` (fractions of the width and height, y from the top) of the
/// pixels that `pick` selects.
fn pixels(rgb: &[u8], w: usize, pick: impl Fn(i32, i32, i32) -> bool) -> (usize, f64, f64) {
    let h = rgb.len() / 3 / w;
    let (mut n, mut sx, mut sy) = (0usize, 0.0, 0.0);
    for (i, p) in rgb.chunks_exact(3).enumerate() {
        if pick(p[0] as i32, p[1] as i32, p[2] as i32) {
            n += 1;
            sx += (i % w) as f64;
            sy += (i / w) as f64;
        }
    }
    let c = n.max(1) as f64;
    (n, sx / c / w as f64, sy / c / h as f64)
}

/// Tan pixels: the torso (and the right leg, when the left one does not hide it).
fn tan(rgb: &[u8], w: usize) -> (usize, f64, f64) {
    pixels(rgb, w, |r, _, b| r > b + 60 && r > 90)
}

/// Any body pixel: tan or purple.
fn body(rgb: &[u8], w: usize) -> (usize, f64, f64) {
    pixels(rgb, w, |r, g, b| {
        r.max(g).max(b) - r.min(g).min(b) > 60 && r > 90
    })
}

#[test]
fn frames_of_a_fixed_state_are_the_same_bytes_in_a_fresh_context() {
    let _one = GL.lock().unwrap_or_else(|e| e.into_inner());
    let m = model(160, 120);
    let mut d = Data::new(&m).unwrap();
    d.forward().unwrap();
    let view = CameraKind::Track.view(&d);
    let first = {
        let gl = GlContext::new(None).unwrap();
        let mut r = Renderer::new(&m, &gl, Quality::Fast, 100).unwrap();
        frame(&mut r, &mut d, view)
    };
    let gl = GlContext::new(None).unwrap();
    let mut r = Renderer::new(&m, &gl, Quality::Fast, 100).unwrap();
    assert!(
        first == frame(&mut r, &mut d, view),
        "same state, same bytes"
    );
    // Not trivially so: another state gives another frame.
    d.qpos_mut()[3] = -1.0;
    d.forward().unwrap();
    assert!(first != frame(&mut r, &mut d, view));
}

#[test]
fn the_torso_is_where_the_tracking_camera_looks() {
    let _one = GL.lock().unwrap_or_else(|e| e.into_inner());
    let (w, h) = (200, 200);
    let m = model(w, h);
    let gl = GlContext::new(None).unwrap();
    let mut r = Renderer::new(&m, &gl, Quality::Fast, 100).unwrap();
    let mut d = Data::new(&m).unwrap();
    d.forward().unwrap();
    let view = CameraKind::Track.view(&d);
    let rgb = frame(&mut r, &mut d, view);
    let distinct: std::collections::HashSet<&[u8]> = rgb.chunks_exact(3).collect();
    assert!(
        distinct.len() > 50,
        "a blank frame: {} colours",
        distinct.len()
    );
    let (n, x, y) = tan(&rgb, w);
    // Side on, the left leg hides the right one, so the tan pixels are the torso: 0.4 m long,
    // centred at 1.25 m, which at 4 m away is just above the look-at height of 1.15 m, so
    // just above the image centre, and centred left-right.
    assert!(n > 60, "only {n} torso pixels");
    assert!((x - 0.5).abs() < 0.03, "torso centred at x = {x:.3}");
    assert!(y > 0.38 && y < 0.5, "torso centred at y = {y:.3}");
    let (all, _, below) = body(&rgb, w);
    assert!(
        all > n + 30 && below > y,
        "the legs ({all} pixels) hang below the torso"
    );
    // Looking 1.5 m further on moves the walker left in the picture.
    let mut ahead = CameraKind::Track.view(&d);
    ahead.lookat[0] += 1.5;
    let (_, x2, _) = tan(&frame(&mut r, &mut d, ahead), w);
    assert!(x2 < x - 0.2, "x moved from {x:.3} to {x2:.3}");
}

/// A walker carried along at 4 m/s (a trained policy's pace) for a 1000-step episode of
/// 0.008 s steps: the tracking camera keeps it in the middle of every frame, while the fixed
/// wide view loses it after ten metres or so.
#[test]
fn the_tracking_camera_keeps_the_walker_in_frame_for_a_whole_episode() {
    let _one = GL.lock().unwrap_or_else(|e| e.into_inner());
    let (w, h) = (96, 96);
    let m = model(w, h);
    let gl = GlContext::new(None).unwrap();
    let mut r = Renderer::new(&m, &gl, Quality::Fast, 100).unwrap();
    let mut d = Data::new(&m).unwrap();
    let mut wide_lost = 0;
    for step in 0..=1000 {
        d.qpos_mut()[0] = 4.0 * 0.008 * step as f64;
        d.forward().unwrap();
        let track = CameraKind::Track.view(&d);
        let (n, x, _) = body(&frame(&mut r, &mut d, track), w);
        assert!(n > 30, "step {step}: {n} walker pixels");
        assert!((x - 0.5).abs() < 0.1, "step {step}: walker at x = {x:.2}");
        if step % 50 == 0 {
            let wide = CameraKind::Wide.view(&d);
            let (n, _, _) = body(&frame(&mut r, &mut d, wide), w);
            wide_lost += (n == 0) as usize;
        }
    }
    assert!(
        wide_lost > 5,
        "the fixed view lost the walker in {wide_lost} of 21 checks"
    );
}

#[test]
fn a_viewport_outside_the_buffer_or_a_foreign_model_is_an_error() {
    let _one = GL.lock().unwrap_or_else(|e| e.into_inner());
    let m = model(64, 64);
    let other = model(64, 64);
    let gl = GlContext::new(None).unwrap();
    let mut r = Renderer::new(&m, &gl, Quality::Fast, 100).unwrap();
    let mut d = Data::new(&m).unwrap();
    let view = CameraKind::Track.view(&d);
    let e = r.draw(&mut d, view, full(65, 64), None).unwrap_err();
    assert!(e.to_string().contains("outside the 64×64 buffer"), "{e}");
    let mut foreign = Data::new(&other).unwrap();
    let e = r.draw(&mut foreign, view, full(64, 64), None).unwrap_err();
    assert!(e.to_string().contains("another model"), "{e}");
    let mut small = vec![0; 10];
    assert!(r.read_rgb(&mut small).is_err());
}
