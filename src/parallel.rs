//! Every thread a learner uses, and the spinning hand-offs that the env pool shares.
//!
//! A learner's parallel work comes in two shapes, and each gives the same bits on one thread as
//! on two, because the work on either side is fixed and the caller combines the results in a
//! fixed order:
//!
//! - [`join`]: two independent closures side by side, e.g. NAC's halves of a batch-wide sum
//!   (added half 0 + half 1) or NAC-CG's value fit beside its policy step.
//! - [`with_lane`]: a second lane, one thread for a whole update that keeps a [`Worker`]'s state
//!   and takes its jobs in order, for exchanges too frequent for a thread each (PPO's value
//!   network: a gradient and an Adam step per minibatch, ~320 per update of ~18 ms). With one
//!   thread the same jobs run on the caller's, in the same order.
//!
//! Hand-offs spin before they park: waking a parked thread on a busy machine can take as long as
//! a physics step, and these come every few tens to hundreds of microseconds, so each receive
//! polls for a few tens of microseconds first and only then blocks.

use std::collections::VecDeque;
use std::sync::mpsc::{channel, Receiver, Sender, TryRecvError};

use crate::nn::clear_upper_simd_state;

/// How many times a receive polls before it parks the thread.
const SPIN_POLLS: usize = 20_000;

/// `threads` if given, else one per core of this machine.
pub(crate) fn threads_or_cores(threads: Option<usize>) -> usize {
    threads.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
}

/// Receives from `rx`, spinning briefly before blocking. Panics if the sender is gone, which
/// only happens if the thread on the other side panicked (a bug, which its scope reports too).
pub(crate) fn receive<T>(rx: &Receiver<T>) -> T {
    receive_or_hang_up(rx).expect("worker thread stopped unexpectedly")
}

/// Like [`receive`], but `None` once the sender has hung up (its normal way to stop a worker).
pub(crate) fn receive_or_hang_up<T>(rx: &Receiver<T>) -> Option<T> {
    for _ in 0..SPIN_POLLS {
        match rx.try_recv() {
            Ok(v) => return Some(v),
            Err(TryRecvError::Empty) => std::hint::spin_loop(),
            Err(TryRecvError::Disconnected) => return None,
        }
    }
    rx.recv().ok()
}

/// Runs `here` on this thread and `there` beside it on a scoped thread when `two`, else `here`
/// then `there`; returns both results. A panic on either side reaches the caller.
pub(crate) fn join<A, B: Send>(
    two: bool,
    here: impl FnOnce() -> A,
    there: impl FnOnce() -> B + Send,
) -> (A, B) {
    let there = || {
        let b = there();
        clear_upper_simd_state();
        b
    };
    if !two {
        let a = here();
        clear_upper_simd_state();
        return (a, there());
    }
    std::thread::scope(|s| {
        let handle = s.spawn(there);
        let a = here();
        clear_upper_simd_state();
        let b = handle
            .join()
            .unwrap_or_else(|panic| std::panic::resume_unwind(panic));
        (a, b)
    })
}

/// State that lives on a [`Lane`], and the two kinds of job it takes.
///
/// A question has a series of answers, and an order goes with each: the worker works out answer
/// `k + 1` only after obeying order `k`, so each answer may depend on every order before it. The
/// lane works out the next answer as soon as it can (after the question, after each order),
/// while the caller works on; the caller may give order `k` before or after it collects answer
/// `k`. Giving it before means the two sides of a step only ever wait for each other at one
/// point, where each has sent what the other needs: a thread that has to wait is one that a busy
/// machine can deschedule, and waking it costs more than the step.
pub(crate) trait Worker: Send {
    type Question: Send;
    type Answer: Send;
    type Order: Send;
    /// Takes a new question (the last one's answers are all given).
    fn ask(&mut self, question: Self::Question);
    /// The next answer to the question, `None` once there are no more. A worker should let go
    /// of anything it shares with the caller (an `Arc`) before it returns the last answer.
    fn answer(&mut self) -> Option<Self::Answer>;
    /// Obeys the order that goes with the last answer.
    fn obey(&mut self, order: Self::Order);
}

