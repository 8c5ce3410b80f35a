//! GIF with one global palette: NeuQuant picks 256 colours from the first frame, and a table of
//! all 2¹⁵ five-bit colours maps every later pixel, so encoding is a look-up plus LZW.

use std::io::BufWriter;
use std::path::{Path, PathBuf};

use color_quant::NeuQuant;

use super::encoder::{commit, create_part, tick, Encoder};

/// NeuQuant's sampling factor: 1 learns from every pixel. Its usual 10 lets small areas
/// lose their colour (the walker's left leg came out grey); every pixel of one frame costs
/// tens of milliseconds, once.
const NEUQUANT_SAMPLE: i32 = 1;

pub(super) struct GifEncoder {
    path: PathBuf,
    part: PathBuf,
    width: u16,
    height: u16,
    fps: f64,
    encoder: Option<::gif::Encoder<BufWriter<std::fs::File>>>,
    file: Option<std::fs::File>,
    /// Palette index of each 5-5-5 colour, built from the first frame.
    lut: Vec<u8>,
    indices: Vec<u8>,
    frames: u64,
}

impl GifEncoder {
    pub(super) fn create(
        path: &Path,
        width: usize,
        height: usize,
        fps: f64,
    ) -> anyhow::Result<Self> {
        let (file, part) = create_part(path)?;
        Ok(GifEncoder {
            path: path.to_path_buf(),
            part,
            width: width as u16,
            height: height as u16,
            fps,
            encoder: None,
            file: Some(file),
            lut: Vec::new(),
            indices: vec![0; width * height],
            frames: 0,
        })
    }

    fn start(&mut self, rgb: &[u8]) -> anyhow::Result<()> {
        let rgba: Vec<u8> = rgb
            .chunks_exact(3)
            .flat_map(|p| [p[0], p[1], p[2], 255])
            .collect();
        let nq = NeuQuant::new(NEUQUANT_SAMPLE, 256, &rgba);
        let palette = nq.color_map_rgb();
        self.lut = (0..1u32 << 15)
            .map(|c| {
                let ch = |s: u32| (((c >> s) & 31) << 3 | ((c >> s) & 31) >> 2) as u8;
                nq.index_of(&[ch(10), ch(5), ch(0), 255]) as u8
            })
            .collect();
        let file = self.file.take().expect("start runs once");
        let mut enc = ::gif::Encoder::new(BufWriter::new(file), self.width, self.height, &palette)
            .map_err(|e| self.error(&e))?;
        enc.set_repeat(::gif::Repeat::Infinite)
            .map_err(|e| self.error(&e))?;
        self.encoder = Some(enc);
        Ok(())
    }

    fn error(&self, e: &dyn std::fmt::Display) -> anyhow::Error {
        anyhow::anyhow!("cannot write {}: {e}", self.part.display())
    }
}

impl Encoder for GifEncoder {
    fn push(&mut self, rgb: &[u8]) -> anyhow::Result<()> {
        if self.encoder.is_none() {
            self.start(rgb)?;
        }
        for (i, p) in self.indices.iter_mut().zip(rgb.chunks_exact(3)) {
            let c = (p[0] as usize >> 3) << 10 | (p[1] as usize >> 3) << 5 | p[2] as usize >> 3;
            *i = self.lut[c];
        }
        let n = self.frames;
        let delay = tick(n + 1, self.fps, 100.0) - tick(n, self.fps, 100.0);
        let frame = ::gif::Frame {
            width: self.width,
            height: self.height,
            delay: delay as u16,
            buffer: std::borrow::Cow::Borrowed(&self.indices),
            ..::gif::Frame::default()
        };
        let enc = self.encoder.as_mut().expect("started above");
        enc.write_frame(&frame)
            .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", self.part.display()))?;
        self.frames += 1;
        Ok(())
    }

    fn abort(self: Box<Self>) {
        let part = self.part.clone();
        drop(self);
        let _ = std::fs::remove_file(part);
    }

    fn finish(self: Box<Self>) -> anyhow::Result<PathBuf> {
        let GifEncoder {
            path,
            part,
            encoder,
            ..
        } = *self;
        let enc = encoder
            .ok_or_else(|| anyhow::anyhow!("no frame was rendered for {}", path.display()))?;
        let w = enc
            .into_inner()
            .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", part.display()))?;
        let file = w
            .into_inner()
            .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", part.display()))?;
        file.sync_all()
            .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", part.display()))?;
        commit(&part, &path)
    }
}
