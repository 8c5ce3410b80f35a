//! The gait figures of a set of episodes (`docs/gait.md` §2): sums gathered episode by episode
//! in a [`Tally`], then the figures from the sums, so that no trace is kept.
//!
//! Arrays are `[right, left]`. A figure that a set of episodes cannot define (a stride time
//! with no stride, a phase lag when one foot never steps) is `None`.

use serde::Serialize;

use super::trace::{End, Trace};

/// Running sums over the episodes added so far.
#[derive(Clone, Debug, Default, PartialEq)]
pub(crate) struct Tally {
    episodes: usize,
    /// Episodes that fell, and those that fell before either foot completed a stride.
    fell: usize,
    fell_early: usize,
    samples: usize,
    seconds: f64,
    distance: f64,
    ret: f64,
    contact: [usize; 2],
    force: [f64; 2],
    touchdowns: [usize; 2],
    /// Stance and swing phases: how many, and their total seconds.
    stance: [(usize, f64); 2],
    swing: [(usize, f64); 2],
    /// Strides (touchdown to the foot's next touchdown): how many, total seconds, total |Δx|.
    strides: [(usize, f64, f64); 2],
    /// The sum over episodes of each joint's range of motion (max − min), radians.
    rom: [[f64; 3]; 2],
    double: usize,
    flight: usize,
    other: usize,
    /// Σ cos 2πφ, Σ sin 2πφ and the count of the phase lags φ of left touchdowns within a
    /// right stride.
    phase: (f64, f64, usize),
}

/// A foot that leaves the floor for less than this many seconds between two stances bounced:
/// it counts as down throughout (at Walker2d's 8 ms env step, gaps of 1 or 2 samples).
pub(crate) const BOUNCE_SECONDS: f64 = 0.02;

/// A foot's contact per sample with its bounces filled in: every run out of contact shorter
/// than [`BOUNCE_SECONDS`] that has contact on both sides becomes contact.
pub(crate) fn debounced(contact: impl Iterator<Item = bool>, dt: f64) -> Vec<bool> {
    let mut down: Vec<bool> = contact.collect();
    let n = down.len();
    for (v, first, len) in runs(down.clone().into_iter()) {
        if !v && first > 0 && first + len < n && (len as f64) * dt < BOUNCE_SECONDS {
            down[first..first + len].fill(true);
        }
    }
    down
}

/// The runs of equal values of `on`: `(value, first index, length)`.
fn runs(on: impl Iterator<Item = bool>) -> Vec<(bool, usize, usize)> {
    let mut out: Vec<(bool, usize, usize)> = Vec::new();
    for (i, v) in on.enumerate() {
        match out.last_mut() {
            Some(r) if r.0 == v => r.2 += 1,
            _ => out.push((v, i, 1)),
        }
    }
    out
}

impl Tally {
    /// Adds one episode.
    #[cfg(test)]
    pub(crate) fn add(&mut self, t: &Trace) {
        self.merge(&Tally::of(t));
    }

    /// Adds another tally's sums. Merging per-episode tallies in episode order gives the same
    /// bits however the episodes were spread over threads.
    pub(crate) fn merge(&mut self, o: &Tally) {
        self.episodes += o.episodes;
        self.fell += o.fell;
        self.fell_early += o.fell_early;
        self.samples += o.samples;
        self.seconds += o.seconds;
        self.distance += o.distance;
        self.ret += o.ret;
        for leg in 0..2 {
            self.contact[leg] += o.contact[leg];
            self.force[leg] += o.force[leg];
            self.touchdowns[leg] += o.touchdowns[leg];
            self.stance[leg].0 += o.stance[leg].0;
            self.stance[leg].1 += o.stance[leg].1;
            self.swing[leg].0 += o.swing[leg].0;
            self.swing[leg].1 += o.swing[leg].1;
            self.strides[leg].0 += o.strides[leg].0;
            self.strides[leg].1 += o.strides[leg].1;
            self.strides[leg].2 += o.strides[leg].2;
            for k in 0..3 {
                self.rom[leg][k] += o.rom[leg][k];
            }
        }
        self.double += o.double;
        self.flight += o.flight;
        self.other += o.other;
        self.phase.0 += o.phase.0;
        self.phase.1 += o.phase.1;
        self.phase.2 += o.phase.2;
    }

    /// One episode's sums.
    pub(crate) fn of(t: &Trace) -> Tally {
        let mut tally = Tally::default();
        tally.measure(t);
        tally
    }

