//! A directory of numbered PNGs: `frame-000000.png`, `frame-000001.png`, ...

use std::io::BufWriter;
use std::path::{Path, PathBuf};

use super::encoder::Encoder;

pub(super) struct PngDirEncoder {
    dir: PathBuf,
    width: u32,
    height: u32,
    next: usize,
    /// Whether this encoder made the directory (an abort then removes it too).
    created: bool,
}

impl PngDirEncoder {
    pub(super) fn create(dir: &Path, width: usize, height: usize) -> anyhow::Result<Self> {
        let created = !dir.exists();
        std::fs::create_dir_all(dir)
            .map_err(|e| anyhow::anyhow!("cannot create directory {}: {e}", dir.display()))?;
        Ok(PngDirEncoder {
            dir: dir.to_path_buf(),
            width: width as u32,
            height: height as u32,
            next: 0,
            created,
        })
    }
}

impl Encoder for PngDirEncoder {
    fn push(&mut self, rgb: &[u8]) -> anyhow::Result<()> {
        let path = self.dir.join(format!("frame-{:06}.png", self.next));
        let err =
            |e: &dyn std::fmt::Display| anyhow::anyhow!("cannot write {}: {e}", path.display());
        let file = std::fs::File::create(&path).map_err(|e| err(&e))?;
        let mut enc = ::png::Encoder::new(BufWriter::new(file), self.width, self.height);
        enc.set_color(::png::ColorType::Rgb);
        enc.set_depth(::png::BitDepth::Eight);
        enc.set_compression(::png::Compression::Fast);
        let mut w = enc.write_header().map_err(|e| err(&e))?;
        w.write_image_data(rgb).map_err(|e| err(&e))?;
        w.finish().map_err(|e| err(&e))?;
        self.next += 1;
        Ok(())
    }

    fn finish(self: Box<Self>) -> anyhow::Result<PathBuf> {
        Ok(self.dir)
    }

    /// Removes the frames written so far (a partial clip is no output), and the directory if
    /// this render made it.
    fn abort(self: Box<Self>) {
        for i in 0..=self.next {
            let _ = std::fs::remove_file(self.dir.join(format!("frame-{i:06}.png")));
        }
        if self.created {
            let _ = std::fs::remove_dir(&self.dir);
        }
    }
}
