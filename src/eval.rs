//! `walker eval`: run checkpoints' policies for whole episodes and compare them.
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
use crate::cli::EvalArgs;
use crate::config::{Config, Overrides};
use crate::env::normalize::ObsNormalizer;
use crate::env::{load_model, EnvPool};
use crate::nn::gaussian;
use crate::rng::{Rng, Stream};
use crate::state::{get_obs_norm, get_params};

/// One checkpoint's results.
#[derive(Clone, Debug, Serialize)]
pub struct EvalResult {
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
pub struct LoadedPolicy {
    pub config: Config,
    pub agent: Agent,
    pub obs_norm: ObsNormalizer,
    pub env_steps: u64,
}

/// Rebuilds the policy a checkpoint holds.
pub fn load_policy(path: &Path) -> anyhow::Result<LoadedPolicy> {
    let bag = TensorBag::load(path)?;
    let text = bag.meta_str("config")?;
    let file = format!("{} (embedded config)", path.display());
    let config = Config::parse(text, &file)?;
    let od: usize = bag.meta_num("obs_dim")?;
    let ad: usize = bag.meta_num("act_dim")?;
    let mut agent = Agent::new(&config.policy, od, ad, 0);
    get_params(&bag, &mut agent)?;
    let obs_norm = get_obs_norm(&bag, od)?;
    Ok(LoadedPolicy {
        config,
        agent,
        obs_norm,
        env_steps: bag.meta_num("env_steps")?,
    })
}

/// Runs `episodes` episodes of a checkpoint's policy on `threads` threads.
pub fn evaluate(
    path: &Path,
    episodes: usize,
    stochastic: bool,
    seed: u64,
    threads: usize,
) -> anyhow::Result<EvalResult> {
    let p = load_policy(path)?;
    let text = p.config.to_toml();
    let plan = p
        .config
        .clone()
        .plan(&Overrides::default(), &text, "checkpoint config")?;
    let model = load_model(&plan.env)?;
    let (od, ad) = (p.agent.obs_dim(), p.agent.act_dim());
    let mut returns = vec![f64::NAN; episodes];
    let mut lengths = vec![0usize; episodes];
    std::thread::scope(|s| -> anyhow::Result<()> {
        let mut pool = EnvPool::new(s, &model, &plan.env, episodes, threads, seed)?;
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
            p.agent.act_batch(m, &mut scratch, &mut mean, &mut values);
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

/// The `walker eval` command.
pub fn command(a: EvalArgs) -> anyhow::Result<()> {
    if a.episodes == 0 {
        return Err(crate::error::UsageError("--episodes must be at least 1".into()).into());
    }
    let threads = a
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let mut results = Vec::new();
    for c in &a.checkpoints {
        results.push(evaluate(c, a.episodes, a.stochastic, a.seed, threads)?);
    }
    let plot = if results.len() > 1 {
        let path = a
            .plot
            .clone()
            .unwrap_or_else(|| PathBuf::from("eval-boxplot.svg"));
        let svg = box_plot_svg(&results).map_err(anyhow::Error::msg)?;
        crate::checkpoint::write_atomic(&path, svg.as_bytes())?;
        Some(path)
    } else {
        None
    };
    if let Some(dir) = &a.video {
        for c in &a.checkpoints {
            let out = crate::render::command::eval_video(c, dir, a.seed, a.stochastic)?;
            eprintln!("video: {}", out.display());
        }
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&results)?);
        return Ok(());
    }
    let mode = if a.stochastic {
        "stochastic"
    } else {
        "deterministic"
    };
    println!(
        "{} episodes per checkpoint, {mode} actions, seed {}",
        a.episodes, a.seed
    );
    println!(
        "{:<50} {:>10} {:>9} {:>8} {:>9} {:>9} {:>7}",
        "checkpoint", "env steps", "mean", "std", "min", "max", "length"
    );
    for r in &results {
        println!(
            "{:<50} {:>10} {:>9.1} {:>8.1} {:>9.1} {:>9.1} {:>7.0}",
            r.checkpoint.display(),
            r.env_steps,
            r.mean,
            r.std,
            r.min,
            r.max,
            r.mean_length
        );
    }
    if let Some(p) = plot {
        println!("box plot: {}", p.display());
    }
    Ok(())
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    let pos = q * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

/// The seed paper's Figure 4: per checkpoint, a box (quartiles, median) with whiskers to the
/// extremes and the mean marked.
pub fn box_plot_svg(results: &[EvalResult]) -> Result<String, String> {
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
        let blue = RGBColor(40, 90, 170);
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
                        blue.mix(0.25).filled(),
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
                    .draw_series(std::iter::once(PathElement::new(l, blue.stroke_width(2))))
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
