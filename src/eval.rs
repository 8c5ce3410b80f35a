//! Evaluation: run checkpoints' policies for whole episodes and compare them (`walker eval`).
//!
//! A checkpoint alone rebuilds everything: the config (and so the env and the networks), the
//! weights and the observation normaliser. Episodes run in parallel, one env each, with reset
//! noise from `(seed, Env, episode)`; by default the policy's mean action is taken.

use std::path::{Path, PathBuf};

use faer::MatRef;
use plotters::prelude::*;
use serde::Serialize;

use crate::algo::agent::{ActScratch, Agent};
use crate::checkpoint::TensorBag;
use crate::config::{Config, Overrides, RunHome};
use crate::env::normalize::ObsNormalizer;
use crate::env::{EnvPool, EnvSpec, ModelText};
use crate::mujoco::Model;
use crate::nn::gaussian;
use crate::rng::{Rng, Stream};
use crate::state::TrainState;
use crate::stats::quantile;

/// One checkpoint's results.
#[derive(Clone, Debug, Serialize)]
pub(crate) struct EvalResult {
    pub checkpoint: PathBuf,
    pub env_steps: u64,
    pub returns: Vec<f64>,
    pub lengths: Vec<usize>,
    pub mean: f64,
    pub std: f64,
    pub min: f64,
    pub max: f64,
    pub mean_length: f64,
}

/// A policy rebuilt from a checkpoint.
pub(crate) struct LoadedPolicy {
    pub config: Config,
    /// The task the policy was trained on.
    pub env: EnvSpec,
    /// The MJCF it was trained on (the checkpoint's copy when it has one) and its compiled form.
    pub model_text: ModelText,
    pub model: Model,
    pub agent: Agent,
    pub obs_norm: ObsNormalizer,
    pub env_steps: u64,
}

/// Rebuilds the policy a checkpoint holds, after checking the whole checkpoint against its
/// embedded config and model (see [`TrainState::load`]). Notes about the model (its file
/// changed since training) go to stderr.
pub(crate) fn load_policy(path: &Path) -> anyhow::Result<LoadedPolicy> {
    let bag = TensorBag::load(path)?;
    let home = RunHome::Existing(crate::run_dir::of_checkpoint(path));
    let (plan, model) = crate::config::from_checkpoint(&bag, &Overrides::default(), home)?;
    let (st, _) = TrainState::load(&bag, &plan, plan.obs_dim, plan.act_dim)?;
    for note in &plan.notes {
        eprintln!("{note}");
    }
    Ok(LoadedPolicy {
        config: plan.config,
        env: plan.env,
        model_text: plan.model,
        model,
        agent: st.agent,
        obs_norm: st.obs_norm,
        env_steps: st.counters.env_steps,
    })
}

/// Runs `episodes` episodes of a checkpoint's policy on `threads` threads.
pub(crate) fn evaluate(
    path: &Path,
    episodes: usize,
    stochastic: bool,
    seed: u64,
    threads: usize,
) -> anyhow::Result<EvalResult> {
    let p = load_policy(path)?;
    let model = &p.model;
    let (od, ad) = (p.agent.obs_dim(), p.agent.act_dim());
    let mut returns = vec![f64::NAN; episodes];
    let mut lengths = vec![0usize; episodes];
    std::thread::scope(|s| -> anyhow::Result<()> {
        let mut pool = EnvPool::new(s, model, &p.env, episodes, threads, seed)?;
        let mut rngs: Vec<Rng> = (0..episodes)
            .map(|i| Rng::new(seed, Stream::Eval, i as u64))
            .collect();
        let mut scratch = ActScratch::default();
        let (mut norm, mut mean, mut values) = (
            vec![0.0; episodes * od],
            vec![0.0; episodes * ad],
            vec![0.0; episodes],
        );
        let mut actions = vec![0.0; episodes * ad];
        let log_std = p.agent.log_std().to_vec();
        let mut left = episodes;
        while left > 0 {
            p.obs_norm.normalize(&pool.batch().obs, &mut norm);
            let m = MatRef::from_column_major_slice(&norm, od, episodes);
            let steps = &pool.batch().episode_steps;
            p.agent
                .act_batch(m, steps, &mut scratch, &mut mean, &mut values);
            for e in 0..episodes {
                let mu = &mean[e * ad..(e + 1) * ad];
                let a = &mut actions[e * ad..(e + 1) * ad];
                if stochastic {
                    gaussian::sample(mu, &log_std, &mut rngs[e], a);
                } else {
                    a.copy_from_slice(mu);
                }
            }
            let b = pool.step(&actions)?;
            for e in 0..episodes {
                if b.outcome[e].done() && returns[e].is_nan() {
                    returns[e] = b.episode_return[e];
                    lengths[e] = b.episode_length[e];
                    left -= 1;
                }
            }
        }
        Ok(())
    })?;
    let n = episodes as f64;
    let mean = returns.iter().sum::<f64>() / n;
    let var = returns.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / n;
    Ok(EvalResult {
        checkpoint: path.to_path_buf(),
        env_steps: p.env_steps,
        mean,
        std: var.sqrt(),
        min: returns.iter().copied().fold(f64::INFINITY, f64::min),
        max: returns.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        mean_length: lengths.iter().sum::<usize>() as f64 / n,
        returns,
        lengths,
    })
}

/// The colour of the box plot's boxes and whiskers.
const BOX: RGBColor = RGBColor(40, 90, 170);

