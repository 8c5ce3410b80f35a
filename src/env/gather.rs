//! Putting the ranks' shares of the envs back together, exactly as one process would have them:
//! a policy search's episode scores, and (for a checkpoint) every env's state and action
//! stream.

use super::{EnvState, EpisodeScore, Share};
use crate::mujoco::SimState;
use crate::rng::Rng;
use crate::sum::Exchange;
use crate::wire::{Reader, Writer};

/// Every episode's score, in episode order, from each rank's `(episode, score)` list.
pub(crate) fn gather_scores(
    ranks: &dyn Exchange,
    mine: Vec<(usize, EpisodeScore)>,
    episodes: usize,
) -> Vec<EpisodeScore> {
    let mut slots: Vec<Option<EpisodeScore>> = vec![None; episodes];
    let parts = if ranks.size() == 1 {
        vec![mine]
    } else {
        let mut w = Writer::default();
        w.u64(mine.len() as u64);
        for (e, s) in &mine {
            encode_score(&mut w, *e, s);
        }
        ranks
            .all_gather(&w.bytes)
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
    ranks: &dyn Exchange,
    share: Share,
    states: Vec<EnvState>,
    rngs: &mut [Rng],
) -> Vec<EnvState> {
    if ranks.size() == 1 {
        return states;
    }
    let mut w = Writer::default();
    w.u64(states.len() as u64);
    for (s, rng) in states.iter().zip(&rngs[share.range()]) {
        encode_env(&mut w, s);
        w.u64s(rng.state().into_iter());
    }
    let mut all = Vec::with_capacity(share.total);
    for (r, bytes) in ranks.all_gather(&w.bytes).iter().enumerate() {
        let theirs = Share::of(r, ranks.size(), share.total);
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
