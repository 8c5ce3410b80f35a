//! `walker watch` through the real binary: without a display it says so in one line; under a
//! real X server (Xvfb) it shows the walker in a window, follows a run's newest checkpoint,
//! and stops cleanly on Ctrl-C.
//!
//! The screenshot is the X server's own framebuffer: `Xvfb -fbdir DIR` keeps the screen (the
//! root window and everything on it) in DIR/Xvfb_screen0, an XWD image. Without Xvfb the
//! windowed test prints why and passes, unless `WALKER_REQUIRE_DISPLAY=1` (as in .ci/run),
//! when it fails.

use std::io::{BufRead, BufReader, Read};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{channel, Receiver};
use std::time::{Duration, Instant};

use crate::support::{Walker, TINY};

const FINAL: &str = "runs/tiny/checkpoints/final.safetensors";

fn trained() -> Walker {
    let (w, _, _) = Walker::new(&["train", "--config", "tiny.toml"])
        .file("tiny.toml", TINY)
        .status(0);
    w
}

/// `walker ARGS` in the trained run's temp dir.
fn walker(w: &Walker, args: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_walker"));
    c.args(args).current_dir(w.dir.path());
    c
}

#[test]
fn without_a_display_watch_says_so_in_one_line() {
    let w = trained();
    for display in [None, Some(""), Some(":65500")] {
        let mut cmd = walker(&w, &["watch", FINAL, "--episodes", "1"]);
        match display {
            None => cmd.env_remove("DISPLAY"),
            Some(d) => cmd.env("DISPLAY", d),
        };
        let out = cmd.output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{display:?}: {err}");
        let lines: Vec<&str> = err.lines().collect();
        assert_eq!(lines.len(), 1, "{display:?}: {err}");
        let want = match display {
            Some(":65500") => "no X server answers on display :65500",
            _ => "no display: DISPLAY is not set",
        };
        assert!(lines[0].contains(want), "{err}");
        assert!(
            lines[0].contains("xvfb-run") && lines[0].contains("walker render"),
            "{err}"
        );
    }
    // A path that is neither a checkpoint nor a run is bad input (2), said before the display.
    let out = walker(&w, &["watch", "nowhere"])
        .env_remove("DISPLAY")
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("no such checkpoint or run directory"), "{err}");
}

/// An XWD image: the server's screen.
struct Screen {
    width: usize,
    height: usize,
    /// RGB bytes, rows from the top.
    rgb: Vec<u8>,
}

/// Parses an XWD file (X11's window dump: a header of 25 32-bit fields, the window name, the
/// colour map, then the pixels) of a TrueColor screen.
fn xwd(bytes: &[u8]) -> Option<Screen> {
    let field = |i: usize, be: bool| -> Option<u32> {
        let b: [u8; 4] = bytes.get(4 * i..4 * i + 4)?.try_into().ok()?;
        Some(if be {
            u32::from_be_bytes(b)
        } else {
            u32::from_le_bytes(b)
        })
    };
    // The header says its byte order by its version field (7).
    let be = field(1, true)? == 7;
    let f = |i| field(i, be);
    let (header, width, height) = (f(0)? as usize, f(4)? as usize, f(5)? as usize);
    let (lsb_pixels, bpp, line) = (f(7)? == 0, f(11)? as usize, f(12)? as usize);
    let (rmask, gmask, bmask) = (f(14)?, f(15)?, f(16)?);
    let ncolors = f(19)? as usize;
    if bpp != 32 || width == 0 || height == 0 {
        return None;
    }
    let data = bytes.get(header + 12 * ncolors..)?;
    let channel = |p: u32, mask: u32| ((p & mask) >> mask.trailing_zeros()) as u8;
    let mut rgb = Vec::with_capacity(3 * width * height);
    for y in 0..height {
        for x in 0..width {
            let b: [u8; 4] = data
                .get(y * line + 4 * x..y * line + 4 * x + 4)?
                .try_into()
                .ok()?;
            let p = if lsb_pixels {
                u32::from_le_bytes(b)
            } else {
                u32::from_be_bytes(b)
            };
            rgb.extend([channel(p, rmask), channel(p, gmask), channel(p, bmask)]);
        }
    }
    Some(Screen { width, height, rgb })
}

/// What the screen shows: pixels of the walker's tan body, of the blue sky, and the number of
/// distinct colours.
fn census(s: &Screen) -> (usize, usize, usize) {
    let mut colours = std::collections::HashSet::new();
    let (mut tan, mut sky) = (0, 0);
    for p in s.rgb.chunks_exact(3) {
        let (r, g, b) = (p[0] as i32, p[1] as i32, p[2] as i32);
        // As lit in `fast` (sky gradient, shadows): the right leg's tan reads about
        // (99, 73, 45) in the light, the sky above the horizon about (65, 90, 122).
        tan += (r > b + 40 && r > 60 && g > b) as usize;
        sky += (b > r + 40 && b > 100) as usize;
        colours.insert([p[0], p[1], p[2]]);
    }
    (tan, sky, colours.len())
}