/// The caller's end of a second lane (see [`with_lane`]).
pub(crate) struct Lane<W: Worker> {
    inner: Inner<W>,
}

enum Inner<W: Worker> {
    /// One thread: the worker is here and works when it is given a job, as it would there.
    Here {
        worker: W,
        answers: VecDeque<W::Answer>,
    },
    /// Two threads: jobs go to the lane's thread, answers come back.
    There {
        jobs: Sender<Job<W>>,
        answers: Receiver<W::Answer>,
    },
}

enum Job<W: Worker> {
    Ask(W::Question),
    Tell(W::Order),
}

const LANE_GONE: &str = "the second lane stopped unexpectedly";

impl<W: Worker> Lane<W> {
    /// Hands the lane a new question.
    pub(crate) fn ask(&mut self, question: W::Question) {
        match &mut self.inner {
            Inner::Here { worker, answers } => {
                worker.ask(question);
                answers.extend(worker.answer());
            }
            Inner::There { jobs, .. } => jobs.send(Job::Ask(question)).expect(LANE_GONE),
        }
    }

    /// Waits for the next answer. Asking for one the question does not have panics on one
    /// thread and waits forever on two.
    pub(crate) fn answer(&mut self) -> W::Answer {
        match &mut self.inner {
            Inner::Here { answers, .. } => answers.pop_front().expect("Lane::answer: none left"),
            Inner::There { answers, .. } => receive(answers),
        }
    }

    /// Hands the lane the order that goes with its latest answer, without waiting for it.
    pub(crate) fn tell(&mut self, order: W::Order) {
        match &mut self.inner {
            Inner::Here { worker, answers } => {
                worker.obey(order);
                answers.extend(worker.answer());
            }
            Inner::There { jobs, .. } => jobs.send(Job::Tell(order)).expect(LANE_GONE),
        }
    }
}

/// Runs `body` with a second lane that holds `worker`: on a thread of its own for the whole call
/// when `two`, else on this one. The lane's thread has obeyed every order when this returns.
pub(crate) fn with_lane<W: Worker, R>(
    two: bool,
    worker: W,
    body: impl FnOnce(&mut Lane<W>) -> R,
) -> R {
    if !two {
        let answers = VecDeque::with_capacity(2);
        return body(&mut Lane {
            inner: Inner::Here { worker, answers },
        });
    }
    std::thread::scope(|s| {
        let (jobs, inbox) = channel();
        let (outbox, answers) = channel();
        s.spawn(move || serve(worker, inbox, outbox));
        // Dropping the lane at the end hangs up its channel, which stops the thread once it has
        // run every job; the scope waits for that.
        body(&mut Lane {
            inner: Inner::There { jobs, answers },
        })
    })
}

