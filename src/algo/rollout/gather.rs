//! Putting the ranks' shares of a rollout back together, exactly as one process would have
//! laid it out: every rank's rows interleaved as `k = t·N + env`.

use super::Rollout;
use crate::env::Share;
use crate::sum::Exchange;
use crate::wire::{Reader, Writer};

impl Rollout {
    /// Replaces this rollout, this rank's share (`share`), with the whole run's. Nothing to do
    /// for one process.
    pub(crate) fn gather(&mut self, share: Share, ranks: &dyn Exchange) {
        if ranks.size() == 1 {
            return;
        }
        let parts: Vec<(Share, Rollout)> = ranks
            .all_gather(&encode_rollout(self))
            .iter()
            .enumerate()
            .map(|(r, bytes)| {
                (
                    Share::of(r, ranks.size(), share.total),
                    decode_rollout(bytes),
                )
            })
            .collect();
        join_rollouts(&parts, self);
    }
}

fn encode_rollout(r: &Rollout) -> Vec<u8> {
    let mut w = Writer::default();
    w.u64(r.steps as u64).u64(r.envs as u64);
    for v in [
        &r.obs,
        &r.raw_obs,
        &r.next_obs,
        &r.actions,
        &r.logp,
        &r.values,
        &r.next_values,
        &r.rewards,
    ] {
        w.f64s(v);
    }
    w.u64s(r.time.iter().map(|&t| t as u64));
    w.bools(&r.terminated).bools(&r.truncated);
    w.f64s(&r.episodes.iter().map(|e| e.0).collect::<Vec<_>>());
    w.u64s(r.episodes.iter().map(|e| e.1 as u64));
    w.u64s(r.episode_ends.iter().map(|&k| k as u64));
    w.u64(r.diverged as u64);
    w.bytes
}

fn decode_rollout(bytes: &[u8]) -> Rollout {
    let mut rd = Reader::new(bytes);
    let (steps, envs) = (rd.usize(), rd.usize());
    let mut f = || rd.f64s();
    let (obs, raw_obs, next_obs, actions) = (f(), f(), f(), f());
    let (logp, values, next_values, rewards) = (f(), f(), f(), f());
    let time = rd.u64s().into_iter().map(|t| t as usize).collect();
    let (terminated, truncated) = (rd.bools(), rd.bools());
    let returns = rd.f64s();
    let lengths = rd.u64s();
    let episode_ends = rd.u64s().into_iter().map(|k| k as usize).collect();
    let diverged = rd.usize();
    assert!(rd.is_done(), "a rollout message has bytes left over");
    Rollout {
        steps,
        envs,
        obs,
        raw_obs,
        next_obs,
        time,
        actions,
        logp,
        values,
        next_values,
        rewards,
        terminated,
        truncated,
        episodes: returns
            .into_iter()
            .zip(lengths)
            .map(|(r, l)| (r, l as usize))
            .collect(),
        episode_ends,
        diverged,
    }
}

