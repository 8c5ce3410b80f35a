//! Where each checkpoint's picture goes in a frame: a grid of equal tiles.
//!
//! Up to three tiles sit side by side in one row (the usual comparisons: 100k / 300k / 1M of a
//! run, or PPO next to NAC); more fill a near-square grid, row by row from the top left.
//! A light line two pixels wide divides neighbouring tiles, so two floors never meet at a
//! seam that reads as one picture.

use crate::mujoco::Rect;

/// A grid of `cols` × `rows` tiles of `width` × `height` pixels each.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Layout {
    pub cols: usize,
    pub rows: usize,
    pub width: usize,
    pub height: usize,
}

impl Layout {
    /// The grid for `n` tiles of `width` × `height`.
    pub(crate) fn for_tiles(n: usize, width: usize, height: usize) -> Layout {
        let n = n.max(1);
        let cols = if n <= 3 {
            n
        } else {
            (n as f64).sqrt().ceil() as usize
        };
        Layout {
            cols,
            rows: n.div_ceil(cols),
            width,
            height,
        }
    }

    /// The whole frame's size, `(width, height)`.
    pub(crate) fn frame_size(&self) -> (usize, usize) {
        (self.cols * self.width, self.rows * self.height)
    }

    /// Tile `i`'s rectangle, in GL's bottom-left convention (tile 0 is at the top left).
    pub(crate) fn rect(&self, i: usize) -> Rect {
        let (col, row) = (i % self.cols, i / self.cols);
        Rect {
            left: col * self.width,
            bottom: (self.rows - 1 - row) * self.height,
            width: self.width,
            height: self.height,
        }
    }
}

/// The dividers' colour: light grey, apart from the floor's blue-greys and the sky.
pub(crate) const DIVIDER: [u8; 3] = [235, 235, 235];

impl Layout {
    /// Paints the lines between tiles into `rgb`, a whole frame (`[height, width, 3]`, rows
    /// from the top): the last column of a tile and the first of the next, and likewise rows.
    pub(crate) fn draw_dividers(&self, rgb: &mut [u8]) {
        let (fw, fh) = self.frame_size();
        debug_assert_eq!(rgb.len(), 3 * fw * fh);
        let mut paint = |x: usize, y: usize| {
            let i = 3 * (y * fw + x);
            rgb[i..i + 3].copy_from_slice(&DIVIDER);
        };
        for c in 1..self.cols {
            for x in [c * self.width - 1, c * self.width] {
                for y in 0..fh {
                    paint(x, y);
                }
            }
        }
        for r in 1..self.rows {
            for y in [r * self.height - 1, r * self.height] {
                for x in 0..fw {
                    paint(x, y);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn three_tiles_sit_in_a_row_and_five_in_a_three_by_two_grid() {
        let l = Layout::for_tiles(3, 480, 360);
        assert_eq!((l.cols, l.rows, l.frame_size()), (3, 1, (1440, 360)));
        assert_eq!(l.rect(2).left, 960);
        let l = Layout::for_tiles(5, 100, 50);
        assert_eq!((l.cols, l.rows), (3, 2));
        // Tile 0 is top left: in GL's coordinates its bottom edge is one tile up.
        assert_eq!(
            l.rect(0),
            Rect {
                left: 0,
                bottom: 50,
                width: 100,
                height: 50
            }
        );
        assert_eq!(
            l.rect(4),
            Rect {
                left: 100,
                bottom: 0,
                width: 100,
                height: 50
            }
        );
    }

    #[test]
    fn dividers_run_between_tiles_and_nowhere_else() {
        let l = Layout::for_tiles(5, 10, 8);
        let (fw, fh) = l.frame_size();
        let mut rgb = vec![0u8; 3 * fw * fh];
        l.draw_dividers(&mut rgb);
        let lit = |x: usize, y: usize| rgb[3 * (y * fw + x)] == DIVIDER[0];
        for y in 0..fh {
            for x in 0..fw {
                let on = [9, 10, 19, 20].contains(&x) || [7, 8].contains(&y);
                assert_eq!(lit(x, y), on, "({x}, {y})");
            }
        }
        // One tile: nothing to divide.
        let one = Layout::for_tiles(1, 10, 8);
        let mut rgb = vec![0u8; 3 * 80];
        one.draw_dividers(&mut rgb);
        assert!(rgb.iter().all(|&b| b == 0));
    }
}
