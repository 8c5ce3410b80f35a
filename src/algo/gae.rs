//! Generalized advantage estimation (Schulman et al. 2016, "High-Dimensional Continuous Control
//! Using Generalized Advantage Estimation", eq. 16) over a time-major `[T, N]` rollout.
//!
//! Every array here is `[T, N]` stored time-major: the entry of step `t` in env column `n` is at
//! index `t * N + n`. Each column is an independent stream of transitions that may contain several
//! episode ends; the recursion runs backwards in time within each column.

/// The transitions of a `[T, N]` rollout that GAE reads. Every slice has length `T * N`,
/// time-major, index `t * envs + n`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Transitions<'a> {
    /// `[T, N]` reward `r_t` of the transition `s_t → s_{t+1}`.
    pub(crate) rewards: &'a [f64],
    /// `[T, N]` value estimates `V(s_t)` of the observation the action was taken in.
    pub(crate) values: &'a [f64],
    /// `[T, N]` value estimates `V(s_{t+1})` of the TRUE next observation of the transition.
    /// For a truncated step this is the final observation before the auto-reset (we bootstrap
    /// on it); for a non-final step it equals `values[t + 1]`; in the last row it is `V` of the
    /// observation the next rollout starts from. Ignored (may be anything, even NaN) where
    /// `terminated` is set, because `V(terminal) = 0`.
    pub(crate) next_values: &'a [f64],
    /// `[T, N]` true where `s_{t+1}` is terminal (the walker fell): no bootstrap and the trace
    /// is cut.
    pub(crate) terminated: &'a [bool],
    /// `[T, N]` true where the episode was cut by the time limit: the bootstrap on
    /// `next_values` is kept but the trace is cut (the next row belongs to a new episode).
    pub(crate) truncated: &'a [bool],
    /// `N`, the number of env columns (`T = rewards.len() / N`).
    pub(crate) envs: usize,
}

