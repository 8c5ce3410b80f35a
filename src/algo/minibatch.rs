//! One minibatch of a rollout, gathered once for both networks of an update.

use super::rollout::Rollout;

/// Samples `idx` of a rollout, copied into contiguous buffers: sample `j` of the minibatch is
/// rollout sample `idx[j]`. Matrices are column-major with one column per sample, as in
/// [`Rollout`]. Buffers are reused from one gather to the next.
#[derive(Clone, Debug, Default)]
pub struct Minibatch {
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
    pub fn len(&self) -> usize {
        self.ret.len()
    }

    pub fn is_empty(&self) -> bool {
        self.ret.is_empty()
    }

    /// Everything both networks need: the value columns of [`Minibatch::gather_value`] plus
    /// actions, log-probabilities and the advantages `adv` `[T·N]`.
    pub fn gather(&mut self, r: &Rollout, idx: &[usize], adv: &[f64], ret: &[f64]) {
        self.gather_value(r, idx, ret);
        let ad = r.actions.len() / r.len();
        self.actions.clear();
        self.logp.clear();
        self.adv.clear();
        for &k in idx {
            self.actions
                .extend_from_slice(&r.actions[k * ad..(k + 1) * ad]);
            self.logp.push(r.logp[k]);
            self.adv.push(adv[k]);
        }
    }

    /// What the value network needs: observations, targets `ret` `[T·N]` and the rollout's
    /// values; the policy's columns are left empty.
    pub fn gather_value(&mut self, r: &Rollout, idx: &[usize], ret: &[f64]) {
        let od = r.obs.len() / r.len();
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
        for &k in idx {
            self.obs.extend_from_slice(&r.obs[k * od..(k + 1) * od]);
            self.ret.push(ret[k]);
            self.values.push(r.values[k]);
        }
    }
}