/// Lays the shares' rollouts out as one: sample `t·n + e` of a share starting at env `first`
/// becomes sample `t·N + first + e`; episodes are merged in the order of the samples where
/// they ended, as one process lists them.
fn join_rollouts(parts: &[(Share, Rollout)], out: &mut Rollout) {
    let total = parts[0].0.total;
    let steps = parts[0].1.steps;
    let len = steps * total;
    let width = |v: &Vec<f64>, r: &Rollout| v.len() / r.len().max(1);
    let (od, ad) = (
        width(&parts[0].1.obs, &parts[0].1),
        width(&parts[0].1.actions, &parts[0].1),
    );
    *out = Rollout {
        steps,
        envs: total,
        obs: vec![0.0; len * od],
        raw_obs: vec![0.0; len * od],
        next_obs: vec![0.0; len * od],
        time: vec![0; len],
        actions: vec![0.0; len * ad],
        logp: vec![0.0; len],
        values: vec![0.0; len],
        next_values: vec![0.0; len],
        rewards: vec![0.0; len],
        terminated: vec![false; len],
        truncated: vec![false; len],
        episodes: Vec::new(),
        episode_ends: Vec::new(),
        diverged: 0,
    };
    let mut ends = Vec::new();
    for (share, p) in parts {
        assert_eq!(
            (p.steps, p.envs),
            (steps, share.len),
            "a share's rollout has another size"
        );
        for t in 0..steps {
            let (from, to) = (t * share.len, t * total + share.first);
            let rows = |w: usize| (from * w..(from + share.len) * w, to * w);
            let copy = |src: &[f64], dst: &mut [f64], w: usize| {
                let (r, at) = rows(w);
                dst[at..at + r.len()].copy_from_slice(&src[r]);
            };
            copy(&p.obs, &mut out.obs, od);
            copy(&p.raw_obs, &mut out.raw_obs, od);
            copy(&p.next_obs, &mut out.next_obs, od);
            copy(&p.actions, &mut out.actions, ad);
            for (src, dst) in [
                (&p.logp, &mut out.logp),
                (&p.values, &mut out.values),
                (&p.next_values, &mut out.next_values),
                (&p.rewards, &mut out.rewards),
            ] {
                copy(src, dst, 1);
            }
            let n = share.len;
            out.time[to..to + n].copy_from_slice(&p.time[from..from + n]);
            out.terminated[to..to + n].copy_from_slice(&p.terminated[from..from + n]);
            out.truncated[to..to + n].copy_from_slice(&p.truncated[from..from + n]);
        }
        for (&k, &e) in p.episode_ends.iter().zip(&p.episodes) {
            let (t, env) = (k / share.len, k % share.len);
            ends.push((t * total + share.first + env, e));
        }
        out.diverged += p.diverged;
    }
    ends.sort_by_key(|&(k, _)| k);
    (out.episode_ends, out.episodes) = ends.into_iter().unzip();
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algo::agent::Agent;
    use crate::algo::rollout::Collector;
    use crate::config::{prepare, RunHome, Source};
    use crate::env::normalize::ObsNormalizer;
    use crate::env::EnvPool;

    /// Collecting the run's envs in K shares (each with its own pool and threads) and joining
    /// the shares' rollouts gives the rollout of one pool of all envs, bit for bit, for
    /// K = 1, 2, 3 and 5 of 5 envs — and the rollout survives its trip over the wire.
    #[test]
    fn shares_joined_are_the_whole_rollout() {
        let text = "[run]\nenvs = 5\n[policy]\nhidden = [8]\nvalue_hidden = [8]\n\
                    [env]\nmax_episode_steps = 30\n[ppo]\nsteps_per_env = 40\nminibatches = 5\n";
        let source = Source::text(text, "t.toml");
        let (plan, model) = prepare(source.parse().unwrap(), &source, RunHome::Fresh).unwrap();
        let agent = Agent::new(&plan.config.policy, plan.precision, 17, 6, 4);
        let norm = ObsNormalizer::new(17);
        let collect = |share: Share, threads: usize| {
            std::thread::scope(|s| {
                let mut pool = EnvPool::of_share(s, &model, &plan.env, share, threads, 4).unwrap();
                let mut c = Collector::new(4, share.total);
                let mut r = Rollout::default();
                // Two rollouts, so that the second starts mid-episode.
                for _ in 0..2 {
                    c.collect(&mut pool, &agent, &norm, 40, &mut r).unwrap();
                }
                (r, c.action_rngs)
            })
        };
        let (whole, whole_rngs) = collect(Share::all(5), 2);
        assert!(whole.episodes.len() >= 5, "episodes of 30 steps end in 80");
        for k in [1, 2, 3, 5] {
            let parts: Vec<(Share, Rollout)> = (0..k)
                .map(|r| {
                    let share = Share::of(r, k, 5);
                    let (roll, rngs) = collect(share, 1);
                    for i in share.range() {
                        assert_eq!(rngs[i].state(), whole_rngs[i].state());
                    }
                    (share, decode_rollout(&encode_rollout(&roll)))
                })
                .collect();
            let mut joined = Rollout::default();
            join_rollouts(&parts, &mut joined);
            assert!(encode_rollout(&joined) == encode_rollout(&whole), "K = {k}");
        }
    }
}
