//! `[policy] kind = "gait"`: a periodic gait controller in the spirit of Kohl & Stone's AIBO
//! gait (2004): a handful of meaningful numbers that a policy search can tune (`docs/fd.md`).
//!
//! Every actuated joint `j` follows a target angle around a shared frequency `f`,
//!
//! ```text
//! q*_j(t) = offset_j + amplitude_j · sin(2π f t / 100 + phase_j)        (t in env steps)
//! a_j     = KP · (q*_j − q_j) − KD · q̇_j  (+ torso_gain · pitch on the two hips)
//! ```
//!
//! tracked by a fixed PD loop on the joint's angle and velocity, with one feedback gain that
//! leans both hips with the torso's pitch. That is 3 × 6 + 2 = 20 parameters for Walker2d,
//! stored as `policy.gait.{amplitude, phase, offset}` `[act_dim]`, `policy.gait.frequency`
//! `[1]` (cycles per 100 env steps: 1 is 1.25 Hz at Walker2d's 8 ms step) and
//! `policy.gait.torso_gain` `[1]`.
//!
//! The controller reads the raw observation of a planar walker: `obs[1]` is the torso pitch,
//! `obs[2 + j]` joint `j`'s angle and `obs[obs_dim − act_dim + j]` its velocity, which is the
//! built-in model's layout (config checks refuse other sizes and observation normalisation).

use std::f64::consts::PI;
use std::ops::Range;

use crate::nn::ParamLayout;

/// Proportional gain of the joint tracking loop (action units per radian; the built-in
/// actuators have gear 100, so 2 is 200 N·m per radian before clipping to ±1).
pub(crate) const KP: f64 = 2.0;
/// Derivative gain (action units per rad/s).
pub(crate) const KD: f64 = 0.1;

/// Where a gait's parameters live.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) struct Gait {
    act_dim: usize,
    amplitude: Range<usize>,
    phase: Range<usize>,
    offset: Range<usize>,
    frequency: usize,
    torso_gain: usize,
    range: Range<usize>,
}

impl Gait {
    /// Registers the gait's segments in `layout` for `act_dim` joints.
    pub(crate) fn new(act_dim: usize, layout: &mut ParamLayout) -> Gait {
        let start = layout.len();
        let amplitude = layout.push("policy.gait.amplitude", &[act_dim]);
        let phase = layout.push("policy.gait.phase", &[act_dim]);
        let offset = layout.push("policy.gait.offset", &[act_dim]);
        let frequency = layout.push("policy.gait.frequency", &[1]).start;
        let torso_gain = layout.push("policy.gait.torso_gain", &[1]).start;
        Gait {
            act_dim,
            amplitude,
            phase,
            offset,
            frequency,
            torso_gain,
            range: start..layout.len(),
        }
    }

    /// Where all of the gait's parameters are.
    pub(crate) fn param_range(&self) -> Range<usize> {
        self.range.clone()
    }

    /// The starting gait, which takes steps from the first iteration: the legs swing in
    /// antiphase at 1 Hz (f = 0.8), the hips lean with the torso (gain 1.2). Found by a coarse
    /// random search over symmetric gaits, then rounded; on the built-in walker it walks about
    /// 1.2 m at 0.6 m/s before it falls after some 250 steps (return about 410).
    /// Per leg (thigh, knee, foot): (amplitude, phase, offset); the left leg half a cycle
    /// behind the right.
    pub(crate) fn init(&self, params: &mut [f64]) {
        let per_leg: [(f64, f64, f64); 3] =
            [(0.25, 1.1, 0.0), (0.25, 0.0, -0.05), (0.15, -1.45, 0.4)];
        for j in 0..self.act_dim {
            let (amp, phase, offset) = per_leg[j % 3];
            let leg = (j / 3) as f64;
            params[self.amplitude.start + j] = amp;
            params[self.phase.start + j] = phase + leg * PI;
            params[self.offset.start + j] = offset;
        }
        params[self.frequency] = 0.8;
        params[self.torso_gain] = 1.2;
    }

    /// The action `[act_dim]` for the raw observation `obs`, `step` env steps into the episode.
    pub(crate) fn act(&self, params: &[f64], obs: &[f64], step: usize, out: &mut [f64]) {
        let ad = self.act_dim;
        let vel = obs.len() - ad;
        let angle = 2.0 * PI * params[self.frequency] * step as f64 / 100.0;
        let lean = params[self.torso_gain] * obs[1];
        for (j, a) in out.iter_mut().enumerate().take(ad) {
            let target = params[self.offset.start + j]
                + params[self.amplitude.start + j] * (angle + params[self.phase.start + j]).sin();
            *a = KP * (target - obs[2 + j]) - KD * obs[vel + j];
            if j % 3 == 0 {
                *a += lean;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    /// At step 0 with the joints at rest, the action is KP times the target, whose sine is
    /// the phase's; a quarter period later the sine has moved by a quarter turn.
    #[test]
    fn act_tracks_the_target_by_hand() {
        let mut layout = ParamLayout::new();
        let g = Gait::new(2, &mut layout);
        assert_eq!(layout.len(), 8);
        let mut p = layout.zeros();
        // amplitude [0.5, 1], phase [0, π/2], offset [0.1, -0.2], f = 2, gain 3.
        p.copy_from_slice(&[0.5, 1.0, 0.0, FRAC_PI_2, 0.1, -0.2, 2.0, 3.0]);
        // obs: [z, pitch, q0, q1, v0, v1] with pitch 0.1, q = [0.05, 0], v = [1, -2].
        let obs = [1.2, 0.1, 0.05, 0.0, 1.0, -2.0];
        let mut a = [0.0; 2];
        g.act(&p, &obs, 0, &mut a);
        // joint 0 (a hip, j % 3 == 0): KP·(0.1 + 0 − 0.05) − KD·1 + 3·0.1
        assert!((a[0] - (KP * 0.05 - KD + 0.3)).abs() < 1e-12, "{a:?}");
        // joint 1: KP·(−0.2 + 1·sin(π/2) − 0) − KD·(−2)
        assert!((a[1] - (KP * 0.8 + 2.0 * KD)).abs() < 1e-12, "{a:?}");
        // f = 2 cycles per 100 steps: step 12.5 would be a quarter period; step 25 a half.
        g.act(&p, &obs, 25, &mut a);
        assert!(
            (a[1] - (KP * (-0.2 - 1.0) + 2.0 * KD)).abs() < 1e-12,
            "{a:?}"
        );
    }
}
