//! A window on the X display that shows frames as they are made: `walker watch`'s screen.
//!
//! Frames are drawn offscreen by MuJoCo as for a video and blitted into the window by
//! [`minifb`], which opens `libX11` and `libXcursor` with `dlopen` when a window is made (so,
//! as with GL, the `walker` binary links no display library and `train` never needs one).
//! Under Wayland, the X server that the desktop runs for X programs (XWayland) serves it.

/// The Debian packages of the libraries minifb opens.
pub(crate) const X11_PACKAGES: &str = "libx11-6 libxcursor1";

/// The one-line fix for every "no window" error.
const HOW_TO: &str = "run it under a virtual X server (`xvfb-run -a walker watch ...`) or write \
                      a video instead (`walker render CKPT -o walk.mp4`)";

/// An open window showing RGB frames of a fixed size.
pub(crate) struct Window {
    window: minifb::Window,
    pixels: Vec<u32>,
    width: usize,
    height: usize,
}

/// Why no window could be opened, in one line: what is missing and how to go on.
pub(crate) fn no_window(display: Option<&str>, reason: &str) -> anyhow::Error {
    let what = match display {
        None => "no display: DISPLAY is not set".to_string(),
        Some(d) if reason.contains("XOpenDisplay") => {
            format!("no X server answers on display {d}")
        }
        Some(_) if reason.contains("load") => format!(
            "the X11 libraries could not be loaded ({reason}); install them with `apt-get \
             install {X11_PACKAGES}`"
        ),
        Some(d) => format!("no window on display {d}: {reason}"),
    };
    anyhow::anyhow!("cannot open a window: {what}; {HOW_TO}")
}

impl Window {
    /// Opens a `width` × `height` window titled `title` on `$DISPLAY`.
    pub(crate) fn open(title: &str, width: usize, height: usize) -> anyhow::Result<Window> {
        let display = display()?;
        let mut window =
            minifb::Window::new(title, width, height, minifb::WindowOptions::default())
                .map_err(|e| no_window(Some(&display), &e.to_string()))?;
        // walker paces frames itself (to the simulation's clock), so minifb must not sleep.
        window.set_target_fps(0);
        Ok(Window {
            window,
            pixels: vec![0; width * height],
            width,
            height,
        })
    }

    /// Shows one frame (`[height, width, 3]` RGB bytes, rows from the top) and handles the
    /// window's events.
    pub(crate) fn show(&mut self, rgb: &[u8]) -> anyhow::Result<()> {
        debug_assert_eq!(rgb.len(), 3 * self.pixels.len());
        for (px, p) in self.pixels.iter_mut().zip(rgb.chunks_exact(3)) {
            *px = (p[0] as u32) << 16 | (p[1] as u32) << 8 | p[2] as u32;
        }
        self.window
            .update_with_buffer(&self.pixels, self.width, self.height)
            .map_err(|e| anyhow::anyhow!("cannot draw into the window: {e}"))
    }

    /// Handles the window's events without a new frame (while a frame is held).
    pub(crate) fn poll(&mut self) {
        self.window.update();
    }

    /// False once the window was closed or Escape pressed in it.
    pub(crate) fn is_open(&self) -> bool {
        self.window.is_open() && !self.window.is_key_down(minifb::Key::Escape)
    }

    pub(crate) fn set_title(&mut self, title: &str) {
        self.window.set_title(title);
    }
}

/// `$DISPLAY`, or the one-line error that there is none.
pub(crate) fn display() -> anyhow::Result<String> {
    match std::env::var("DISPLAY") {
        Ok(d) if !d.trim().is_empty() => Ok(d),
        _ => Err(no_window(None, "")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_no_window_error_is_one_line_with_the_way_on() {
        for (display, reason) in [
            (None, ""),
            (Some(":7"), "XOpenDisplay failed"),
            (
                Some(":7"),
                "failed to load Xlib: libX11.so.6: cannot open shared object",
            ),
            (Some(":7"), "something else"),
        ] {
            let e = no_window(display, reason).to_string();
            assert!(!e.contains('\n'), "{e}");
            assert!(e.contains("xvfb-run") && e.contains("walker render"), "{e}");
        }
        assert!(no_window(Some(":7"), "XOpenDisplay failed")
            .to_string()
            .contains("no X server answers on display :7"));
        assert!(no_window(Some(":7"), "failed to load Xlib")
            .to_string()
            .contains("apt-get install libx11-6 libxcursor1"));
    }
}
