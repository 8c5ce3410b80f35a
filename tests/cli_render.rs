//! `walker render` and `walker eval --video` through the real binary (GL libraries needed, as
//! README's set-up line installs them).

use std::path::Path;

use crate::support::{Walker, TINY};

const FINAL: &str = "runs/tiny/checkpoints/final.safetensors";
const EARLY: &str = "runs/tiny/checkpoints/step-000000000256.safetensors";

/// A temp dir holding the tiny run's checkpoints.
fn trained() -> Walker {
    let (w, _, _) = Walker::new(&["train", "--config", "tiny.toml"])
        .file("tiny.toml", TINY)
        .status(0);
    w
}

/// The frame count in `wrote OUT: N frames of ...`.
fn frames(stdout: &str) -> usize {
    let line = stdout.lines().next().expect("a summary line");
    let n = line.split(": ").nth(1).and_then(|s| s.split(' ').next());
    n.and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no frame count in {line:?}"))
}

/// The episode lengths in `... return R over N steps` lines.
fn lengths(stdout: &str) -> Vec<usize> {
    stdout
        .lines()
        .filter_map(|l| l.strip_suffix(" steps")?.rsplit(' ').next()?.parse().ok())
        .collect()
}

fn png_files(dir: &Path) -> Vec<Vec<u8>> {
    let mut names: Vec<_> = std::fs::read_dir(dir)
        .expect("frame directory")
        .map(|e| e.unwrap().path())
        .collect();
    names.sort();
    names.iter().map(|p| std::fs::read(p).unwrap()).collect()
}

fn png_size(bytes: &[u8]) -> (u32, u32) {
    let r = png::Decoder::new(std::io::Cursor::new(bytes))
        .read_info()
        .unwrap();
    (r.info().width, r.info().height)
}

#[test]
fn frame_count_follows_steps_and_fps() {
    let args = |fps: &'static str, out: &'static str| {
        [
            "render", FINAL, "-o", out, "--steps", "40", "--fps", fps, "--width", "64", "--height",
            "48",
        ]
    };
    let (w, out, _) = trained().again(&args("125", "at125")).status(0);
    let len = lengths(&out)[0];
    assert!((1..=40).contains(&len), "{out}");
    // One frame per 0.008 s env step at 125 fps ...
    assert_eq!(frames(&out), len, "{out}");
    assert_eq!(png_files(&w.path("at125")).len(), len);
    // ... and at 25 fps one per five steps, plus one for the final state if the episode ended
    // between two.
    let (w, out, _) = w.again(&args("25", "at25")).status(0);
    assert_eq!(frames(&out), len.div_ceil(5), "{out}");
    assert_eq!(png_files(&w.path("at25")).len(), len.div_ceil(5));
    // --seconds limits simulated time: 0.08 s is 10 steps.
    let (_, out, _) = w
        .again(&[
            "render",
            FINAL,
            "-o",
            "s",
            "--seconds",
            "0.08",
            "--width",
            "32",
            "--height",
            "32",
        ])
        .status(0);
    assert_eq!(lengths(&out)[0], len.min(10), "{out}");
}

#[test]
fn frames_are_the_same_bytes_every_time_and_with_either_gl() {
    let args = |out: &'static str, gl: &'static str| {
        [
            "render", FINAL, "-o", out, "--steps", "15", "--width", "96", "--height", "64", "--gl",
            gl,
        ]
    };
    let (w, _, _) = trained().again(&args("a", "egl")).status(0);
    let (w, _, _) = w.again(&args("b", "egl")).status(0);
    let (w, _, _) = w.again(&args("c", "osmesa")).status(0);
    let a = png_files(&w.path("a"));
    assert!(a.len() > 1);
    assert_eq!(png_size(&a[0]), (96, 64));
    assert!(a == png_files(&w.path("b")), "two EGL renders differ");
    assert!(a == png_files(&w.path("c")), "EGL and OSMesa differ");
    assert!(a[0] != a[a.len() - 1], "the walker moved");
}

