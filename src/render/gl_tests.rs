//! What the camera shows, checked on the pixels (these tests need the GL libraries of README's
//! set-up line; CI installs them).
//!
//! The walker is found by its colours: the torso and right leg are tan (0.85, 0.62, 0.38), red
//! well above blue; the left leg is purple. The blue-grey floor, the blue sky and white text
//! are all far less saturated. Shading changes the tone, not the order of the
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

/// Any body pixel: tan or purple (red at least blue, well above green or blue; the sky's blue
/// is above its red).
fn body(rgb: &[u8], w: usize) -> (usize, f64, f64) {
    pixels(rgb, w, |r, g, b| {
        r > 90 && r + 10 >= b && (r - g > 50 || r - b > 60)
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
/// 0.008 s steps: both cameras keep it in the middle of every frame, the wide one smaller but
/// still a good part of the tile (issue 27 #19: it used to be a fixed view in which the walker
/// stood ~60 px tall at the left edge, then left the picture).
#[test]
fn both_cameras_keep_the_walker_in_frame_for_a_whole_episode() {
    let _one = GL.lock().unwrap_or_else(|e| e.into_inner());
    let (w, h) = (96, 96);
    let m = model(w, h);
    let gl = GlContext::new(None).unwrap();
    let mut r = Renderer::new(&m, &gl, Quality::Fast, 100).unwrap();
    let mut d = Data::new(&m).unwrap();
    for step in 0..=1000 {
        d.qpos_mut()[0] = 4.0 * 0.008 * step as f64;
        d.forward().unwrap();
        let track = CameraKind::Track.view(&d);
        let (n, x, _) = body(&frame(&mut r, &mut d, track), w);
        assert!(n > 30, "step {step}: {n} walker pixels");
        assert!((x - 0.5).abs() < 0.1, "step {step}: walker at x = {x:.2}");
        if step % 100 == 0 {
            let wide = CameraKind::Wide.view(&d);
            let (nw, xw, _) = body(&frame(&mut r, &mut d, wide), w);
            assert!(
                nw > 15 && nw < n,
                "step {step}: {nw} walker pixels wide, {n} tracked"
            );
            assert!((xw - 0.5).abs() < 0.1, "step {step}: wide at x = {xw:.2}");
        }
    }
}

/// The walker's height in the wide view: rows holding a body pixel, as a fraction of the tile.
#[test]
fn the_wide_camera_shows_the_walker_a_good_part_of_the_tile_high() {
    let _one = GL.lock().unwrap_or_else(|e| e.into_inner());
    let (w, h) = (240, 240);
    let m = model(w, h);
    let gl = GlContext::new(None).unwrap();
    let mut r = Renderer::new(&m, &gl, Quality::Fast, 100).unwrap();
    let mut d = Data::new(&m).unwrap();
    d.qpos_mut()[0] = 7.0;
    d.forward().unwrap();
    let view = CameraKind::Wide.view(&d);
    let rgb = frame(&mut r, &mut d, view);
    let rows: Vec<usize> = rgb
        .chunks_exact(3 * w)
        .enumerate()
        .filter(|(_, row)| row.chunks_exact(3).any(|p| body(p, 1).0 == 1))
        .map(|(y, _)| y)
        .collect();
    let tall = rows.last().unwrap() - rows.first().unwrap();
    assert!(
        tall > h / 5 && tall < h / 2,
        "the walker is {tall} px tall in a {h} px tile"
    );
}

/// `fast` renders draw the sky and shadows (issue 27 #19: the sky was solid black).
#[test]
fn fast_renders_have_a_sky_and_shadows() {
    let _one = GL.lock().unwrap_or_else(|e| e.into_inner());
    let (w, h) = (120, 120);
    let m = model(w, h);
    let gl = GlContext::new(None).unwrap();
    let mut r = Renderer::new(&m, &gl, Quality::Fast, 100).unwrap();
    let mut d = Data::new(&m).unwrap();
    d.forward().unwrap();
    let view = CameraKind::Track.view(&d);
    let rgb = frame(&mut r, &mut d, view);
    // The top rows are sky: blue above red, and nowhere near black.
    for p in rgb[..3 * w * 5].chunks_exact(3) {
        let (r, g, b) = (p[0] as i32, p[1] as i32, p[2] as i32);
        assert!(b > r + 20 && r + g + b > 120, "sky pixel {p:?}");
    }
    // The shadow: with the walker lifted 50 m up (out of the picture and of the light's way),
    // pixels that are not the walker in either frame get lighter. Without shadows (and `fast`
    // has no reflections) nothing but the walker's own pixels would change.
    d.qpos_mut()[1] += 50.0;
    d.forward().unwrap();
    let lifted = frame(&mut r, &mut d, view);
    let is_body = |p: &[u8]| body(p, 1).0 == 1;
    let shaded = rgb
        .chunks_exact(3)
        .zip(lifted.chunks_exact(3))
        .filter(|(a, b)| !is_body(a) && !is_body(b))
        .filter(|(a, b)| {
            let sum = |p: &[u8]| p.iter().map(|&c| c as i32).sum::<i32>();
            sum(a) + 30 < sum(b)
        })
        .count();
    assert!(shaded > 30, "{shaded} floor pixels in the walker's shadow");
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

/// The overlay of a 160 px tile, found as the pixels it changes: under 40% of the tile (issue
/// 27 #20: it covered ~60%; MuJoCo 2.2 has no font smaller than its normal one), with the label whole, so the text stops short of the
/// tile's right edge instead of running off it.
#[test]
fn a_small_tiles_overlay_covers_a_corner_and_fits() {
    use super::overlay::{font_scale, lay_out, Status};
    let _one = GL.lock().unwrap_or_else(|e| e.into_inner());
    let (w, h) = (160, 160);
    let m = model(w, h);
    let gl = GlContext::new(None).unwrap();
    let mut r = Renderer::new(&m, &gl, Quality::Fast, font_scale(w, h)).unwrap();
    let mut d = Data::new(&m).unwrap();
    d.forward().unwrap();
    let view = CameraKind::Track.view(&d);
    let plain = frame(&mut r, &mut d, view);
    let status = Status {
        label: "charaja-1 final (1M)",
        steps: 1000,
        end: " (end)",
        time: 8.0,
        speed: -4.71,
        ret: -3517.2,
        episode: Some((2, 3)),
    };
    let (left, right) = lay_out(&status, w, &|t: &str| r.text_width(t));
    assert!(left.starts_with("charaja-1"), "{left:?}");
    r.draw(&mut d, view, full(w, h), Some((&left, &right)))
        .unwrap();
    let mut text = vec![0; 3 * w * h];
    r.read_rgb(&mut text).unwrap();
    let (mut x1, mut y1, mut n) = (0, 0, 0);
    for (i, (a, b)) in plain.chunks_exact(3).zip(text.chunks_exact(3)).enumerate() {
        if a != b {
            (x1, y1, n) = (x1.max(i % w), y1.max(i / w), n + 1);
        }
    }
    assert!(n > 100, "the overlay changed only {n} pixels");
    let covered = (x1 + 1) * (y1 + 1);
    assert!(
        covered * 10 < 4 * w * h,
        "the overlay's box reaches ({x1}, {y1}): {}% of the tile",
        100 * covered / (w * h)
    );
    assert!(x1 + 3 < w, "the text runs to x = {x1}, the tile's edge");
    // The measure the layout used is the font's: the longest line ends where the text does.
    let widest = r.text_width(&left);
    assert!(
        widest <= x1 + 1 && x1 < widest + 3 * r.text_width("M"),
        "lines measured {widest} px, the text ends at {x1}"
    );
}