/// The lane's thread: after a question and after each order, works out the next answer (if
/// any) and sends it, until the caller hangs up (jobs sent before that still run).
fn serve<W: Worker>(mut worker: W, inbox: Receiver<Job<W>>, outbox: Sender<W::Answer>) {
    while let Some(job) = receive_or_hang_up(&inbox) {
        match job {
            Job::Ask(q) => worker.ask(q),
            Job::Tell(o) => worker.obey(o),
        }
        if let Some(a) = worker.answer() {
            if outbox.send(a).is_err() {
                return;
            }
        }
    }
    clear_upper_simd_state();
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    /// Walks the values of its question: answer `k` is a running mix of its orders plus value
    /// `k`; it lets go of the question before the last answer.
    struct Mixer<'a> {
        total: &'a mut f64,
        question: Option<Arc<Vec<f64>>>,
        next: usize,
    }

    impl Worker for Mixer<'_> {
        type Question = Arc<Vec<f64>>;
        type Answer = f64;
        type Order = f64;
        fn ask(&mut self, q: Arc<Vec<f64>>) {
            (self.question, self.next) = (Some(q), 0);
        }
        fn answer(&mut self) -> Option<f64> {
            let q = self.question.as_ref()?;
            let a = *self.total + q[self.next];
            self.next += 1;
            if self.next == q.len() {
                self.question = None;
            }
            Some(a)
        }
        fn obey(&mut self, x: f64) {
            *self.total = *self.total * 0.5 + x;
        }
    }

    /// One lane or two: the same answers in the same order, the same final state (the last
    /// order is obeyed before `with_lane` returns), and the shared question is the caller's
    /// again after its last answer (`Arc::get_mut` succeeds); 50 questions of 20 answers.
    #[test]
    fn lane_gives_the_same_answers_on_one_thread_or_two() {
        let run = |two: bool| -> (Vec<f64>, f64) {
            let mut buf = Arc::new(vec![0.0; 20]);
            let mut total = 0.0;
            let worker = Mixer {
                total: &mut total,
                question: None,
                next: 0,
            };
            let answers = with_lane(two, worker, |lane| {
                let mut out = Vec::new();
                for i in 0..50 {
                    let b = Arc::get_mut(&mut buf).expect("the lane let go of the question");
                    b.iter_mut()
                        .enumerate()
                        .for_each(|(j, x)| *x = (i * j) as f64 / 7.0);
                    lane.ask(Arc::clone(&buf));
                    for j in 0..20 {
                        // Orders that depend on the answer come after it; the others may not.
                        if j % 2 == 0 {
                            lane.tell(0.1 * (i + j) as f64);
                            out.push(lane.answer());
                        } else {
                            let a = lane.answer();
                            lane.tell(a.sqrt());
                            out.push(a);
                        }
                    }
                }
                out
            });
            (answers, total)
        };
        let ((one, t1), (two, t2)) = (run(false), run(true));
        assert_eq!(one.len(), 1000);
        assert!(one
            .iter()
            .zip(&two)
            .all(|(a, b)| a.to_bits() == b.to_bits()));
        assert_eq!(t1.to_bits(), t2.to_bits());
        assert!(t1 > 0.0);
    }

    #[test]
    fn join_returns_both_sides_in_order() {
        for two in [false, true] {
            let mut v = vec![1.0, 2.0, 3.0, 4.0];
            let (lo, hi) = v.split_at_mut(2);
            let (a, b) = join(
                two,
                || {
                    lo[0] += 10.0;
                    lo.iter().sum::<f64>()
                },
                || {
                    hi[1] += 20.0;
                    hi.iter().sum::<f64>()
                },
            );
            assert_eq!((a, b), (13.0, 27.0));
            assert_eq!(v, [11.0, 2.0, 3.0, 24.0]);
        }
    }

    #[test]
    #[should_panic(expected = "boom")]
    fn a_panic_on_the_other_thread_reaches_the_caller() {
        join(true, || 1, || -> i32 { panic!("boom") });
    }

    #[test]
    #[should_panic(expected = "stopped unexpectedly")]
    fn a_panic_on_the_lane_reaches_the_caller() {
        struct Bad;
        impl Worker for Bad {
            type Question = ();
            type Answer = ();
            type Order = ();
            fn ask(&mut self, _: ()) {}
            fn answer(&mut self) -> Option<()> {
                panic!("lane job failed");
            }
            fn obey(&mut self, _: ()) {}
        }
        with_lane(true, Bad, |lane| {
            lane.ask(());
            lane.answer();
        });
    }
}

/// The two users of this module, run with one thread and with two: parameters, Adam state and
/// every reported statistic must agree bit for bit.
#[cfg(test)]
mod learners {
    use crate::algo::agent::Agent;
    use crate::algo::agent::PolicyConfig;
    use crate::algo::nac::Nac;
    use crate::algo::ppo::{Batch, Ppo};
    use crate::algo::rollout::Rollout;
    use crate::algo::PpoConfig;
    use crate::config::{prepare, AlgoConfig, RunHome, Source, NAC_CONFIG};
    use crate::nn::Precision;
    use crate::rng::{Rng, Stream};

    fn bits(x: &[f64]) -> Vec<u64> {
        x.iter().map(|v| v.to_bits()).collect()
    }

    /// A synthetic `[T, N]` rollout with 17-dimensional observations and 6 actions.
    fn rollout(steps: usize, envs: usize, seed: u64) -> Rollout {
        let (od, ad, len) = (17, 6, steps * envs);
        let mut rng = Rng::new(seed, Stream::Init, 9);
        let mut normals = |k: usize| (0..k).map(|_| rng.normal()).collect::<Vec<f64>>();
        Rollout {
            steps,
            envs,
            obs: normals(len * od),
            actions: normals(len * ad),
            logp: normals(len).iter().map(|v| -8.0 + 0.1 * v).collect(),
            values: normals(len),
            next_values: normals(len),
            rewards: normals(len),
            terminated: (0..len).map(|k| k % 97 == 0).collect(),
            truncated: (0..len).map(|k| k % 89 == 0).collect(),
            ..Rollout::default()
        }
    }

