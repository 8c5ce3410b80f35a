//! Synchronous successive halving: every trial trains to the first rung's budget; at each
//! rung the best 1/η go on to η times the budget, until the full budget (docs/sweep.md §3).
//!
//! The decisions are made once a whole rung has trained, from its objectives in trial order,
//! so they never depend on which trial finished first.

use super::space::Direction;

/// The rungs' budgets in env steps: `min_steps · η^k`, the last one the full `total` (a
/// `min_steps` at or past `total` is one rung of `total`).
pub(crate) fn budgets(min_steps: u64, eta: u64, total: u64) -> Vec<u64> {
    let mut out = Vec::new();
    let mut b = min_steps.max(1);
    while b < total {
        out.push(b);
        b = b.saturating_mul(eta);
    }
    out.push(total);
    out
}

/// The trials a rung promotes: the best ⌊n/η⌋ (at least one) of `scored` (trial, objective),
/// ties and missing (NaN) objectives broken by trial order; returned in trial order.
pub(crate) fn promote(scored: &[(usize, f64)], direction: Direction, eta: u64) -> Vec<usize> {
    let keep = (scored.len() / eta as usize).max(1).min(scored.len());
    let mut ranked = scored.to_vec();
    ranked.sort_by(|a, b| {
        direction
            .loss(a.1)
            .total_cmp(&direction.loss(b.1))
            .then(a.0.cmp(&b.0))
    });
    let mut kept: Vec<usize> = ranked[..keep].iter().map(|t| t.0).collect();
    kept.sort_unstable();
    kept
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Budgets grow by η from min_steps and end at the total.
    #[test]
    fn budgets_grow_by_eta_to_the_total() {
        assert_eq!(budgets(1000, 3, 20_000), [1000, 3000, 9000, 20_000]);
        assert_eq!(budgets(1000, 2, 4000), [1000, 2000, 4000]);
        assert_eq!(budgets(5000, 3, 4000), [4000]);
        assert_eq!(budgets(4000, 3, 4000), [4000]);
    }

    /// By hand: nine trials, η = 3, maximising: the best three go on, in trial order; a
    /// missing objective never does; ties go to the earlier trial; minimising turns it round.
    #[test]
    fn promotions_by_hand() {
        let scored = [
            (0, 5.0),
            (1, 9.0),
            (2, f64::NAN),
            (3, 1.0),
            (4, 7.0),
            (5, 9.0),
            (6, -3.0),
            (7, 2.0),
            (8, 8.0),
        ];
        assert_eq!(promote(&scored, Direction::Maximize, 3), [1, 5, 8]);
        assert_eq!(promote(&scored, Direction::Minimize, 3), [3, 6, 7]);
        // Ties: 1 and 5 both 9.0; keeping one takes trial 1.
        assert_eq!(promote(&scored, Direction::Maximize, 9), [1]);
        // Fewer trials than η still keep one; two of five at η = 2.
        assert_eq!(promote(&scored[..2], Direction::Maximize, 3), [1]);
        assert_eq!(promote(&scored[..5], Direction::Maximize, 2), [1, 4]);
        // The survivors of the survivors: rung 2 of the example.
        let rung1 = [(1, 3.0), (5, 4.0), (8, 3.5)];
        assert_eq!(promote(&rung1, Direction::Maximize, 3), [5]);
    }
}
