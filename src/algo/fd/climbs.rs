//! `[fd] warmup_climbs`: restarts of the warm-up (`docs/fd.md`, "Several warm-up climbs").
//!
//! A hill climb ends near the local optimum its random draws led it to, and a gait's climbs
//! part ways during the warm-up: how fast a climb is when the warm-up ends decides, more than
//! anything after, how fast the gait ends. So the warm-up can be split into M climbs, each
//! from the starting policy on its own stretch of the run's direction stream. Each climb takes
//! ⌊W/M⌋ env steps (W = `warmup_steps`) counted from its first iteration; the iteration that
//! starts after that judges it: its test policies are all the climb's θ itself, cut at the
//! warm-up horizon, and their mean score is the climb's. The next climb then starts from the
//! starting policy again; after the last, the best climb (the first of equals) continues at
//! the full horizon. So every climb gets the same budget, and the judging iterations come on
//! top of W.
//!
//! Only the policy's parameters restart: ARS V2's observation normaliser keeps learning
//! across the climbs.

use crate::checkpoint::{CheckpointError, Dim, Walk};

/// What the iteration that starts now does.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Phase {
    /// Climb `k` (from 0) takes a step at the warm-up horizon.
    Climb(usize),
    /// Climb `k` is over: score its θ.
    Judge(usize),
    /// All climbs are judged (or there is one climb): the run goes on at the full horizon.
    Continue,
}

/// The climbs' state between iterations.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Climbs {
    /// M.
    count: usize,
    /// W: the warm-up's env steps, shared by the climbs.
    warmup_steps: u64,
    /// θ₀, the policy every climb starts from (empty until the first proposal).
    start: Vec<f64>,
    /// Climbs judged so far.
    judged: usize,
    /// The env step at which the climb under way took its first iteration.
    started: Option<u64>,
    /// The best judged climb: its index, score and θ (empty before the first judgement).
    best: usize,
    best_score: f64,
    best_params: Vec<f64>,
}

impl Climbs {
    pub(crate) fn new(count: usize, warmup_steps: u64) -> Climbs {
        Climbs {
            count,
            warmup_steps,
            start: Vec::new(),
            judged: 0,
            started: None,
            best: 0,
            best_score: f64::NEG_INFINITY,
            best_params: Vec::new(),
        }
    }

    /// Whether there is a choice to make: more than one climb.
    fn restarts(&self) -> bool {
        self.count > 1
    }

    /// Each climb's env steps: ⌊W/M⌋.
    fn budget(&self) -> u64 {
        self.warmup_steps / self.count as u64
    }

    /// The phase of the iteration that starts after `env_steps` (the first iteration of a
    /// climb starts its budget). With one climb there is nothing to judge: the warm-up is
    /// [`Phase::Climb`]`(0)` while `env_steps < W`.
    pub(crate) fn begin(&mut self, env_steps: u64) -> Phase {
        if !self.restarts() {
            return if env_steps < self.warmup_steps {
                Phase::Climb(0)
            } else {
                Phase::Continue
            };
        }
        if self.judged == self.count {
            return Phase::Continue;
        }
        let started = *self.started.get_or_insert(env_steps);
        if env_steps - started >= self.budget() {
            Phase::Judge(self.judged)
        } else {
            Phase::Climb(self.judged)
        }
    }

    /// The climb whose θ the run holds, counted from 1 (the metrics' `climb` column): after
    /// the last judgement, the one that continues.
    pub(crate) fn number(&self, phase: Phase) -> usize {
        match phase {
            Phase::Climb(k) | Phase::Judge(k) => k + 1,
            Phase::Continue if self.restarts() => self.best + 1,
            Phase::Continue => 1,
        }
    }

    /// Notes the starting policy `theta` before the first step (once per run: a resumed run
    /// has it from its checkpoint).
    pub(crate) fn remember_start(&mut self, theta: &[f64]) {
        if self.restarts() && self.start.is_empty() {
            self.start = theta.to_vec();
        }
    }

    /// Records climb `k`'s `score`, and returns the θ the run goes on with: the start for the
    /// next climb, or the best climb's after the last.
    pub(crate) fn judge(&mut self, k: usize, theta: &[f64], score: f64) -> Vec<f64> {
        assert_eq!(k, self.judged, "climbs are judged in order");
        if score > self.best_score {
            self.best = k;
            self.best_score = score;
            self.best_params = theta.to_vec();
        }
        self.judged += 1;
        self.started = None;
        if self.judged < self.count {
            self.start.clone()
        } else {
            self.best_params.clone()
        }
    }