    /// Two PPO updates of the default shape (2048 samples, minibatches of 64), the second with
    /// a KL target that stops it after its first epoch; each minibatch's gradient in one part,
    /// and in four (`[run] shards = 4`).
    #[test]
    fn ppo_update_gives_the_same_bits_on_one_thread_or_two() {
        use crate::sum::Split;
        let r = rollout(256, 8, 1);
        let mut rng = Rng::new(2, Stream::Init, 0);
        let (adv, ret): (Vec<f64>, Vec<f64>) =
            (0..r.len()).map(|_| (rng.normal(), rng.normal())).unzip();
        let run = |threads: usize, shards: usize| {
            let mut agent = Agent::new(&PolicyConfig::default(), Precision::F64, 17, 6, 0);
            let mut ppo = Ppo::new(&PpoConfig::default(), agent.params.len(), 1, threads);
            let split = Split::here(shards);
            let batch = Batch {
                rollout: &r,
                adv: &adv,
                ret: &ret,
            };
            let first = ppo.update(&mut agent, batch, 3e-4, 64, split);
            ppo.cfg.target_kl = 1e-9;
            let second = ppo.update(&mut agent, batch, 2e-4, 64, split);
            assert_eq!(second.epochs, 1.0, "the KL target stops the second update");
            (format!("{first:?} {second:?}"), agent.params, ppo.adam)
        };
        let mut last = None;
        for shards in [1, 4] {
            let (s1, p1, a1) = run(1, shards);
            let (s2, p2, a2) = run(2, shards);
            assert_eq!(s1, s2);
            assert_eq!(bits(&p1), bits(&p2));
            assert_eq!(
                (bits(&a1.m), bits(&a1.v), a1.t),
                (bits(&a2.m), bits(&a2.v), a2.t)
            );
            // The parts round otherwise than the whole: the shards change the bits.
            if let Some(p) = last.replace(p1.clone()) {
                assert_ne!(bits(&p), bits(&p1), "4 shards round like 1");
            }
        }
    }

    /// Two NAC-CG updates of configs/nac.toml on a 2048-sample batch: the value fit beside the
    /// policy step, or (one thread) after it.
    #[test]
    fn nac_cg_update_gives_the_same_bits_on_one_thread_or_two() {
        let text = NAC_CONFIG.replace("steps_per_env = 2048", "steps_per_env = 256");
        let source = Source::text(&text, "nac.toml");
        let (plan, _) = prepare(source.parse().unwrap(), &source, RunHome::Fresh).unwrap();
        let AlgoConfig::Nac(cfg) = &plan.config.algo else {
            panic!("nac.toml is NAC's")
        };
        let r = rollout(256, plan.config.run.envs, 3);
        let run = |threads: usize| {
            let mut agent = Agent::new(&plan.config.policy, plan.precision, 17, 6, 0);
            let setup = crate::algo::Setup {
                threads,
                ..plan.setup()
            };
            let mut nac = Nac::new(cfg, &setup);
            let (first, _) = nac.learn(&mut agent, &r, &r.rewards, crate::sum::Split::here(1));
            let (second, _) = nac.learn(&mut agent, &r, &r.rewards, crate::sum::Split::here(1));
            assert!(
                first.step_size > 0.0 && second.value_loss.is_finite(),
                "{first:?}"
            );
            (
                format!("{first:?} {second:?}"),
                agent.params,
                nac.value_adam,
            )
        };
        let (s1, p1, a1) = run(1);
        let (s2, p2, a2) = run(2);
        assert_eq!(s1, s2);
        assert_eq!(bits(&p1), bits(&p2));
        assert_eq!(
            (bits(&a1.m), bits(&a1.v), a1.t),
            (bits(&a2.m), bits(&a2.v), a2.t)
        );
    }
}