/// Computes GAE(γ, λ) advantages and TD(λ) value targets for the `[T, N]` transitions `steps`.
///
/// * `gamma`: discount γ; `lambda`: GAE λ (0 = one-step TD errors, 1 = Monte-Carlo returns).
/// * `advantages_out`: `[T, N]` receives `A_t`; `returns_out`: `[T, N]` receives `A_t + V(s_t)`.
///
/// With `done_t = terminated_t || truncated_t`:
/// ```text
/// δ_t = r_t + γ (1 − terminated_t) next_values_t − values_t
/// A_t = δ_t + γ λ (1 − done_t) A_{t+1},        A_T = 0 (the rollout simply ends)
/// ```
/// This is eq. 16 of Schulman et al. 2016, `A_t = Σ_l (γλ)^l δ_{t+l}`, summed up to the episode
/// end. Unlike Brax's `compute_gae`, which zeroes the TD error of truncated steps, truncated steps
/// keep their bootstrapped TD error here.
pub(crate) fn gae(
    steps: &Transitions<'_>,
    gamma: f64,
    lambda: f64,
    advantages_out: &mut [f64],
    returns_out: &mut [f64],
) {
    let Transitions {
        rewards,
        values,
        next_values,
        terminated,
        truncated,
        envs: n_envs,
    } = *steps;
    let len = rewards.len();
    assert!(n_envs > 0, "gae: n_envs must be positive");
    assert_eq!(len % n_envs, 0, "gae: length is not a multiple of n_envs");
    for (name, l) in [
        ("values", values.len()),
        ("next_values", next_values.len()),
        ("terminated", terminated.len()),
        ("truncated", truncated.len()),
        ("advantages_out", advantages_out.len()),
        ("returns_out", returns_out.len()),
    ] {
        assert_eq!(l, len, "gae: {name} has the wrong length");
    }
    let t_len = len / n_envs;
    // A_{t+1} per env column; zero past the last row.
    let mut next_adv = vec![0.0; n_envs];
    for t in (0..t_len).rev() {
        for (n, carry) in next_adv.iter_mut().enumerate() {
            let i = t * n_envs + n;
            // Branches, not mask products, so that an ignored next value cannot leak a NaN.
            let bootstrap = if terminated[i] {
                0.0
            } else {
                gamma * next_values[i]
            };
            let delta = rewards[i] + bootstrap - values[i];
            let trace = if terminated[i] || truncated[i] {
                0.0
            } else {
                gamma * lambda * *carry
            };
            let a = delta + trace;
            advantages_out[i] = a;
            returns_out[i] = a + values[i];
            *carry = a;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `[T, n]` transitions of rewards `r`, values `v`, next values `nv` and the episode ends.
    fn steps<'a>(
        r: &'a [f64],
        v: &'a [f64],
        nv: &'a [f64],
        term: &'a [bool],
        trunc: &'a [bool],
        n: usize,
    ) -> Transitions<'a> {
        Transitions {
            rewards: r,
            values: v,
            next_values: nv,
            terminated: term,
            truncated: trunc,
            envs: n,
        }
    }

    /// Runs [`gae`] and returns `(advantages, returns)`.
    fn run(steps: Transitions<'_>, gamma: f64, lambda: f64) -> (Vec<f64>, Vec<f64>) {
        let mut a = vec![0.0; steps.rewards.len()];
        let mut ret = vec![0.0; steps.rewards.len()];
        gae(&steps, gamma, lambda, &mut a, &mut ret);
        (a, ret)
    }

    /// The hand case's columns: rewards, values, next values, episode ends, and the
    /// advantages worked out by hand.
    struct HandCase {
        r: [f64; 5],
        v: [f64; 5],
        nv: [f64; 5],
        term: [bool; 5],
        trunc: [bool; 5],
        adv: [f64; 5],
    }

    /// The hand case: five steps of one env, γ = λ = 0.5 (so γλ = 0.25).
    /// Step 1 terminates (its next value is NaN to prove it is ignored); step 3 is truncated with a
    /// true final observation worth 8; step 4 is the last row, bootstrapping on 4.
    fn hand_case() -> HandCase {
        let r = [1.0, 3.0, 2.0, 2.0, 1.0];
        let v = [1.0, 2.0, 1.0, 2.0, 1.0];
        let nv = [2.0, f64::NAN, 2.0, 8.0, 4.0];
        let term = [false, true, false, false, false];
        let trunc = [false, false, false, true, false];
        // δ_0 = 1 + 0.5·2 − 1 = 1
        // δ_1 = 3 + 0     − 2 = 1     (terminated: no bootstrap)
        // δ_2 = 2 + 0.5·2 − 1 = 2
        // δ_3 = 2 + 0.5·8 − 2 = 4     (truncated: bootstrap on the true final obs)
        // δ_4 = 1 + 0.5·4 − 1 = 2     (last row: bootstrap on V of the current obs)
        // A_4 = δ_4                = 2
        // A_3 = δ_3 (trace cut)    = 4
        // A_2 = δ_2 + 0.25·A_3     = 2 + 1 = 3
        // A_1 = δ_1 (trace cut)    = 1
        // A_0 = δ_0 + 0.25·A_1     = 1 + 0.25 = 1.25
        let adv = [1.25, 1.0, 3.0, 4.0, 2.0];
        HandCase {
            r,
            v,
            nv,
            term,
            trunc,
            adv,
        }
    }

    /// Tolerance 1e-12 on every advantage and return.
    #[test]
    fn hand_computed_five_steps_with_termination_and_truncation() {
        let HandCase {
            r,
            v,
            nv,
            term,
            trunc,
            adv,
        } = hand_case();
        let (a, ret) = run(steps(&r, &v, &nv, &term, &trunc, 1), 0.5, 0.5);
        // Returns = A + V = [2.25, 3, 4, 6, 3].
        let expected_ret = [2.25, 3.0, 4.0, 6.0, 3.0];
        for t in 0..5 {
            assert!(
                (a[t] - adv[t]).abs() < 1e-12,
                "A_{t} = {} != {}",
                a[t],
                adv[t]
            );
            assert!(
                (ret[t] - expected_ret[t]).abs() < 1e-12,
                "R_{t} = {}",
                ret[t]
            );
        }
    }

    /// Two interleaved env columns give exactly (bit-for-bit) the single-column results, and the
    /// second column matches its own hand computation to 1e-12.
    #[test]
    fn two_env_columns_are_independent() {
        let HandCase {
            r: r0,
            v: v0,
            nv: nv0,
            term: term0,
            trunc: trunc0,
            adv: adv0,
        } = hand_case();
        // Column 1, γ = λ = 0.5, no episode end, next_values[t] = values[t + 1], last bootstrap 4:
        // δ = r + 0.5·nv − v = [0 + 0.5 − 0, 1 + 0 − 1, 2 + 0.5 − 0, 1 + 1 − 1, 1 + 2 − 2]
        //   = [0.5, 0, 2.5, 1, 1]
        // A_4 = 1; A_3 = 1 + 0.25 = 1.25; A_2 = 2.5 + 0.3125 = 2.8125;
        // A_1 = 0 + 0.703125 = 0.703125; A_0 = 0.5 + 0.17578125 = 0.67578125
        let r1 = [0.0, 1.0, 2.0, 1.0, 1.0];
        let v1 = [0.0, 1.0, 0.0, 1.0, 2.0];
        let nv1 = [1.0, 0.0, 1.0, 2.0, 4.0];
        let adv1 = [0.67578125, 0.703125, 2.8125, 1.25, 1.0];
        let no = [false; 5];
        let interleave = |a: &[f64], b: &[f64]| -> Vec<f64> {
            a.iter().zip(b).flat_map(|(&x, &y)| [x, y]).collect()
        };
        let interleave_b = |a: &[bool], b: &[bool]| -> Vec<bool> {
            a.iter().zip(b).flat_map(|(&x, &y)| [x, y]).collect()
        };
        let (r, v, nv) = (
            interleave(&r0, &r1),
            interleave(&v0, &v1),
            interleave(&nv0, &nv1),
        );
        let (term, trunc) = (interleave_b(&term0, &no), interleave_b(&trunc0, &no));
        let (a, ret) = run(steps(&r, &v, &nv, &term, &trunc, 2), 0.5, 0.5);
        let (a0, ret0) = run(steps(&r0, &v0, &nv0, &term0, &trunc0, 1), 0.5, 0.5);
        let (a1, ret1) = run(steps(&r1, &v1, &nv1, &no, &no, 1), 0.5, 0.5);
        for t in 0..5 {
            assert_eq!(a[2 * t], a0[t]);
            assert_eq!(a[2 * t + 1], a1[t]);
            assert_eq!(ret[2 * t], ret0[t]);
            assert_eq!(ret[2 * t + 1], ret1[t]);
            assert!((a0[t] - adv0[t]).abs() < 1e-12);
            assert!((a1[t] - adv1[t]).abs() < 1e-12, "A1_{t} = {}", a1[t]);
        }
    }

    /// λ = 1 on an episode that terminates in the last row: A_t = G_t − V(s_t) with the discounted
    /// Monte-Carlo return G_t = Σ_k γ^k r_{t+k}; tolerance 1e-12.
    #[test]
    fn lambda_one_is_monte_carlo_minus_values() {
        let gamma = 0.9;
        let r = [1.0, -2.0, 0.5, 3.0];
        let v = [0.3, -1.2, 2.0, 0.7];
        // Within the episode next_values[t] = values[t + 1]; the last one is ignored (terminal).
        let nv = [v[1], v[2], v[3], 123.0];
        let term = [false, false, false, true];
        let (a, ret) = run(steps(&r, &v, &nv, &term, &[false; 4], 1), gamma, 1.0);
        let mut g = 0.0;
        for t in (0..4).rev() {
            g = r[t] + gamma * g;
            assert!((a[t] - (g - v[t])).abs() < 1e-12, "t = {t}");
            assert!((ret[t] - g).abs() < 1e-12);
        }
    }

    /// λ = 0 gives the one-step TD errors δ_t, episode ends or not; tolerance 1e-12.
    #[test]
    fn lambda_zero_is_one_step_td_error() {
        let gamma = 0.99;
        let n = 3;
        let t_len = 6;
        let mut rng = crate::rng::Rng::new(11, crate::rng::Stream::Env, 0);
        let mut gen = |len: usize| -> Vec<f64> { (0..len).map(|_| rng.normal()).collect() };
        let (r, v, nv) = (gen(n * t_len), gen(n * t_len), gen(n * t_len));
        let term: Vec<bool> = (0..n * t_len).map(|i| i % 5 == 2).collect();
        let trunc: Vec<bool> = (0..n * t_len).map(|i| i % 7 == 4).collect();
        let (a, _) = run(steps(&r, &v, &nv, &term, &trunc, n), gamma, 0.0);
        for i in 0..n * t_len {
            let boot = if term[i] { 0.0 } else { gamma * nv[i] };
            assert!((a[i] - (r[i] + boot - v[i])).abs() < 1e-12, "i = {i}");
        }
    }
}
