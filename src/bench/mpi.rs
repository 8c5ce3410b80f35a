//! `walker bench --mpi`, started by `mpirun -np K`: where a multi-rank update's time goes.
//!
//! Two measurements, in one sitting:
//! - the exchanges themselves: all-gathers of the sizes walker sends (the per-update check,
//!   one PPO update's rollout, one parameter vector), each timed over many repetitions;
//! - short PPO training runs (the built-in config) over the K ranks, whose metrics split each
//!   update into simulation, communication and learning: one with `[run] shards = 1` (every
//!   rank runs the whole update on the gathered rollout) and, with several ranks, one with
//!   `shards = K` (the ranks share each minibatch's gradient, one exchange per minibatch step).
//!
//! It also times MPI's own all-reduce of the parameter vector, the textbook way to reduce a
//! gradient, beside walker's tree exchange (an all-gather of each rank's part sums).

use std::sync::atomic::AtomicBool;
use std::time::Instant;

use serde::Serialize;

use crate::algo::agent::Agent;
use crate::config::{prepare, AlgoConfig, Overrides, RunHome, Source};
use crate::team::Team;

/// One exchange size, timed.
#[derive(Clone, Debug, Serialize)]
pub(crate) struct Exchange {
    pub(crate) what: &'static str,
    /// Bytes each rank sends.
    pub(crate) bytes: usize,
    /// Median seconds of one all-gather.
    pub(crate) seconds: f64,
}

/// A short training run over the ranks, with one value of `[run] shards`.
#[derive(Clone, Debug, Serialize)]
pub(crate) struct Training {
    pub(crate) shards: usize,
    pub(crate) updates: usize,
    /// Median seconds per update of each part, over the run's updates but the first.
    pub(crate) sim_seconds: f64,
    pub(crate) comm_seconds: f64,
    pub(crate) learn_seconds: f64,
    /// Env steps per second of the whole run (wall clock).
    pub(crate) steps_per_s: f64,
}

