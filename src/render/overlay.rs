//! The text in a tile's top-left corner, sized to the tile.
//!
//! MuJoCo's overlay font comes in fixed scales chosen when the render context is made
//! ([`font_scale`]: normal, and 150% from 800 px; MuJoCo 2.2 draws its 50% scale at the
//! normal size, so there is nothing smaller). A tile narrower than [`COMPACT_BELOW`] gets
//! the label and one short line instead of the two columns of names and values, so the text
//! covers a corner of the tile and not most of it. The
//! checkpoint's label is wrapped at spaces (and, for a word longer than a line, between
//! characters) to the width the tile leaves it, so no label is cut at the tile's edge
//! (issue 27 #20: "charaja 1 / 3 / 5 / fi").

/// Tiles narrower than this get the one-column overlay.
pub(crate) const COMPACT_BELOW: usize = 320;

/// MuJoCo's font scale (a percentage, `mjtFontScale`) for tiles of `width` × `height`.
pub(crate) fn font_scale(width: usize, height: usize) -> i32 {
    match width.min(height) {
        0..800 => 100,
        _ => 150,
    }
}

/// What the overlay reports about one episode in progress.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Status<'a> {
    pub label: &'a str,
    pub steps: usize,
    /// `" (fell)"`, `" (end)"`, ... or empty while the episode runs.
    pub end: &'a str,
    pub time: f64,
    pub speed: f64,
    pub ret: f64,
    /// Episode `e` (from 0) of `n`, when there are several.
    pub episode: Option<(usize, usize)>,
}

/// The overlay's two columns (lines joined by `\n`; the right one may be empty) for a tile of
/// `width` pixels, measuring text with `measure` (pixels of one line in the overlay's font).
pub(crate) fn lay_out(
    s: &Status<'_>,
    width: usize,
    measure: &dyn Fn(&str) -> usize,
) -> (String, String) {
    // MuJoCo's overlay leaves a margin of about one character around the text and a gap
    // between the columns; `room` is what the text itself may take.
    let margin = 2 * measure("M");
    if width < COMPACT_BELOW {
        let room = width.saturating_sub(margin);
        let mut lines = wrap(s.label, room, measure);
        // One short line at 160 px: the unit joined to its number, and the episode's end
        // (fell, end) only where it fits on that line.
        let bare = format!("R {:.0} {:+.1}m/s", s.ret, s.speed);
        let stats = format!("{bare}{}", s.end);
        let stats = if measure(&stats) <= room { stats } else { bare };
        lines.extend(wrap(&stats, room, measure));
        return (lines.join("\n"), String::new());
    }
    let mut left = String::from("checkpoint\nstep\ntime\nspeed\nreturn");
    let room = width.saturating_sub(margin + measure(&left) + measure("MM"));
    let label = wrap(s.label, room, measure);
    for _ in 1..label.len() {
        left.insert(left.find('\n').unwrap_or(left.len()), '\n');
    }
    let mut right = format!(
        "{}\n{}{}\n{:.2} s\n{:+.2} m/s\n{:.1}",
        label.join("\n"),
        s.steps,
        s.end,
        s.time,
        s.speed,
        s.ret
    );
    if let Some((e, n)) = s.episode {
        left.push_str("\nepisode");
        right.push_str(&format!("\n{} of {n}", e + 1));
    }
    (left, right)
}

/// `text` in lines of at most `room` pixels: broken at spaces, and a word longer than a line
/// broken between characters. Nothing is dropped; a line holds at least one character.
pub(crate) fn wrap(text: &str, room: usize, measure: &dyn Fn(&str) -> usize) -> Vec<String> {
    let mut lines: Vec<String> = Vec::new();
    let mut line = String::new();
    for word in text.split(' ').filter(|w| !w.is_empty()) {
        let joined = if line.is_empty() {
            word.to_string()
        } else {
            format!("{line} {word}")
        };
        if measure(&joined) <= room {
            line = joined;
            continue;
        }
        if !line.is_empty() {
            lines.push(std::mem::take(&mut line));
        }
        for c in word.chars() {
            line.push(c);
            if measure(&line) > room && line.chars().count() > 1 {
                line.pop();
                lines.push(std::mem::replace(&mut line, c.to_string()));
            }
        }
    }
    if !line.is_empty() || lines.is_empty() {
        lines.push(line);
    }
    lines
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A font of 7 pixels a character, as MuJoCo's normal font is on average.
    fn seven(s: &str) -> usize {
        s.chars().count() * 7
    }

    fn status(label: &str) -> Status<'_> {
        Status {
            label,
            steps: 250,
            end: " (fell)",
            time: 2.0,
            speed: -1.31,
            ret: 385.14,
            episode: Some((0, 3)),
        }
    }

    #[test]
    fn labels_wrap_at_spaces_and_long_words_between_characters() {
        assert_eq!(
            wrap("charaja 1 final (1M)", 70, &seven),
            ["charaja 1", "final (1M)"]
        );
        assert_eq!(wrap("short", 70, &seven), ["short"]);
        assert_eq!(wrap("abcdefghijkl", 35, &seven), ["abcde", "fghij", "kl"]);
        // A room smaller than one character still keeps every character.
        assert_eq!(wrap("ab", 3, &seven), ["a", "b"]);
        assert_eq!(wrap("", 70, &seven), [""]);
    }

    /// Every line of either layout fits the tile, with the whole label in it.
    #[test]
    fn every_line_fits_its_tile_and_the_label_is_whole() {
        let label = "charaja-forward-speed-seed1 final (1M)";
        for width in [160, 200, 319, 320, 480, 800] {
            let (left, right) = lay_out(&status(label), width, &seven);
            let left_w = left.lines().map(seven).max().unwrap_or(0);
            let right_w = right.lines().map(seven).max().unwrap_or(0);
            let gap = if right.is_empty() { 0 } else { seven("MM") };
            assert!(
                left_w + gap + right_w + seven("MM") <= width,
                "{width} px: {left:?} / {right:?}"
            );
            let text = if right.is_empty() { &left } else { &right };
            let joined: String = text.lines().collect::<Vec<_>>().join(" ");
            let no_spaces = |s: &str| s.replace([' ', '\n'], "");
            assert!(
                no_spaces(&joined).contains(&no_spaces(label)),
                "{width} px: the label is cut in {text:?}"
            );
            // The two columns stay aligned: as many names as values.
            if !right.is_empty() {
                assert_eq!(left.lines().count(), right.lines().count(), "{width} px");
            }
        }
    }

    #[test]
    fn narrow_tiles_get_the_label_and_one_short_line() {
        let (left, right) = lay_out(&status("ppo 100k"), 160, &seven);
        assert_eq!(left, "ppo 100k\nR 385 -1.3m/s (fell)");
        assert!(right.is_empty());
        assert_eq!(font_scale(160, 160), 100);
        assert_eq!(font_scale(480, 480), 100);
        assert_eq!(font_scale(1024, 900), 150);
    }
}