    fn measure(&mut self, t: &Trace) {
        let s = &t.samples;
        let n = s.len();
        self.episodes += 1;
        self.samples += n;
        self.seconds += n as f64 * t.dt;
        self.ret += t.ret;
        self.distance += s.last().map_or(0.0, |l| l.x - t.x0);
        let down = [0, 1].map(|leg| debounced(s.iter().map(|x| x.contact[leg]), t.dt));
        let mut touchdowns: [Vec<usize>; 2] = Default::default();
        for leg in 0..2 {
            for (v, first, len) in runs(down[leg].iter().copied()) {
                let phase = if v {
                    &mut self.stance[leg]
                } else {
                    &mut self.swing[leg]
                };
                phase.0 += 1;
                phase.1 += len as f64 * t.dt;
                // A stance run that starts after the first sample began with a touchdown.
                if v && first > 0 {
                    touchdowns[leg].push(first);
                }
            }
            self.contact[leg] += down[leg].iter().filter(|&&d| d).count();
            self.force[leg] += s.iter().map(|x| x.force[leg]).sum::<f64>() * t.dt;
            self.touchdowns[leg] += touchdowns[leg].len();
            for w in touchdowns[leg].windows(2) {
                let st = &mut self.strides[leg];
                st.0 += 1;
                st.1 += (w[1] - w[0]) as f64 * t.dt;
                st.2 += (s[w[1]].x - s[w[0]].x).abs();
            }
            for k in 0..3 {
                let (lo, hi) = s
                    .iter()
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), x| {
                        (lo.min(x.angles[leg][k]), hi.max(x.angles[leg][k]))
                    });
                if n > 0 {
                    self.rom[leg][k] += hi - lo;
                }
            }
        }
        if t.end == End::Fell {
            self.fell += 1;
            if touchdowns.iter().all(|t| t.len() < 2) {
                self.fell_early += 1;
            }
        }
        for (i, x) in s.iter().enumerate() {
            let feet = down[0][i] as u8 + down[1][i] as u8;
            self.double += (feet == 2) as usize;
            self.flight += (feet == 0 && !x.other) as usize;
            self.other += x.other as usize;
        }
        // Phase lag: each left touchdown inside a right stride [r_k, r_{k+1}).
        let (right, left) = (&touchdowns[0], &touchdowns[1]);
        for &l in left {
            let k = right.partition_point(|&r| r <= l);
            if k == 0 || k == right.len() {
                continue;
            }
            let (r0, r1) = (right[k - 1], right[k]);
            let phi = (l - r0) as f64 / (r1 - r0) as f64;
            let a = std::f64::consts::TAU * phi;
            self.phase.0 += a.cos();
            self.phase.1 += a.sin();
            self.phase.2 += 1;
        }
    }

    /// The figures of the episodes added.
    pub(crate) fn figures(&self) -> Figures {
        let ratio = |a: f64, b: f64| (b > 0.0).then(|| a / b);
        let per_sample = |k: usize| ratio(k as f64, self.samples as f64).unwrap_or(0.0);
        let mean = |(n, sum): (usize, f64)| (n > 0).then(|| sum / n as f64);
        let feet: [Foot; 2] = std::array::from_fn(|leg| {
            let stance = mean(self.stance[leg]);
            let (ns, ts, xs) = self.strides[leg];
            let stride = mean((ns, ts));
            Foot {
                contact_fraction: per_sample(self.contact[leg]),
                weight_share: ratio(self.force[leg], self.force[0] + self.force[1]),
                touchdowns_per_episode: self.touchdowns[leg] as f64 / self.episodes.max(1) as f64,
                stance_seconds: stance,
                swing_seconds: mean(self.swing[leg]),
                strides: ns,
                stride_seconds: stride,
                stride_length: mean((ns, xs)),
                duty_factor: stance.zip(stride).and_then(|(a, b)| ratio(a, b)),
                range_of_motion: self.rom[leg].map(|r| r / self.episodes.max(1) as f64),
            }
        });
        let ns = self.strides[0].0 + self.strides[1].0;
        let stride = mean((ns, self.strides[0].1 + self.strides[1].1));
        // The stances of the feet that stride: a foot that never steps (down all episode, or
        // never down) has no stride cycle to be a fraction of, and its one long stance made β
        // exceed 1 (1.12 for a 6k-step PPO policy whose left foot stays down).
        let striding = |leg: usize| self.strides[leg].0 > 0;
        let stance_all = mean((0..2).filter(|&l| striding(l)).fold((0, 0.0), |(n, t), l| {
            (n + self.stance[l].0, t + self.stance[l].1)
        }));
        // A foot never down has stance time 0 (it is as asymmetric as can be).
        let stance_or_zero = |leg: usize| feet[leg].stance_seconds.unwrap_or(0.0);
        let (c, s, k) = self.phase;
        let phase_lag = (k > 0).then(|| {
            let phi = s.atan2(c) / std::f64::consts::TAU;
            PhaseLag {
                mean: phi.rem_euclid(1.0),
                concentration: (c * c + s * s).sqrt() / k as f64,
                count: k,
            }
        });
        let speed = ratio(self.distance, self.seconds).unwrap_or(0.0);
        let symmetry = Symmetry {
            stance_seconds: symmetry_index(stance_or_zero(0), stance_or_zero(1)),
            contact_fraction: symmetry_index(feet[0].contact_fraction, feet[1].contact_fraction),
            range_of_motion: std::array::from_fn(|k| {
                symmetry_index(feet[0].range_of_motion[k], feet[1].range_of_motion[k])
            }),
        };
        Figures {
            episodes: self.episodes,
            fell: self.fell,
            fell_before_a_stride: self.fell_early,
            mean_length: self.samples as f64 / self.episodes.max(1) as f64,
            mean_return: self.ret / self.episodes.max(1) as f64,
            feet,
            speed,
            direction: if speed < 0.0 { "backward" } else { "forward" },
            stride_seconds: stride,
            stride_frequency: stride.and_then(|t| ratio(1.0, t)),
            stride_length: mean((ns, self.strides[0].2 + self.strides[1].2)),
            duty_factor: stance_all.zip(stride).and_then(|(a, b)| ratio(a, b)),
            double_support: per_sample(self.double),
            flight: per_sample(self.flight),
            other_contact: per_sample(self.other),
            phase_lag,
            symmetry,
        }
    }
}

