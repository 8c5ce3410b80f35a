//! H.264 in MP4: OpenH264 encodes each frame to NAL units, which go into the file's `mdat` as
//! they come (length-prefixed, as MP4 wants them); the `moov` index is written at the end.
//!
//! The stream is Constrained Baseline, which every browser decodes. A key frame every two
//! seconds keeps seeking quick. Frame skipping is off, so the file has exactly one sample per
//! frame pushed.

use std::io::BufWriter;
use std::path::{Path, PathBuf};

use openh264::encoder::{
    Complexity, Encoder as H264, EncoderConfig, FrameRate, FrameType, IntraFramePeriod, QpRange,
    RateControlMode, UsageType,
};
use openh264::formats::{RgbSliceU8, YUVBuffer};
use openh264::OpenH264API;

use super::encoder::{commit, create_part, tick, Encoder};

/// MP4 track ticks per second: 90 kHz, the video convention, divides common frame rates.
const TIMESCALE: u32 = 90_000;
/// Constant quality rather than a bit rate: OpenH264 can hold a bit rate only by dropping
/// frames, and a video must keep every one. 26 is OpenH264's default quantiser; lower is
/// sharper and larger.
const QP: u8 = 26;

type Writer = ::mp4::Mp4Writer<BufWriter<std::fs::File>>;

pub(super) struct Mp4Encoder {
    path: PathBuf,
    part: PathBuf,
    width: usize,
    height: usize,
    fps: f64,
    h264: H264,
    yuv: YUVBuffer,
    writer: Writer,
    track_added: bool,
    sps: Option<Vec<u8>>,
    pps: Option<Vec<u8>>,
    sample: Vec<u8>,
    frames: u64,
}

fn h264_error(e: impl std::fmt::Display) -> anyhow::Error {
    anyhow::anyhow!("H.264 encoder (OpenH264): {e}")
}

impl Mp4Encoder {
    pub(super) fn create(
        path: &Path,
        width: usize,
        height: usize,
        fps: f64,
    ) -> anyhow::Result<Self> {
        let (file, part) = create_part(path)?;
        let config = EncoderConfig::new()
            .rate_control_mode(RateControlMode::Off)
            .qp(QpRange::new(QP, QP))
            .max_frame_rate(FrameRate::from_hz(fps as f32))
            // Screen-content mode, low complexity, no background detection and no adaptive
            // quantisation halve OpenH264's time on these frames (10.4 to 5.1 ms at 480×480)
            // for a slightly smaller file: rendered frames are flat-shaded, not camera noise.
            .usage_type(UsageType::ScreenContentRealTime)
            .background_detection(false)
            .adaptive_quantization(false)
            .skip_frames(false)
            .intra_frame_period(IntraFramePeriod::from_num_frames((2.0 * fps).ceil() as u32))
            .complexity(Complexity::Low)
            .num_threads(1);
        let h264 = H264::with_api_config(OpenH264API::from_source(), config).map_err(h264_error)?;
        let brand = |s: &str| s.parse::<::mp4::FourCC>().expect("four ASCII letters");
        let mp4_config = ::mp4::Mp4Config {
            major_brand: brand("isom"),
            minor_version: 512,
            compatible_brands: vec![brand("isom"), brand("iso2"), brand("avc1"), brand("mp41")],
            timescale: TIMESCALE,
        };
        let writer = ::mp4::Mp4Writer::write_start(BufWriter::new(file), &mp4_config)
            .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", part.display()))?;
        Ok(Mp4Encoder {
            path: path.to_path_buf(),
            part,
            width,
            height,
            fps,
            h264,
            yuv: YUVBuffer::new(width, height),
            writer,
            track_added: false,
            sps: None,
            pps: None,
            sample: Vec::new(),
            frames: 0,
        })
    }

    fn io_error(&self, e: impl std::fmt::Display) -> anyhow::Error {
        anyhow::anyhow!("cannot write {}: {e}", self.part.display())
    }
}

/// A NAL unit without its Annex-B start code.
fn strip_start_code(nal: &[u8]) -> &[u8] {
    if nal.starts_with(&[0, 0, 0, 1]) {
        &nal[4..]
    } else if nal.starts_with(&[0, 0, 1]) {
        &nal[3..]
    } else {
        nal
    }
}

impl Encoder for Mp4Encoder {
    fn push(&mut self, rgb: &[u8]) -> anyhow::Result<()> {
        self.yuv
            .read_rgb8(RgbSliceU8::new(rgb, (self.width, self.height)));
        let bits = self.h264.encode(&self.yuv).map_err(h264_error)?;
        let key = matches!(bits.frame_type(), FrameType::IDR | FrameType::I);
        self.sample.clear();
        for l in 0..bits.num_layers() {
            let layer = bits.layer(l).expect("layer index in range");
            for n in 0..layer.nal_count() {
                let nal = strip_start_code(layer.nal_unit(n).expect("NAL index in range"));
                match nal.first().map(|b| b & 0x1f) {
                    Some(7) => self.sps = Some(nal.to_vec()),
                    Some(8) => self.pps = Some(nal.to_vec()),
                    Some(_) => {
                        self.sample
                            .extend_from_slice(&(nal.len() as u32).to_be_bytes());
                        self.sample.extend_from_slice(nal);
                    }
                    None => {}
                }
            }
        }
        if !self.track_added {
            let (Some(sps), Some(pps)) = (self.sps.clone(), self.pps.clone()) else {
                return Err(h264_error(
                    "the first frame came without SPS/PPS parameter sets",
                ));
            };
            let track = ::mp4::TrackConfig {
                track_type: ::mp4::TrackType::Video,
                timescale: TIMESCALE,
                language: "und".to_string(),
                media_conf: ::mp4::MediaConfig::AvcConfig(::mp4::AvcConfig {
                    width: self.width as u16,
                    height: self.height as u16,
                    seq_param_set: sps,
                    pic_param_set: pps,
                }),
            };
            self.writer
                .add_track(&track)
                .map_err(|e| self.io_error(e))?;
            self.track_added = true;
        }
        let n = self.frames;
        let start = tick(n, self.fps, TIMESCALE as f64);
        let sample = ::mp4::Mp4Sample {
            start_time: start,
            duration: (tick(n + 1, self.fps, TIMESCALE as f64) - start) as u32,
            rendering_offset: 0,
            is_sync: key,
            bytes: bytes::Bytes::copy_from_slice(&self.sample),
        };
        self.writer
            .write_sample(1, &sample)
            .map_err(|e| self.io_error(e))?;
        self.frames += 1;
        Ok(())
    }

    fn abort(self: Box<Self>) {
        let part = self.part.clone();
        drop(self);
        let _ = std::fs::remove_file(part);
    }

    fn finish(mut self: Box<Self>) -> anyhow::Result<PathBuf> {
        if self.frames == 0 {
            anyhow::bail!("no frame was rendered for {}", self.path.display());
        }
        self.writer.write_end().map_err(|e| self.io_error(e))?;
        let Mp4Encoder {
            writer, part, path, ..
        } = *self;
        let file = writer
            .into_writer()
            .into_inner()
            .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", part.display()))?;
        file.sync_all()
            .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", part.display()))?;
        commit(&part, &path)
    }
}