    /// Saves or loads the state of a run with restarts (a run with one climb has none), for a
    /// policy of `p` parameters.
    pub(crate) fn walk(&mut self, w: &mut Walk<'_>, p: usize) -> Result<(), CheckpointError> {
        if !self.restarts() {
            return Ok(());
        }
        let mut judged = self.judged as u64;
        let mut best = self.best as u64;
        // u64::MAX: the next climb has not started.
        let mut started = self.started.unwrap_or(u64::MAX);
        w.count("fd.climbs.judged", &mut judged)?;
        w.count("fd.climbs.started", &mut started)?;
        w.count("fd.climbs.best", &mut best)?;
        // −∞ (nothing judged yet) is not a finite number a checkpoint stores.
        let mut score = if self.judged == 0 {
            0.0
        } else {
            self.best_score
        };
        w.scalar("fd.climbs.best_score", &mut score)?;
        w.f64s("fd.climbs.start", &[Dim::Free], &mut self.start)?;
        w.f64s("fd.climbs.best_params", &[Dim::Free], &mut self.best_params)?;
        if w.is_loading() {
            if judged > self.count as u64 || (judged > 0 && best >= judged) {
                return Err(w.error(format!(
                    "fd.climbs: {judged} climbs judged, best {best}, in a run of {} climbs",
                    self.count
                )));
            }
            let best_len = if judged > 0 { p } else { 0 };
            if self.start.len() != p || self.best_params.len() != best_len {
                return Err(w.error(format!(
                    "fd.climbs: a start of {} and a best climb of {} parameters, for a policy of {p}",
                    self.start.len(),
                    self.best_params.len()
                )));
            }
            self.judged = judged as usize;
            self.best = best as usize;
            self.started = (started != u64::MAX).then_some(started);
            self.best_score = if judged == 0 {
                f64::NEG_INFINITY
            } else {
                score
            };
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Three climbs of a 3000-step warm-up take 1000 steps each from their first iteration;
    /// each is judged by the first iteration after that, the run then restarts from θ₀, and
    /// after the last judgement the best climb continues, also when it was not the last.
    #[test]
    fn climbs_restart_from_the_start_and_the_best_continues() {
        let mut c = Climbs::new(3, 3000);
        c.remember_start(&[0.0, 0.0]);
        assert_eq!(c.begin(0), Phase::Climb(0));
        assert_eq!(c.begin(999), Phase::Climb(0));
        assert_eq!(c.begin(1004), Phase::Judge(0));
        assert_eq!(c.judge(0, &[1.0, 1.0], 5.0), [0.0, 0.0]);
        // Climb 2 starts after the judgement and gets its whole budget.
        assert_eq!(c.begin(1100), Phase::Climb(1));
        assert_eq!(c.number(Phase::Climb(1)), 2);
        assert_eq!(c.begin(2099), Phase::Climb(1));
        assert_eq!(c.begin(2100), Phase::Judge(1));
        assert_eq!(c.judge(1, &[2.0, 2.0], 9.0), [0.0, 0.0]);
        assert_eq!(c.begin(2200), Phase::Climb(2));
        assert_eq!(c.begin(3300), Phase::Judge(2));
        assert_eq!(
            c.judge(2, &[3.0, 3.0], 7.0),
            [2.0, 2.0],
            "climb 2 scored best"
        );
        assert_eq!(c.begin(3400), Phase::Continue);
        assert_eq!(
            c.begin(1),
            Phase::Continue,
            "judged climbs are not run again"
        );
        assert_eq!(c.number(Phase::Continue), 2);
    }

    /// Equal scores keep the first climb, and the first start is the one kept.
    #[test]
    fn ties_keep_the_first_climb() {
        let mut c = Climbs::new(2, 10);
        c.remember_start(&[0.5]);
        c.remember_start(&[9.0]);
        assert_eq!(c.judge(0, &[1.0], 3.0), [0.5]);
        assert_eq!(c.judge(1, &[2.0], 3.0), [1.0]);
        assert_eq!(c.number(Phase::Continue), 1);
    }

    /// One climb is the plain warm-up: no judging, the switch at W.
    #[test]
    fn one_climb_is_the_plain_warm_up() {
        let mut c = Climbs::new(1, 3000);
        assert_eq!(c.begin(2999), Phase::Climb(0));
        assert_eq!(c.begin(3000), Phase::Continue);
        assert_eq!(c.number(Phase::Continue), 1);
        assert_eq!(Climbs::new(1, 0).begin(0), Phase::Continue);
    }

    /// Mid-run state saves and loads to the same state; a file whose counts or lengths do not
    /// fit the run is refused with the tensor's family named.
    #[test]
    fn the_state_walks_both_ways_and_bad_files_are_refused() {
        use crate::checkpoint::TensorBag;
        // The checkpoint tensors of `c`, for a policy of 2 parameters.
        let saved = |c: &mut Climbs| {
            let mut bag = TensorBag::new();
            c.walk(&mut Walk::saving(&mut bag), 2).unwrap();
            bag
        };
        let mut c = Climbs::new(3, 30);
        c.remember_start(&[1.0, 2.0]);
        c.begin(0);
        c.judge(0, &[3.0, 4.0], -2.5);
        c.begin(12);
        let bag = saved(&mut c);
        let mut d = Climbs::new(3, 30);
        let mut w = Walk::loading(&bag);
        d.walk(&mut w, 2).unwrap();
        w.finish("a test").unwrap();
        assert_eq!(c, d);
        // Before any judgement the best score is −∞ again after loading.
        let mut fresh = Climbs::new(3, 30);
        fresh.remember_start(&[1.0, 2.0]);
        let bag = saved(&mut fresh);
        let mut e = Climbs::new(3, 30);
        e.walk(&mut Walk::loading(&bag), 2).unwrap();
        assert_eq!(e, fresh);
        // A policy of another size, and more climbs judged than the run has.
        let bag = saved(&mut c);
        let err = Climbs::new(3, 30)
            .walk(&mut Walk::loading(&bag), 5)
            .unwrap_err();
        assert!(err.reason.contains("fd.climbs"), "{err}");
        let mut three = Climbs::new(3, 30);
        three.remember_start(&[0.0, 0.0]);
        for k in 0..3 {
            three.judge(k, &[1.0, 1.0], k as f64);
        }
        let bag = saved(&mut three);
        let err = Climbs::new(2, 30)
            .walk(&mut Walk::loading(&bag), 2)
            .unwrap_err();
        assert!(err.reason.contains("3 climbs judged"), "{err}");
    }
}