/// Robinson et al.'s symmetry index as a fraction, `2 |r − l| / (r + l)`: 0 for equal sides,
/// 2 when one side is 0. `None` when both are 0.
pub(crate) fn symmetry_index(r: f64, l: f64) -> Option<f64> {
    let sum = r + l;
    (sum > 0.0).then(|| 2.0 * (r - l).abs() / sum)
}

/// One foot's figures.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub(crate) struct Foot {
    /// Fraction of samples with the foot on the floor.
    pub contact_fraction: f64,
    /// This foot's share of both feet's time-integrated normal force.
    pub weight_share: Option<f64>,
    pub touchdowns_per_episode: f64,
    /// Mean duration of a stance (a run of samples in contact) and of a swing, seconds.
    pub stance_seconds: Option<f64>,
    pub swing_seconds: Option<f64>,
    /// Strides (touchdown to the next touchdown of this foot), their mean duration and mean
    /// root travel |Δx|.
    pub strides: usize,
    pub stride_seconds: Option<f64>,
    pub stride_length: Option<f64>,
    /// Mean stance over mean stride.
    pub duty_factor: Option<f64>,
    /// Hip, knee and ankle range of motion (max − min angle), radians, averaged over episodes.
    pub range_of_motion: [f64; 3],
}

/// The phase lag of the left foot's touchdowns within the right foot's strides, averaged on
/// the circle.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub(crate) struct PhaseLag {
    /// In [0, 1): 0 both feet land together, 0.5 alternately.
    pub mean: f64,
    /// The mean resultant length, in [0, 1]: 1 when every lag is the same.
    pub concentration: f64,
    /// Left touchdowns it is measured on.
    pub count: usize,
}

/// Symmetry indices (0 symmetric, 2 one side absent).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub(crate) struct Symmetry {
    pub stance_seconds: Option<f64>,
    pub contact_fraction: Option<f64>,
    /// Hip, knee, ankle.
    pub range_of_motion: [Option<f64>; 3],
}

/// The gait figures of a set of episodes.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub(crate) struct Figures {
    pub episodes: usize,
    /// Episodes that ended by a fall (or a failed simulation), and how many of those fell
    /// before either foot completed a stride.
    pub fell: usize,
    pub fell_before_a_stride: usize,
    /// Env steps per episode.
    pub mean_length: f64,
    pub mean_return: f64,
    /// `[right, left]`.
    pub feet: [Foot; 2],
    /// Mean forward speed (root x travelled over time), m/s, signed; and its direction.
    pub speed: f64,
    pub direction: &'static str,
    /// Over both feet's strides: mean duration, its inverse, mean root travel.
    pub stride_seconds: Option<f64>,
    pub stride_frequency: Option<f64>,
    pub stride_length: Option<f64>,
    /// Mean stance over mean stride, both feet pooled.
    pub duty_factor: Option<f64>,
    /// Fractions of samples with both feet down, with nothing of the walker on the floor, and
    /// with some part besides the feet on the floor.
    pub double_support: f64,
    pub flight: f64,
    pub other_contact: f64,
    pub phase_lag: Option<PhaseLag>,
    pub symmetry: Symmetry,
}

