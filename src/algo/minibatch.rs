//! One minibatch of a rollout: the samples a network's gradient needs, copied out of the
//! rollout by one gather for the policy and the value network alike.

use super::rollout::Rollout;
use crate::sum::{parts, Split};

/// Samples `idx` of a rollout, copied into contiguous buffers: sample `j` of the minibatch is
/// rollout sample `idx[j]`. Matrices are column-major with one column per sample, as in
/// [`Rollout`]. A gather fills the columns one network needs (all of them for the shared
/// network) and empties the others; buffers are reused from one gather to the next.
#[derive(Clone, Debug, Default)]
pub(crate) struct Minibatch {
    len: usize,
    /// `[obs_dim, B]`: normalised observations.
    pub obs: Vec<f64>,
    /// `[act_dim, B]`: sampled actions before clipping.
    pub actions: Vec<f64>,
    /// `[B]`: log π(a|s) under the acting policy.
    pub logp: Vec<f64>,
    /// `[B]`: advantages (normalise them in place if wanted).
    pub adv: Vec<f64>,
    /// `[B]`: value targets (λ-returns).
    pub ret: Vec<f64>,
    /// `[B]`: V(s) at collection time.
    pub values: Vec<f64>,
}

impl Minibatch {
    /// Samples in the minibatch.
    pub(crate) fn len(&self) -> usize {
        self.len
    }

    /// What the policy needs: observations, actions, log-probabilities and the advantages
    /// `adv` `[T·N]`; the value columns are left empty.
    pub(crate) fn gather_policy(&mut self, r: &Rollout, idx: &[usize], adv: &[f64]) {
        self.gather_obs(r, idx);
        let ad = r.actions.len() / r.len();
        for &k in idx {
            self.actions
                .extend_from_slice(&r.actions[k * ad..(k + 1) * ad]);
            self.logp.push(r.logp[k]);
            self.adv.push(adv[k]);
        }
    }

    /// What the value network needs: observations, the targets `ret` `[T·N]` and the rollout's
    /// values; the policy's columns are left empty.
    pub(crate) fn gather_value(&mut self, r: &Rollout, idx: &[usize], ret: &[f64]) {
        self.gather_obs(r, idx);
        for &k in idx {
            self.ret.push(ret[k]);
            self.values.push(r.values[k]);
        }
    }

    /// What the shared network's combined loss needs: the policy's columns and the value's.
    pub(crate) fn gather_all(&mut self, r: &Rollout, idx: &[usize], adv: &[f64], ret: &[f64]) {
        self.gather_policy(r, idx, adv);
        for &k in idx {
            self.ret.push(ret[k]);
            self.values.push(r.values[k]);
        }
    }

    /// Samples `part` of this minibatch into `out` (every column this one holds), for a
    /// gradient taken in parts (`[run] shards`).
    pub(crate) fn part_into(&self, part: std::ops::Range<usize>, out: &mut Minibatch) {
        let n = self.len.max(1);
        out.len = part.len();
        for (from, to) in [
            (&self.obs, &mut out.obs),
            (&self.actions, &mut out.actions),
            (&self.logp, &mut out.logp),
            (&self.adv, &mut out.adv),
            (&self.ret, &mut out.ret),
            (&self.values, &mut out.values),
        ] {
            let width = from.len() / n;
            to.clear();
            to.extend_from_slice(&from[part.start * width..part.end * width]);
        }
    }

    /// The tree sum over `split`'s parts of this minibatch ([`crate::sum`]): each part
    /// is copied into `scratch` and handed to `leaf` (with whether it is part 0), which returns
    /// the part's `len` numbers.
    pub(crate) fn sum_in_parts(
        &self,
        split: Split<'_>,
        len: usize,
        scratch: &mut Minibatch,
        mut leaf: impl FnMut(&Minibatch, bool) -> Vec<f64>,
    ) -> Vec<f64> {
        let ranges = parts(self.len, split.shards());
        split.sum(len, |g| {
            self.part_into(ranges[g].clone(), scratch);
            leaf(scratch, g == 0)
        })
    }

    /// Empties every column, then fills the observations.
    fn gather_obs(&mut self, r: &Rollout, idx: &[usize]) {
        for v in [
            &mut self.obs,
            &mut self.actions,
            &mut self.logp,
            &mut self.adv,
            &mut self.ret,
            &mut self.values,
        ] {
            v.clear();
        }
        self.len = idx.len();
        let od = r.obs.len() / r.len();
        for &k in idx {
            self.obs.extend_from_slice(&r.obs[k * od..(k + 1) * od]);
        }
    }
}