/// The seed paper's Figure 4: per checkpoint, a box (quartiles, median) with whiskers to the
/// extremes and the mean marked.
pub(crate) fn box_plot_svg(results: &[EvalResult]) -> Result<String, String> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (900, 500)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let lo = results.iter().map(|r| r.min).fold(f64::INFINITY, f64::min);
        let hi = results
            .iter()
            .map(|r| r.max)
            .fold(f64::NEG_INFINITY, f64::max);
        let pad = ((hi - lo) * 0.08).max(1.0);
        let n = results.len();
        let labels: Vec<String> = results.iter().map(|r| format!("{}", r.env_steps)).collect();
        let mut chart = ChartBuilder::on(&root)
            .caption("evaluation return per checkpoint", ("sans-serif", 20))
            .margin(15)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(-0.5f64..(n as f64 - 0.5), (lo - pad)..(hi + pad))
            .map_err(|e| e.to_string())?;
        chart
            .configure_mesh()
            .x_labels(n)
            .x_label_formatter(&|x| {
                let i = x.round();
                if (x - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < labels.len() {
                    labels[i as usize].clone()
                } else {
                    String::new()
                }
            })
            .y_label_formatter(&|y| format!("{y:.0}"))
            .x_desc("checkpoint (env steps)")
            .y_desc("episode return")
            .draw()
            .map_err(|e| e.to_string())?;
        for (i, r) in results.iter().enumerate() {
            let mut s = r.returns.clone();
            s.sort_by(f64::total_cmp);
            let (q1, med, q3) = (quantile(&s, 0.25), quantile(&s, 0.5), quantile(&s, 0.75));
            let x = i as f64;
            let w = 0.3;
            let draw = |e: Result<(), String>| e;
            draw(
                chart
                    .draw_series(std::iter::once(Rectangle::new(
                        [(x - w, q1), (x + w, q3)],
                        BOX.mix(0.25).filled(),
                    )))
                    .map(|_| ())
                    .map_err(|e| e.to_string()),
            )?;
            let lines = [
                vec![
                    (x - w, q1),
                    (x + w, q1),
                    (x + w, q3),
                    (x - w, q3),
                    (x - w, q1),
                ],
                vec![(x - w, med), (x + w, med)],
                vec![(x, q3), (x, s[s.len() - 1])],
                vec![(x, q1), (x, s[0])],
                vec![(x - w / 2.0, s[0]), (x + w / 2.0, s[0])],
                vec![(x - w / 2.0, s[s.len() - 1]), (x + w / 2.0, s[s.len() - 1])],
            ];
            for l in lines {
                chart
                    .draw_series(std::iter::once(PathElement::new(l, BOX.stroke_width(2))))
                    .map_err(|e| e.to_string())?;
            }
            chart
                .draw_series(std::iter::once(TriangleMarker::new(
                    (x, r.mean),
                    6,
                    RED.filled(),
                )))
                .map_err(|e| e.to_string())?;
        }
        root.present().map_err(|e| e.to_string())?;
    }
    Ok(svg)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn result(env_steps: u64, returns: Vec<f64>) -> EvalResult {
        let n = returns.len() as f64;
        let mean = returns.iter().sum::<f64>() / n;
        EvalResult {
            checkpoint: PathBuf::from(format!("step-{env_steps}.safetensors")),
            env_steps,
            lengths: vec![100; returns.len()],
            std: 0.0,
            min: returns.iter().copied().fold(f64::INFINITY, f64::min),
            max: returns.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            mean,
            mean_length: 100.0,
            returns,
        }
    }

    /// The `<rect>`s of a colour in an SVG, as (x, y, width, height).
    fn rects(svg: &str, color: RGBColor) -> Vec<[f64; 4]> {
        let fill = format!("fill=\"#{:02X}{:02X}{:02X}\"", color.0, color.1, color.2);
        svg.lines()
            .filter(|l| l.starts_with("<rect") && l.contains(&fill))
            .map(|l| {
                let attr = |name: &str| -> f64 {
                    let start = l.find(&format!(" {name}=\"")).unwrap() + name.len() + 3;
                    let len = l[start..].find('"').unwrap();
                    l[start..start + len].parse().unwrap()
                };
                [attr("x"), attr("y"), attr("width"), attr("height")]
            })
            .collect()
    }

    /// One box per checkpoint, left to right in the order given, each with its mean marked and
    /// its env steps on the axis; the wider spread draws the taller box.
    #[test]
    fn box_plot_draws_one_box_per_checkpoint() {
        let results = [
            result(256, vec![1.0, 5.0, 3.0]),
            result(512, vec![10.0, 20.0, 12.0, 14.0]),
            result(1024, vec![-4.0, 30.0, 8.0, 2.0, 6.0]),
        ];
        for n in 1..=results.len() {
            let svg = box_plot_svg(&results[..n]).unwrap();
            let boxes = rects(&svg, BOX);
            assert_eq!(boxes.len(), n, "{svg}");
            assert!(boxes.windows(2).all(|w| w[0][0] < w[1][0]), "{boxes:?}");
            let means = svg
                .matches("<polygon opacity=\"1\" fill=\"#FF0000\"")
                .count();
            assert_eq!(means, n);
            for r in &results[..n] {
                assert!(svg.contains(&format!("\n{}\n", r.env_steps)), "{svg}");
            }
        }
        // Interquartile ranges 4 - 2 = 2 and 15.5 - 11.5 = 4 (the quartiles interpolate between
        // samples): the second box is twice as tall, up to a pixel.
        let svg = box_plot_svg(&results[..2]).unwrap();
        let b = rects(&svg, BOX);
        let ratio = b[1][3] / b[0][3];
        assert!((ratio - 2.0).abs() < 0.1, "{b:?}");
    }
}