#[derive(Clone, Debug, Serialize)]
pub(crate) struct MpiReport {
    pub(crate) ranks: usize,
    pub(crate) hosts: Vec<String>,
    pub(crate) threads_per_rank: usize,
    pub(crate) exchanges: Vec<Exchange>,
    pub(crate) training: Vec<Training>,
    /// What an MPI all-reduce of the gradient at each of PPO's minibatch steps costs per
    /// update, priced from the measured all-reduce.
    pub(crate) gradient_reduce_seconds: f64,
    pub(crate) minibatch_steps: usize,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

/// Median seconds of an all-gather of `bytes` per rank, over about `budget` seconds (at least
/// 20 repetitions). Every rank runs the same number of repetitions: rank 0's count is agreed
/// on after a first timed round.
fn time_exchange(team: &Team, bytes: usize, budget: f64) -> f64 {
    let msg = vec![0x5au8; bytes];
    time_reps(team, budget, || {
        team.all_gather(&msg);
    })
}

/// Median seconds of an MPI all-reduce (sum) of `n` f64s.
fn time_all_reduce(team: &Team, n: usize, budget: f64) -> f64 {
    let v = vec![1.0; n];
    time_reps(team, budget, || {
        team.all_reduce_sum(&v);
    })
}

/// Median seconds of `exchange` over about `budget` seconds, every rank repeating it as often
/// as rank 0 decides after a first timed round.
fn time_reps(team: &Team, budget: f64, mut exchange: impl FnMut()) -> f64 {
    let t = Instant::now();
    for _ in 0..3 {
        exchange();
    }
    let per = t.elapsed().as_secs_f64() / 3.0;
    let mine = ((budget / per.max(1e-7)) as u64).clamp(20, 20_000);
    let reps = crate::wire::Reader::new(&team.all_gather(&mine.to_le_bytes())[0]).u64();
    let times: Vec<f64> = (0..reps)
        .map(|_| {
            let t = Instant::now();
            exchange();
            t.elapsed().as_secs_f64()
        })
        .collect();
    median(times)
}

pub(crate) fn run(team: &Team, seconds: f64, threads: Option<usize>) -> anyhow::Result<MpiReport> {
    let source = Source::default_config();
    let cfg = source.parse()?;
    let AlgoConfig::Ppo(ppo) = &cfg.algo else {
        anyhow::bail!("the built-in config is PPO's");
    };
    let minibatch_steps = ppo.epochs * ppo.minibatches;
    let (envs, steps) = (cfg.run.envs, ppo.steps_per_env);
    if team.size() > envs {
        return Err(crate::error::UsageError(format!(
            "the benchmark's run has {envs} envs: start at most {envs} ranks"
        ))
        .into());
    }
    let obs_dim = 17;
    // A PPO rollout row: obs, raw and next obs, action, five scalars, time and two flags.
    let row_bytes = 8 * (3 * obs_dim + 6 + 5 + 1) + 2;
    let share_rows = crate::env::Share::of(team.rank(), team.size(), envs).len * steps;
    let hosts: Vec<String> = team
        .all_gather(team.host().as_bytes())
        .into_iter()
        .map(|h| String::from_utf8_lossy(&h).into_owned())
        .collect();
    // The run directory is rank 0's: named by its pid, the same on every rank.
    let id =
        crate::wire::Reader::new(&team.all_gather(&u64::from(std::process::id()).to_le_bytes())[0])
            .u64();
    let out = std::env::temp_dir().join(format!("walker-bench-mpi-{id}"));
    let probe = Overrides {
        threads,
        out: Some(out.clone()),
        name: Some("bench".into()),
        ..Overrides::default()
    };
    let (plan, _) = prepare(cfg.clone().with(&probe), &source, RunHome::Fresh)?;
    let n_params = Agent::new(&plan.config.policy, plan.precision, obs_dim, 6, 0)
        .params
        .len();

    let slice = seconds * 0.1;
    let exchanges = vec![
        Exchange {
            what: "per-update check (stop flag, checksum)",
            bytes: 16,
            seconds: time_exchange(team, 16, slice),
        },
        Exchange {
            what: "one update's rollout share",
            bytes: share_rows * row_bytes,
            seconds: time_exchange(team, share_rows * row_bytes, slice),
        },
        Exchange {
            what: "one parameter vector",
            bytes: n_params * 8,
            seconds: time_exchange(team, n_params * 8, slice),
        },
        Exchange {
            what: "all-reduce (sum) of a gradient",
            bytes: n_params * 8,
            seconds: time_all_reduce(team, n_params, slice),
        },
        Exchange {
            what: "tree sum of a gradient, one part per rank",
            bytes: n_params * 8,
            seconds: time_tree_sum(team, n_params, slice),
        },
    ];
    let gradient_reduce_seconds = exchanges[3].seconds * minibatch_steps as f64;

    // Short training runs over the ranks, in the half of the budget the exchanges leave
    // (issue 28: a fixed guess of the speed let `--seconds 5` take 17 s). Each shards setting
    // first trains 2 updates, the fewest that give a steady one; what they took, on rank 0,
    // says how many more fit.
    let batch = envs * steps;
    let shards: Vec<usize> = if team.size() > 1 {
        vec![1, team.size()]
    } else {
        vec![1]
    };
    let budget = seconds * 0.5 / shards.len() as f64;
    let mut training = Vec::new();
    let mut threads_per_rank = 1;
    for &s in &shards {
        let train = |updates: usize| -> anyhow::Result<(Vec<crate::metrics::MetricsRow>, usize)> {
            let o = Overrides {
                total_steps: Some((updates * batch) as u64),
                ..probe.clone()
            };
            let mut cfg = cfg.clone().with(&o);
            cfg.run.checkpoint_every = 0;
            cfg.run.shards = s;
            let (mut plan, model) = prepare(cfg, &source, RunHome::Fresh)?;
            plan.threads = plan
                .threads
                .min(crate::env::Share::of(team.rank(), team.size(), envs).len)
                .max(1);
            let summary = crate::train::run(
                &plan,
                &model,
                None,
                &mut crate::train::Silent,
                &AtomicBool::new(false),
                team,
                None,
            );
            if team.is_root() {
                let _ = std::fs::remove_dir_all(&out);
            }
            team.wait_for_all();
            Ok((summary?.rows, plan.threads))
        };
        let started = std::time::Instant::now();
        let (mut rows, threads) = train(2)?;
        threads_per_rank = threads;
        // Every rank must train the same number of updates: rank 0's clock decides.
        let took = started.elapsed().as_secs_f64();
        let took = f64::from_bits(
            crate::wire::Reader::new(&team.all_gather(&took.to_bits().to_le_bytes())[0]).u64(),
        );
        let more = ((budget - took) / (took / 2.0)).floor();
        if more >= 2.0 {
            rows = train((more as usize).min(500))?.0;
        }
        let last = rows.last().expect("at least one update");
        // The first update warms caches and connections; leave it out.
        let steady = &rows[1.min(rows.len() - 1)..];
        let part =
            |f: fn(&crate::metrics::MetricsRow) -> f64| median(steady.iter().map(f).collect());
        training.push(Training {
            shards: s,
            updates: rows.len(),
            sim_seconds: part(|r| r.sim_seconds),
            comm_seconds: part(|r| r.comm_seconds),
            learn_seconds: part(|r| r.learn_seconds),
            steps_per_s: last.env_steps as f64 / last.wall_seconds,
        });
    }
    Ok(MpiReport {
        ranks: team.size(),
        hosts,
        threads_per_rank,
        exchanges,
        training,
        gradient_reduce_seconds,
        minibatch_steps,
    })
}

/// Median seconds of a shared [`crate::sum::Split::sum`] of `n` f64s over as many parts as ranks.
fn time_tree_sum(team: &Team, n: usize, budget: f64) -> f64 {
    let v = vec![1.0; n];
    time_reps(team, budget, || {
        crate::sum::Split::over(team, team.size()).sum(n, |_| v.clone());
    })
}

impl std::fmt::Display for MpiReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let mut hosts = self.hosts.clone();
        hosts.dedup();
        writeln!(
            f,
            "MPI: {} rank{} on {} ({} threads each)",
            self.ranks,
            if self.ranks == 1 { "" } else { "s" },
            hosts.join(", "),
            self.threads_per_rank
        )?;
        if self.ranks == 1 {
            writeln!(
                f,
                "note: one process (start it with `mpirun -np K`): its exchanges are copies in memory"
            )?;
        }
        writeln!(f, "exchanges (all-gathers unless named), median of many:")?;
        for e in &self.exchanges {
            writeln!(
                f,
                "  {:<40} {:>10} B/rank  {:>9.1} µs",
                e.what,
                e.bytes,
                e.seconds * 1e6
            )?;
        }
        for t in &self.training {
            writeln!(
                f,
                "PPO training, {} updates of the built-in config with shards = {}{}, median per update:",
                t.updates,
                t.shards,
                if t.shards == 1 {
                    " (every rank runs the whole update)"
                } else {
                    " (the ranks share each minibatch's gradient)"
                }
            )?;
            let total = t.sim_seconds + t.comm_seconds + t.learn_seconds;
            for (what, s) in [
                ("simulation (and acting)", t.sim_seconds),
                ("communication", t.comm_seconds),
                ("learning", t.learn_seconds),
            ] {
                writeln!(
                    f,
                    "  {what:<24} {:>8.2} ms  {:>5.1}%",
                    s * 1e3,
                    100.0 * s / total
                )?;
            }
            writeln!(
                f,
                "  training rate            {:>8.0} env steps/s",
                t.steps_per_s
            )?;
        }
        write!(
            f,
            "an MPI all-reduce of the gradient at each of PPO's {} minibatch steps would cost \
             about {:.2} ms per update",
            self.minibatch_steps,
            self.gradient_reduce_seconds * 1e3
        )
    }
}