#[test]
fn a_gif_decodes_with_one_tile_per_checkpoint() {
    let (w, out, _) = trained()
        .again(&[
            "render", EARLY, FINAL, "-o", "two.gif", "--steps", "30", "--width", "80", "--height",
            "60",
        ])
        .status(0);
    let file = std::fs::File::open(w.path("two.gif")).unwrap();
    let mut opts = gif::DecodeOptions::new();
    opts.set_color_output(gif::ColorOutput::RGBA);
    let mut d = opts.read_info(file).expect("a GIF");
    assert_eq!((d.width(), d.height()), (160, 60), "two tiles side by side");
    let mut n = 0;
    while let Some(f) = d.read_next_frame().unwrap() {
        assert_eq!(f.delay, 4, "25 fps is a 4/100 s delay");
        n += 1;
    }
    assert_eq!(n, frames(&out), "{out}");
    assert_eq!(
        lengths(&out).len(),
        2,
        "each checkpoint's episode is reported: {out}"
    );
    assert!(!w.path("two.gif.part").exists());
}

/// Issue 27 #19: two tiles are divided by a line (the columns either side of the seam are
/// the divider's grey, their neighbours are not), and the sky of a `fast` render is not black.
#[test]
fn tiles_have_a_divider_and_fast_renders_a_sky() {
    let (w, _, _) = trained()
        .again(&[
            "render", EARLY, FINAL, "-o", "tiles", "--steps", "2", "--width", "120", "--height",
            "90",
        ])
        .status(0);
    let png = &png_files(&w.path("tiles"))[0];
    let mut r = png::Decoder::new(std::io::Cursor::new(png.as_slice()))
        .read_info()
        .unwrap();
    let mut rgb = vec![0; r.output_buffer_size().unwrap()];
    r.next_frame(&mut rgb).unwrap();
    let (fw, fh) = (240, 90);
    assert_eq!(rgb.len(), 3 * fw * fh);
    let px = |x: usize, y: usize| &rgb[3 * (y * fw + x)..3 * (y * fw + x) + 3];
    let column_is = |x: usize, c: [u8; 3]| (0..fh).all(|y| px(x, y) == c);
    let grey = [235, 235, 235];
    assert!(column_is(119, grey) && column_is(120, grey), "no divider");
    assert!(
        !column_is(117, grey) && !column_is(122, grey),
        "a divider 6 px wide?"
    );
    // The top row is sky in both tiles: blue, not black.
    for x in (0..fw).filter(|x| !(118..122).contains(x)) {
        let p = px(x, 0);
        assert!(p[2] > 100 && p[2] > p[0], "sky at ({x}, 0) is {p:?}");
    }
}

#[test]
fn an_mp4_has_one_h264_track_with_a_sample_per_frame() {
    let (w, out, _) = trained()
        .again(&[
            "render", FINAL, "-o", "v.mp4", "--steps", "40", "--width", "96", "--height", "64",
        ])
        .status(0);
    let path = w.path("v.mp4");
    let size = std::fs::metadata(&path).unwrap().len();
    let reader = mp4::Mp4Reader::read_header(std::fs::File::open(&path).unwrap(), size)
        .expect("MP4 boxes parse");
    assert_eq!(reader.tracks().len(), 1);
    let track = reader.tracks().values().next().unwrap();
    assert_eq!(track.media_type().unwrap(), mp4::MediaType::H264);
    assert_eq!((track.width(), track.height()), (96, 64));
    let n = frames(&out);
    assert_eq!(track.sample_count() as usize, n, "{out}");
    let seconds = track.duration().as_secs_f64();
    assert!(
        (seconds - n as f64 * 0.008).abs() < 1e-3,
        "{seconds} s for {n} frames"
    );
    // The stream decodes: every sample gives a 96×64 picture (OpenH264's decoder, fed
    // Annex-B: the parameter sets, then each sample's NAL units with start codes).
    let (sps, pps) = (
        track.sequence_parameter_set().unwrap().to_vec(),
        track.picture_parameter_set().unwrap().to_vec(),
    );
    let mut reader = reader;
    let mut dec = openh264::decoder::Decoder::new().unwrap();
    let mut decoded = 0;
    for id in 1..=n as u32 {
        let sample = reader.read_sample(1, id).unwrap().expect("sample");
        let mut annex_b = Vec::new();
        if id == 1 {
            for ps in [&sps, &pps] {
                annex_b.extend_from_slice(&[0, 0, 0, 1]);
                annex_b.extend_from_slice(ps);
            }
        }
        let mut rest = &sample.bytes[..];
        while rest.len() > 4 {
            let len = u32::from_be_bytes(rest[..4].try_into().unwrap()) as usize;
            annex_b.extend_from_slice(&[0, 0, 0, 1]);
            annex_b.extend_from_slice(&rest[4..4 + len]);
            rest = &rest[4 + len..];
        }
        if let Some(pic) = dec.decode(&annex_b).expect("H.264 decodes") {
            use openh264::formats::YUVSource;
            assert_eq!(pic.dimensions(), (96, 64));
            decoded += 1;
        }
    }
    assert_eq!(decoded, n, "every sample is a picture");
    if let Ok(p) = std::process::Command::new("ffprobe")
        .args([
            "-v",
            "error",
            "-count_frames",
            "-show_entries",
            "stream=nb_read_frames,codec_name",
        ])
        .arg(&path)
        .output()
    {
        let text = String::from_utf8_lossy(&p.stdout);
        assert!(
            text.contains("h264") && text.contains(&format!("nb_read_frames={n}")),
            "{text}"
        );
    }
}