#[cfg(test)]
mod tests {
    use super::super::trace::Sample;
    use super::*;

    /// A trace from per-step contact strings (`R`/`L` lines of `#` down, `.` up), x advancing
    /// `dx` a step, each foot pushing 100 N (right) or 300 N (left) when down.
    fn trace(right: &str, left: &str, dx: f64, end: End) -> Trace {
        let samples = right
            .chars()
            .zip(left.chars())
            .enumerate()
            .map(|(i, (r, l))| {
                let (r, l) = (r == '#', l == '#');
                Sample {
                    contact: [r, l],
                    force: [if r { 100.0 } else { 0.0 }, if l { 300.0 } else { 0.0 }],
                    other: false,
                    x: (i + 1) as f64 * dx,
                    angles: [[0.1 * i as f64, 0.0, 0.0], [0.0, -0.05 * i as f64, 0.0]],
                }
            })
            .collect();
        Trace {
            dt: 0.01,
            x0: 0.0,
            samples,
            end,
            ret: 5.0,
        }
    }

    fn close(a: f64, b: f64) {
        assert!((a - b).abs() < 1e-12, "{a} vs {b}");
    }

    /// An alternating walk, figures worked by hand. 12 samples of 0.01 s:
    ///
    /// ```text
    /// index  0 1 2 3 4 5 6 7 8 9 10 11
    /// right  . # # # . . # # # . .  #      touchdowns at 1, 6, 11: strides 5, 5 samples
    /// left   # # . . # # # . . . #  #      touchdowns at 4, 10: left 4 in [1, 6): φ = 3/5;
    /// ```
    /// left 10 in [6, 11): φ = 4/5. Circular mean of 0.6 and 0.8 is 0.7, concentration
    /// cos(0.1·2π) = 0.809…. Right: 7 of 12 down; stance runs 3, 3, 1 (mean 7/3 samples),
    /// swing runs 1, 2, 2 (mean 5/3); strides 5 and 5 samples = 0.05 s, each Δx = 5·dx.
    /// Left: 7 down; stance 2, 3, 2; swing 2, 3. Both down at 1, 6, 11 (3/12); none down
    /// at 9 alone (1/12).
    #[test]
    fn hand_worked_alternating_trace() {
        let t = trace(".###..###..#", "##..###...##", 0.002, End::Limit);
        let mut tally = Tally::default();
        tally.add(&t);
        let f = tally.figures();
        let (r, l) = (&f.feet[0], &f.feet[1]);
        close(r.contact_fraction, 7.0 / 12.0);
        close(l.contact_fraction, 7.0 / 12.0);
        close(r.touchdowns_per_episode, 3.0);
        close(l.touchdowns_per_episode, 2.0);
        close(r.stance_seconds.unwrap(), 0.07 / 3.0);
        close(r.swing_seconds.unwrap(), 0.05 / 3.0);
        close(l.stance_seconds.unwrap(), 0.07 / 3.0);
        close(l.swing_seconds.unwrap(), 0.025);
        assert_eq!((r.strides, l.strides), (2, 1));
        close(r.stride_seconds.unwrap(), 0.05);
        close(l.stride_seconds.unwrap(), 0.06);
        close(r.stride_length.unwrap(), 0.01);
        close(l.stride_length.unwrap(), 0.012);
        close(r.duty_factor.unwrap(), (0.07 / 3.0) / 0.05);
        // Weight: right 7 samples × 100 N, left 7 × 300 N.
        close(r.weight_share.unwrap(), 0.25);
        close(l.weight_share.unwrap(), 0.75);
        // Hip of the right leg goes 0 … 1.1 rad, knee of the left 0 … −0.55.
        close(r.range_of_motion[0], 1.1);
        close(l.range_of_motion[1], 0.55);
        close(f.symmetry.range_of_motion[0].unwrap(), 2.0);
        assert_eq!(f.symmetry.range_of_motion[2], None);
        close(f.symmetry.stance_seconds.unwrap(), 0.0);
        close(f.double_support, 0.25);
        close(f.flight, 1.0 / 12.0);
        close(f.other_contact, 0.0);
        // Three strides: 0.05, 0.05, 0.06 s.
        close(f.stride_seconds.unwrap(), 0.16 / 3.0);
        close(f.stride_frequency.unwrap(), 3.0 / 0.16);
        // Stance runs of both feet: 7 + 7 samples over 6 runs.
        close(f.duty_factor.unwrap(), (0.14 / 6.0) / (0.16 / 3.0));
        let p = f.phase_lag.unwrap();
        close(p.mean, 0.7);
        close(p.concentration, (0.1 * std::f64::consts::TAU).cos());
        assert_eq!(p.count, 2);
        // 12 steps of 0.002 m in 0.12 s.
        close(f.speed, 0.2);
        assert_eq!(f.direction, "forward");
        assert_eq!((f.fell, f.fell_before_a_stride), (0, 0));
    }