/// Lines of a child's stdout, as they come.
fn lines_of(child: &mut Child) -> Receiver<String> {
    let out = child.stdout.take().unwrap();
    let (tx, rx) = channel();
    std::thread::spawn(move || {
        for line in BufReader::new(out).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    rx
}

/// Waits up to `secs` for a line containing `want`, keeping every line seen in `seen`.
fn wait_for(rx: &Receiver<String>, want: &str, secs: u64, seen: &mut Vec<String>) -> bool {
    let deadline = Instant::now() + Duration::from_secs(secs);
    while let Some(left) = deadline.checked_duration_since(Instant::now()) {
        match rx.recv_timeout(left) {
            Ok(line) => {
                let hit = line.contains(want);
                seen.push(line);
                if hit {
                    return true;
                }
            }
            Err(_) => return false,
        }
    }
    false
}

/// An Xvfb server on a display it picks itself (`-displayfd`), killed when dropped.
struct Xvfb {
    child: Child,
    display: String,
    screen: std::path::PathBuf,
    _fb: tempfile::TempDir,
}

impl Drop for Xvfb {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Starts Xvfb, or says why it cannot be (not installed).
fn xvfb() -> Result<Xvfb, String> {
    let fb = tempfile::tempdir().unwrap();
    let mut child = Command::new("Xvfb")
        .args([
            "-displayfd",
            "1",
            "-nolisten",
            "tcp",
            "-screen",
            "0",
            "480x360x24",
        ])
        .arg("-fbdir")
        .arg(fb.path())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .map_err(|e| format!("cannot run Xvfb: {e}"))?;
    let mut out = child.stdout.take().unwrap();
    let mut number = String::new();
    let mut byte = [0u8];
    while out.read(&mut byte).map_err(|e| e.to_string())? == 1 && byte[0] != b'\n' {
        number.push(byte[0] as char);
    }
    let number = number.trim().to_string();
    if number.is_empty() {
        let _ = child.kill();
        return Err("Xvfb started but named no display".into());
    }
    Ok(Xvfb {
        child,
        display: format!(":{number}"),
        screen: fb.path().join("Xvfb_screen0"),
        _fb: fb,
    })
}

fn screenshot(x: &Xvfb) -> Screen {
    let bytes = std::fs::read(&x.screen).expect("Xvfb's screen file");
    xwd(&bytes).expect("an XWD image of a 24-bit screen")
}

#[test]
fn watch_shows_the_walker_in_a_window_follows_the_run_and_stops_on_ctrl_c() {
    let required = std::env::var("WALKER_REQUIRE_DISPLAY").is_ok_and(|v| v == "1");
    let x = match xvfb() {
        Ok(x) => x,
        Err(why) => {
            assert!(!required, "WALKER_REQUIRE_DISPLAY=1 but {why}");
            eprintln!(
                "skipping the windowed watch test: {why}; `apt-get install xvfb` (README's \
                 set-up line) runs it"
            );
            return;
        }
    };
    let w = trained();
    // The run shows its early checkpoint first; the final one "arrives" while it is watched.
    let ck = w.path("runs/tiny/checkpoints");
    let aside = w.path("final.aside");
    std::fs::rename(ck.join("final.safetensors"), &aside).unwrap();
    let blank = census(&screenshot(&x));
    assert_eq!(
        (blank.0, blank.1),
        (0, 0),
        "the empty screen shows no walker"
    );

    let mut child = walker(
        &w,
        &[
            "watch",
            "runs/tiny",
            "--width",
            "320",
            "--height",
            "240",
            "--steps",
            "50",
        ],
    )
    .env("DISPLAY", &x.display)
    .stdout(Stdio::piped())
    .stderr(Stdio::piped())
    .spawn()
    .unwrap();
    let rx = lines_of(&mut child);
    let mut seen = Vec::new();
    if !wait_for(&rx, "showing ", 180, &mut seen) {
        let _ = child.kill();
        let mut err = String::new();
        child
            .stderr
            .take()
            .unwrap()
            .read_to_string(&mut err)
            .unwrap();
        panic!("no window on {}: {seen:?}; stderr: {err}", x.display);
    }
    assert!(
        !seen[0].contains("final") && seen[0].contains("320×240"),
        "{seen:?}"
    );

    // The window shows the walker on the sky: poll the screen until it does.
    let deadline = Instant::now() + Duration::from_secs(60);
    let (mut tan, mut sky, mut colours) = (0, 0, 0);
    while Instant::now() < deadline {
        let s = screenshot(&x);
        assert_eq!((s.width, s.height), (480, 360));
        (tan, sky, colours) = census(&s);
        if tan > 100 && sky > 2000 && colours > 50 {
            break;
        }
        std::thread::sleep(Duration::from_millis(300));
    }
    assert!(
        tan > 100 && sky > 2000 && colours > 50,
        "the screen shows {tan} walker and {sky} sky pixels in {colours} colours"
    );

    // The newer checkpoint is picked up between episodes.
    assert!(wait_for(&rx, "episode 1:", 60, &mut seen), "{seen:?}");
    std::fs::copy(&aside, ck.join("final.safetensors")).unwrap();
    assert!(
        wait_for(
            &rx,
            "showing runs/tiny/checkpoints/final.safetensors",
            60,
            &mut seen
        ),
        "the final checkpoint was not picked up: {seen:?}"
    );
    assert!(wait_for(&rx, "(tiny final", 60, &mut seen), "{seen:?}");

    // Ctrl-C: a clean stop, exit 0, with a closing line.
    let pid = child.id().to_string();
    assert!(Command::new("kill")
        .args(["-INT", &pid])
        .status()
        .unwrap()
        .success());
    let deadline = Instant::now() + Duration::from_secs(30);
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(Instant::now() < deadline, "watch did not stop on Ctrl-C");
        std::thread::sleep(Duration::from_millis(100));
    };
    let mut err = String::new();
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut err)
        .unwrap();
    assert!(status.success(), "{status}: {err}");
    wait_for(&rx, "stopped (Ctrl-C) after", 10, &mut seen);
    assert!(
        seen.last()
            .is_some_and(|l| l.starts_with("stopped (Ctrl-C) after ")),
        "{seen:?}"
    );
}
