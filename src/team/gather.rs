//! Putting the ranks' shares back together, exactly as one process would have laid them out:
//! a rollout's rows, a policy search's episode scores, and (for a checkpoint) every env's
//! state and action stream.

use super::wire::{Reader, Writer};
use super::Team;
use crate::algo::rollout::Rollout;
use crate::env::{EnvState, EpisodeScore, Share};
use crate::mujoco::SimState;
use crate::rng::Rng;

impl Team {
    /// Replaces `rollout`, this rank's share (`share`), with the whole run's: every rank's
    /// rows interleaved as `k = t·N + env`. Nothing to do for one process.
    pub(crate) fn gather_rollout(&self, share: Share, rollout: &mut Rollout) {
        if self.size == 1 {
            return;
        }
        let parts: Vec<(Share, Rollout)> = self
            .all_gather(&encode_rollout(rollout))
            .iter()
            .enumerate()
            .map(|(r, bytes)| (Share::of(r, self.size, share.total), decode_rollout(bytes)))
            .collect();
        join_rollouts(&parts, rollout);
    }

    /// Every episode's score, in episode order, from each rank's `(episode, score)` list.
    pub(crate) fn gather_scores(
        &self,
        mine: Vec<(usize, EpisodeScore)>,
        episodes: usize,
    ) -> Vec<EpisodeScore> {
        let mut slots: Vec<Option<EpisodeScore>> = vec![None; episodes];
        let parts = if self.size == 1 {
            vec![mine]
        } else {
            let mut w = Writer::default();
            w.u64(mine.len() as u64);
            for (e, s) in &mine {
                encode_score(&mut w, *e, s);
            }
            self.all_gather(&w.bytes)
                .iter()
                .map(|b| {
                    let mut r = Reader::new(b);
                    (0..r.usize()).map(|_| decode_score(&mut r)).collect()
                })
                .collect()
        };
        for (e, s) in parts.into_iter().flatten() {
            slots[e] = Some(s);
        }
        slots
            .into_iter()
            .map(|s| s.expect("every episode ran on some rank"))
            .collect()
    }

    /// Every env's state and action stream, in env order, from each rank's share of them
    /// (`states` are its envs'; `rngs` all the run's streams, of which its share is current).
    /// Every rank gets the whole; rank 0 writes it into the checkpoint.
    pub(crate) fn gather_envs(
        &self,
        share: Share,
        states: Vec<EnvState>,
        rngs: &mut [Rng],
    ) -> Vec<EnvState> {
        if self.size == 1 {
            return states;
        }
        let mut w = Writer::default();
        w.u64(states.len() as u64);
        for (s, rng) in states.iter().zip(&rngs[share.range()]) {
            encode_env(&mut w, s);
            w.u64s(rng.state().into_iter());
        }
        let mut all = Vec::with_capacity(share.total);
        for (r, bytes) in self.all_gather(&w.bytes).iter().enumerate() {
            let theirs = Share::of(r, self.size, share.total);
            let mut rd = Reader::new(bytes);
            assert_eq!(
                rd.usize(),
                theirs.len,
                "rank {r} sent another share of envs"
            );
            for i in theirs.range() {
                all.push(decode_env(&mut rd));
                let s = rd.u64s();
                rngs[i] = Rng::from_state([s[0], s[1], s[2], s[3]]);
            }
        }
        all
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
pub(super) fn join_rollouts(parts: &[(Share, Rollout)], out: &mut Rollout) {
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

fn encode_score(w: &mut Writer, e: usize, s: &EpisodeScore) {
    w.u64(e as u64)
        .f64(s.ret)
        .u64(s.length as u64)
        .u64(u64::from(s.diverged))
        .f64(s.distance)
        .f64(s.seconds);
    match &s.obs_moments {
        Some((mean, var)) => w.u64(1).f64s(mean).f64s(var),
        None => w.u64(0),
    };
}

fn decode_score(r: &mut Reader<'_>) -> (usize, EpisodeScore) {
    let e = r.usize();
    let (ret, length, diverged) = (r.f64(), r.usize(), r.u64() == 1);
    let (distance, seconds) = (r.f64(), r.f64());
    let obs_moments = (r.u64() == 1).then(|| (r.f64s(), r.f64s()));
    let score = EpisodeScore {
        ret,
        length,
        diverged,
        distance,
        seconds,
        obs_moments,
    };
    (e, score)
}

fn encode_env(w: &mut Writer, s: &EnvState) {
    w.f64(s.sim.time)
        .f64s(&s.sim.qpos)
        .f64s(&s.sim.qvel)
        .f64s(&s.sim.ctrl)
        .f64s(&s.sim.qacc_warmstart)
        .u64(s.steps as u64)
        .f64(s.episode_return)
        .u64s(s.rng.into_iter());
}

fn decode_env(r: &mut Reader<'_>) -> EnvState {
    let time = r.f64();
    let (qpos, qvel, ctrl, qacc_warmstart) = (r.f64s(), r.f64s(), r.f64s(), r.f64s());
    let (steps, episode_return) = (r.usize(), r.f64());
    let rng = r.u64s();
    EnvState {
        sim: SimState {
            time,
            qpos,
            qvel,
            ctrl,
            qacc_warmstart,
        },
        steps,
        episode_return,
        rng: [rng[0], rng[1], rng[2], rng[3]],
    }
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

    #[test]
    fn env_states_and_scores_survive_the_wire() {
        let s = EnvState {
            sim: SimState {
                time: 1.5,
                qpos: vec![0.1, -0.0],
                qvel: vec![f64::MIN_POSITIVE],
                ctrl: vec![],
                qacc_warmstart: vec![3.0],
            },
            steps: 17,
            episode_return: -2.5,
            rng: [1, 2, u64::MAX, 4],
        };
        let mut w = Writer::default();
        encode_env(&mut w, &s);
        assert_eq!(decode_env(&mut Reader::new(&w.bytes)), s);
        let score = EpisodeScore {
            ret: 10.0,
            length: 9,
            diverged: true,
            distance: 0.0,
            seconds: 0.072,
            obs_moments: Some((vec![1.0], vec![0.5])),
        };
        let mut w = Writer::default();
        encode_score(&mut w, 3, &score);
        assert_eq!(decode_score(&mut Reader::new(&w.bytes)), (3, score));
    }
}
