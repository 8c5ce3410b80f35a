//! A one-word name for a gait, from its figures (`docs/gait.md` §3). The rule is a short
//! decision list; its thresholds are the constants below.

use serde::Serialize;

use super::figures::Figures;

/// Below this mean speed (m/s) the walker makes no real progress: a stand or a shuffle.
pub(crate) const MIN_SPEED: f64 = 0.1;
/// A leg bearing less than this share of the weight is not used: a one-leg gait.
pub(crate) const MIN_WEIGHT_SHARE: f64 = 0.1;
/// A gait with at least this fraction of samples in the air has flight phases.
pub(crate) const MIN_FLIGHT: f64 = 0.05;
/// How near the phase lag must be to 0 (legs together) or 0.5 (alternating).
pub(crate) const PHASE_TOLERANCE: f64 = 0.15;

/// What a gait is called.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub(crate) enum GaitClass {
    /// Most episodes fell before either foot completed a stride.
    Fall,
    /// No stride and no progress.
    Stand,
    /// Steps without progress, or progress without a stride (sliding).
    Shuffle,
    /// One leg bears (nearly) all the weight, with flight phases.
    OneLegHop,
    /// One leg bears the weight, always on the floor: pushing along without leaving it.
    OneLegScoot,
    /// Both legs bear weight, landing together, with flight phases.
    TwoLegHop,
    /// Both legs bear weight, landing together, never airborne.
    TwoLegScoot,
    /// Legs alternating, no flight.
    Walk,
    /// Legs alternating, with flight.
    Run,
    /// Both legs used, but neither together nor alternating (or one never steps).
    Irregular,
}

impl GaitClass {
    /// The word, as printed and in JSON.
    pub(crate) fn name(self) -> &'static str {
        match self {
            GaitClass::Fall => "fall",
            GaitClass::Stand => "stand",
            GaitClass::Shuffle => "shuffle",
            GaitClass::OneLegHop => "one-leg-hop",
            GaitClass::OneLegScoot => "one-leg-scoot",
            GaitClass::TwoLegHop => "two-leg-hop",
            GaitClass::TwoLegScoot => "two-leg-scoot",
            GaitClass::Walk => "walk",
            GaitClass::Run => "run",
            GaitClass::Irregular => "irregular",
        }
    }

    /// The class of a set of episodes' figures: the first rule that holds.
    pub(crate) fn of(f: &Figures) -> GaitClass {
        if 2 * f.fell_before_a_stride > f.episodes {
            return GaitClass::Fall;
        }
        let strides = f.feet[0].strides + f.feet[1].strides;
        if f.speed.abs() < MIN_SPEED || strides == 0 {
            return if strides == 0 && f.speed.abs() < MIN_SPEED {
                GaitClass::Stand
            } else {
                GaitClass::Shuffle
            };
        }
        let flight = f.flight >= MIN_FLIGHT;
        let share = |leg: usize| f.feet[leg].weight_share.unwrap_or(0.0);
        if share(0).min(share(1)) < MIN_WEIGHT_SHARE {
            return if flight {
                GaitClass::OneLegHop
            } else {
                GaitClass::OneLegScoot
            };
        }
        let Some(lag) = &f.phase_lag else {
            return GaitClass::Irregular;
        };
        let phi = lag.mean;
        if phi.min(1.0 - phi) <= PHASE_TOLERANCE {
            if flight {
                GaitClass::TwoLegHop
            } else {
                GaitClass::TwoLegScoot
            }
        } else if (phi - 0.5).abs() <= PHASE_TOLERANCE {
            if flight {
                GaitClass::Run
            } else {
                GaitClass::Walk
            }
        } else {
            GaitClass::Irregular
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::figures::Tally;
    use super::super::trace::{End, Sample, Trace};
    use super::*;

    /// `n` repetitions of a cycle of (right down, left down) pairs, moving `dx` a step.
    fn cycle(pattern: &[(bool, bool)], n: usize, dx: f64, end: End) -> Figures {
        let samples: Vec<Sample> = (0..n * pattern.len())
            .map(|i| {
                let (r, l) = pattern[i % pattern.len()];
                Sample {
                    contact: [r, l],
                    force: [r as u8 as f64 * 400.0, l as u8 as f64 * 400.0],
                    x: i as f64 * dx,
                    ..Sample::default()
                }
            })
            .collect();
        let mut t = Tally::default();
        t.add(&Trace {
            dt: 0.01,
            x0: 0.0,
            samples,
            end,
            ret: 0.0,
        });
        t.figures()
    }

    const D: bool = true;
    const U: bool = false;

    /// A contact pattern (right, left down per step), its flight share, and the class it makes.
    type Case<'a> = (&'a [(bool, bool)], f64, GaitClass);

    #[test]
    fn each_class_from_its_pattern() {
        let cases: &[Case] = &[
            // Alternating with double support: walk.
            (
                &[(D, D), (D, U), (D, U), (D, D), (U, D), (U, D)],
                0.005,
                GaitClass::Walk,
            ),
            // Alternating with flight between the stances: run.
            (
                &[(D, U), (D, U), (U, U), (U, D), (U, D), (U, U)],
                0.005,
                GaitClass::Run,
            ),
            // Both together, then in the air: two-leg hop.
            (
                &[(D, D), (D, D), (U, U), (U, U)],
                0.005,
                GaitClass::TwoLegHop,
            ),
            // The right alone, bouncing: one-leg hop.
            (
                &[(D, U), (D, U), (U, U), (U, U)],
                -0.005,
                GaitClass::OneLegHop,
            ),
            // Alternating, but going nowhere: shuffle.
            (
                &[(D, D), (D, U), (D, U), (D, D), (U, D), (U, D)],
                0.0,
                GaitClass::Shuffle,
            ),
            // Feet down the whole time, still: stand.
            (&[(D, D)], 0.0, GaitClass::Stand),
            // Left a quarter cycle behind the right: irregular.
            (
                &[(D, U), (U, D), (U, U), (U, U)],
                0.005,
                GaitClass::Irregular,
            ),
        ];
        for (pattern, dx, want) in cases {
            let f = cycle(pattern, 30, *dx, End::Limit);
            assert_eq!(GaitClass::of(&f), *want, "{pattern:?}: {f:#?}");
        }
    }

    /// Falling before a stride is a fall, whatever the contacts; falling after strides is not.
    #[test]
    fn a_fall_is_an_episode_that_ends_before_its_first_stride() {
        let f = cycle(&[(U, U), (D, D)], 1, 0.0, End::Fell);
        assert_eq!(GaitClass::of(&f), GaitClass::Fall);
        let walk = [(D, D), (D, U), (D, U), (D, D), (U, D), (U, D)];
        let f = cycle(&walk, 30, 0.005, End::Fell);
        assert_eq!(GaitClass::of(&f), GaitClass::Walk);
    }
}