    /// One foot never down: its weight share is 0, its stance symmetry index 2, no phase lag;
    /// a fall before any stride is counted as such; backward travel has a negative speed.
    #[test]
    fn one_leg_and_an_early_fall() {
        let hop = trace("#..#..#..#", "..........", -0.01, End::Limit);
        let fall = trace("..##", "....", 0.0, End::Fell);
        let mut tally = Tally::default();
        tally.add(&hop);
        tally.add(&fall);
        let f = tally.figures();
        assert_eq!(f.feet[1].weight_share, Some(0.0));
        close(
            f.feet[0].weight_share.unwrap() + f.feet[1].weight_share.unwrap(),
            1.0,
        );
        close(f.symmetry.stance_seconds.unwrap(), 2.0);
        // Right stance runs: four of 1 sample in the hop, one of 2 in the fall.
        close(f.feet[0].stance_seconds.unwrap(), 0.06 / 5.0);
        assert_eq!(f.feet[1].stance_seconds, None);
        assert!(f.phase_lag.is_none());
        assert_eq!((f.fell, f.fell_before_a_stride), (1, 1));
        // Right touchdowns at 3, 6, 9 (the run at 0 is not a touchdown), and 2 in the fall.
        close(f.feet[0].touchdowns_per_episode, 2.0);
        assert_eq!(f.feet[0].strides, 2);
        close(f.mean_length, 7.0);
        // −0.1 m in 0.1 s, then 0 m in 0.04 s.
        close(f.speed, -0.1 / 0.14);
        assert_eq!(f.direction, "backward");
        // Wrapped lags average on the circle: 0.95 and 0.05 give 0, not 0.5.
        let mut t = Tally::default();
        for phi in [0.95f64, 0.05] {
            let a = std::f64::consts::TAU * phi;
            t.phase.0 += a.cos();
            t.phase.1 += a.sin();
            t.phase.2 += 1;
        }
        let m = t.figures().phase_lag.unwrap().mean;
        assert!(!(1e-9..=1.0 - 1e-9).contains(&m), "{m}");
    }

    /// The pooled duty factor leaves out a foot that never strides: the right foot steps
    /// (touchdowns at 1, 7, 13: strides of 6 samples, stances of 3, β = 0.5) while the left
    /// stays down for all 16 samples. Pooling the left's one stance made it (9 + 16) / 4 / 6 =
    /// 1.04, more than a whole stride in stance.
    #[test]
    fn duty_factor_leaves_out_a_foot_that_never_strides() {
        let t = trace(".###...###...###", "################", 0.01, End::Limit);
        let mut tally = Tally::default();
        tally.add(&t);
        let f = tally.figures();
        assert_eq!((f.feet[0].strides, f.feet[1].strides), (2, 0));
        close(f.feet[0].duty_factor.unwrap(), 0.5);
        assert_eq!(f.feet[1].duty_factor, None);
        close(f.duty_factor.unwrap(), 0.5);
    }

    /// Gaps shorter than 20 ms between two stances are bounces; a gap at either end is not.
    #[test]
    fn bounces_are_filled_in() {
        let on = |s: &str| s.chars().map(|c| c == '#').collect::<Vec<_>>();
        let got = debounced(on(".#.#..#.").into_iter(), 0.01);
        assert_eq!(got, on(".###..#."));
        // At 8 ms a step, gaps of 1 and 2 samples are bounces, 3 are a swing.
        let got = debounced(on("#.#..#...#").into_iter(), 0.008);
        assert_eq!(got, on("######...#"));
        // The figures count the filled-in trace: one stance, no touchdown inside it.
        let t = trace("#.#.#", "#####", 0.0, End::Limit);
        let f = Tally::of(&t).figures();
        assert_eq!(f.feet[0].touchdowns_per_episode, 0.0);
        assert_eq!(f.feet[0].contact_fraction, 1.0);
    }

    #[test]
    fn symmetry_index_is_robinsons() {
        close(symmetry_index(1.0, 1.0).unwrap(), 0.0);
        close(symmetry_index(3.0, 1.0).unwrap(), 1.0);
        close(symmetry_index(0.0, 2.0).unwrap(), 2.0);
        assert_eq!(symmetry_index(0.0, 0.0), None);
    }
}