#[test]
fn a_missing_gl_library_is_one_line_that_names_the_packages() {
    let w = trained().again(&["render", FINAL, "-o", "v.mp4"]);
    let out = w
        .command()
        .env("WALKER_GL_LIBRARY", "/nonexistent/libEGL.so.1")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(
        stderr.contains("/nonexistent/libEGL.so.1")
            && stderr.contains("apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6"),
        "{stderr}"
    );
    assert!(!w.path("v.mp4").exists() && !w.path("v.mp4.part").exists());
}

#[test]
fn a_bad_checkpoint_fails_as_in_eval_and_bad_arguments_exit_2() {
    let w = Walker::new(&["eval", "bad.safetensors"]).file("bad.safetensors", "not a checkpoint");
    let (w, _, eval_err) = w.status(2);
    let (w, _, render_err) = w
        .again(&["render", "bad.safetensors", "-o", "v.mp4"])
        .status(2);
    assert_eq!(render_err, eval_err);
    assert!(!w.path("v.mp4").exists() && !w.path("v.mp4.part").exists());
    let mut w = trained();
    for (args, says) in [
        (vec!["render", FINAL, "-o", "v.avi"], "use OUT.mp4, OUT.gif"),
        (
            vec!["render", FINAL, "-o", "v.mp4", "--width", "101"],
            "even width",
        ),
        (
            vec!["render", FINAL, "-o", "v.gif", "--fps", "100"],
            "too fast for a GIF",
        ),
        (
            vec!["render", FINAL, "-o", "v.mp4", "--episodes", "0"],
            "--episodes",
        ),
    ] {
        w = w.again(&args);
        let out = w.output();
        let stderr = String::from_utf8_lossy(&out.stderr).to_string();
        assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(
            stderr.contains(says) && stderr.lines().count() == 1,
            "{stderr}"
        );
    }
    let out = w
        .again(&["render", FINAL, "-o", "v.mp4"])
        .command()
        .env("MUJOCO_GL", "glfw")
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("MUJOCO_GL=egl"));
}

#[test]
fn the_video_shows_the_return_eval_reports() {
    let (w, json, _) = trained()
        .again(&[
            "eval", FINAL, "-n", "1", "--seed", "7", "--json", "--video", "videos",
        ])
        .status(0);
    let v: serde_json::Value = serde_json::from_str(&json).expect("json");
    let ret = v[0]["returns"][0].as_f64().unwrap();
    let video = w.path("videos/tiny-final.mp4");
    assert!(video.is_file(), "eval --video wrote no {}", video.display());
    let (_, out, _) = w
        .again(&[
            "render", FINAL, "-o", "r", "--seed", "7", "--width", "32", "--height", "32",
        ])
        .status(0);
    assert!(
        out.contains(&format!("return {ret:.1} over")),
        "eval says {ret}: {out}"
    );
}
