//! Where each checkpoint's picture goes in a frame: a grid of equal tiles.
//!
//! Up to three tiles sit side by side in one row (the usual comparisons: 100k / 300k / 1M of a
//! run, or PPO next to NAC); more fill a near-square grid, row by row from the top left.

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
}
