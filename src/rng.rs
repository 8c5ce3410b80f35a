//! Seeded random streams with a state small enough to checkpoint.
//!
//! walker owns its generator instead of taking one from a crate so that a given seed means the
//! same numbers in every future build: `rand` documents that its distributions may change value
//! between versions, and exact resume needs the whole state (four `u64`s) in the checkpoint.
//!
//! The generator is xoshiro256++ (Blackman & Vigna 2019) seeded through SplitMix64. A stream is
//! named by `(seed, stream, index)`, as Brax names its keys: every env, the minibatch shuffle and
//! the initialiser draw from their own stream, so the order in which threads run never changes a
//! number.

/// One step of SplitMix64: the standard way to spread a 64-bit seed over xoshiro's 256-bit state.
fn splitmix64(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Named purposes for random streams, so that two uses never share a sequence by accident.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u64)]
pub enum Stream {
    /// Reset noise and action sampling of one environment (index = env index).
    Env = 1,
    /// Parameter initialisation.
    Init = 2,
    /// Minibatch shuffling in the learner.
    Shuffle = 3,
    /// Evaluation episodes (index = episode index).
    Eval = 4,
    /// Random features and other fixed bases.
    Basis = 5,
    /// Action sampling of one environment (index = env index).
    Action = 6,
    /// A policy search's test directions (index 0).
    Direction = 7,
    /// Bootstrap resamples of experiment statistics (index = resample index).
    Bootstrap = 8,
    /// A hyperparameter sweep's draws (index = trial number).
    Sweep = 9,
    /// The seed of the envs that evaluate a policy during training (index 0).
    TrainingEval = 10,
}

/// xoshiro256++; normal deviates by Box–Muller (one per two uniforms, none cached, so a stream's
/// position is its whole state).
#[derive(Clone, Debug, PartialEq)]
pub struct Rng {
    s: [u64; 4],
}

impl Rng {
    /// The generator for stream `(seed, stream, index)`.
    pub fn new(seed: u64, stream: Stream, index: u64) -> Self {
        let mut sm = seed
            ^ (stream as u64).wrapping_mul(0xD1B5_4A32_D192_ED03)
            ^ index.wrapping_mul(0x8CB9_2BA7_2F3D_8DD7);
        // Mix twice so that nearby (seed, index) pairs start far apart.
        splitmix64(&mut sm);
        let s = [
            splitmix64(&mut sm),
            splitmix64(&mut sm),
            splitmix64(&mut sm),
            splitmix64(&mut sm),
        ];
        Rng { s }
    }

    /// Rebuilds a generator from [`Rng::state`].
    pub fn from_state(s: [u64; 4]) -> Self {
        Rng { s }
    }

    /// The full state, for checkpoints.
    pub fn state(&self) -> [u64; 4] {
        self.s
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        let s = &mut self.s;
        let result = s[0].wrapping_add(s[3]).rotate_left(23).wrapping_add(s[0]);
        let t = s[1] << 17;
        s[2] ^= s[0];
        s[3] ^= s[1];
        s[1] ^= s[2];
        s[0] ^= s[3];
        s[2] ^= t;
        s[3] = s[3].rotate_left(45);
        result
    }

    /// Uniform in [0, 1) with 53 random bits.
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [lo, hi).
    pub fn uniform_in(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    /// A standard normal deviate (Box–Muller; one deviate per call keeps the state self-contained).
    pub fn normal(&mut self) -> f64 {
        // 1 - uniform() is in (0, 1], so the log is finite.
        let u1 = 1.0 - self.uniform();
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// A uniform integer in [0, n), without modulo bias (Lemire's method).
    pub fn below(&mut self, n: u64) -> u64 {
        assert!(n > 0, "Rng::below needs n > 0");
        loop {
            let m = (self.next_u64() as u128) * (n as u128);
            let low = m as u64;
            if low >= n.wrapping_neg() % n {
                return (m >> 64) as u64;
            }
        }
    }

    /// Fisher–Yates shuffle.
    pub fn shuffle<T>(&mut self, xs: &mut [T]) {
        for i in (1..xs.len()).rev() {
            let j = self.below(i as u64 + 1) as usize;
            xs.swap(i, j);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_differ_and_repeat() {
        let a: Vec<u64> = (0..4)
            .map({
                let mut r = Rng::new(1, Stream::Env, 0);
                move |_| r.next_u64()
            })
            .collect();
        let mut b = Rng::new(1, Stream::Env, 0);
        let mut c = Rng::new(1, Stream::Env, 1);
        let mut d = Rng::new(1, Stream::Init, 0);
        for &x in &a {
            assert_eq!(x, b.next_u64());
        }
        assert_ne!(a[0], c.next_u64());
        assert_ne!(a[0], d.next_u64());
    }

    #[test]
    fn state_round_trip_continues_the_sequence() {
        let mut r = Rng::new(7, Stream::Shuffle, 3);
        r.next_u64();
        let mut copy = Rng::from_state(r.state());
        for _ in 0..10 {
            assert_eq!(r.next_u64(), copy.next_u64());
        }
    }

    #[test]
    fn uniform_and_normal_moments() {
        let mut r = Rng::new(42, Stream::Env, 0);
        let n = 200_000;
        let (mut su, mut sn, mut sn2) = (0.0, 0.0, 0.0);
        for _ in 0..n {
            let u = r.uniform();
            assert!((0.0..1.0).contains(&u));
            su += u;
            let z = r.normal();
            sn += z;
            sn2 += z * z;
        }
        let n = n as f64;
        // Standard errors: uniform mean 0.29/sqrt(n) = 6.5e-4, normal mean 2.2e-3, variance 3.2e-3.
        assert!((su / n - 0.5).abs() < 5.0 * 6.5e-4);
        assert!((sn / n).abs() < 5.0 * 2.3e-3);
        assert!((sn2 / n - 1.0).abs() < 5.0 * 3.2e-3);
    }

    #[test]
    fn shuffle_is_a_permutation() {
        let mut r = Rng::new(3, Stream::Shuffle, 0);
        let mut v: Vec<usize> = (0..100).collect();
        r.shuffle(&mut v);
        assert_ne!(v, (0..100).collect::<Vec<_>>());
        v.sort();
        assert_eq!(v, (0..100).collect::<Vec<_>>());
    }
}
