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

use std::sync::mpsc::{sync_channel, Receiver, SyncSender, TryRecvError};

use crate::nn::clear_upper_simd_state;

/// How many times a receive polls before it parks the thread.
const SPIN_POLLS: usize = 20_000;

/// Receives from `rx`, spinning briefly before blocking. Panics if the sender is gone, which
/// only happens if the thread on the other side panicked (a bug, which its scope reports too).
pub fn receive<T>(rx: &Receiver<T>) -> T {
    receive_or_hang_up(rx).expect("worker thread stopped unexpectedly")
}

/// Like [`receive`], but `None` once the sender has hung up (its normal way to stop a worker).
pub fn receive_or_hang_up<T>(rx: &Receiver<T>) -> Option<T> {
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
pub fn join<A, B: Send>(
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

/// State that lives on a [`Lane`] and the two kinds of job it takes: questions, whose answers
/// the caller collects, and orders, which it does not wait for.
pub trait Worker: Send {
    type Question: Send;
    type Answer: Send;
    type Order: Send;
    /// Answers a question. The question is dropped before the answer reaches the caller, so a
    /// shared buffer passed in it (an `Arc`) is the caller's alone again once it has the answer.
    fn answer(&mut self, question: Self::Question) -> Self::Answer;
    fn obey(&mut self, order: Self::Order);
}

/// The caller's end of a second lane (see [`with_lane`]). Jobs run in the order they are given;
/// at most one question is open at a time.
pub struct Lane<W: Worker> {
    inner: Inner<W>,
}

enum Inner<W: Worker> {
    /// One thread: jobs run when they are given.
    Here {
        worker: W,
        answer: Option<W::Answer>,
    },
    /// Two threads: jobs go to the lane's thread.
    There {
        jobs: SyncSender<Job<W>>,
        answers: Receiver<W::Answer>,
        open: bool,
    },
}

enum Job<W: Worker> {
    Ask(W::Question),
    Tell(W::Order),
}

const LANE_GONE: &str = "the second lane stopped unexpectedly";

impl<W: Worker> Lane<W> {
    /// Starts answering `question`; collect the answer with [`Lane::answer`].
    pub fn ask(&mut self, question: W::Question) {
        match &mut self.inner {
            Inner::Here { worker, answer } => {
                assert!(answer.is_none(), "Lane::ask: a question is still open");
                *answer = Some(worker.answer(question));
            }
            Inner::There { jobs, open, .. } => {
                assert!(!*open, "Lane::ask: a question is still open");
                jobs.send(Job::Ask(question)).expect(LANE_GONE);
                *open = true;
            }
        }
    }

    /// Waits for the answer to the open question.
    pub fn answer(&mut self) -> W::Answer {
        match &mut self.inner {
            Inner::Here { answer, .. } => answer.take().expect("Lane::answer: nothing was asked"),
            Inner::There { answers, open, .. } => {
                assert!(*open, "Lane::answer: nothing was asked");
                *open = false;
                receive(answers)
            }
        }
    }

    /// Hands the lane `order`, after the jobs already given, without waiting for it.
    pub fn tell(&mut self, order: W::Order) {
        match &mut self.inner {
            Inner::Here { worker, .. } => worker.obey(order),
            Inner::There { jobs, .. } => jobs.send(Job::Tell(order)).expect(LANE_GONE),
        }
    }
}

/// Runs `body` with a second lane that holds `worker`: on a thread of its own for the whole call
/// when `two`, else on this one. The lane's thread stops when `body` returns (or panics).
pub fn with_lane<W: Worker, R>(two: bool, worker: W, body: impl FnOnce(&mut Lane<W>) -> R) -> R {
    if !two {
        let inner = Inner::Here {
            worker,
            answer: None,
        };
        return body(&mut Lane { inner });
    }
    std::thread::scope(|s| {
        // Room for an order and the next question, so giving jobs never waits in normal use.
        let (jobs, inbox) = sync_channel(2);
        let (outbox, answers) = sync_channel(1);
        s.spawn(move || serve(worker, inbox, outbox));
        let inner = Inner::There {
            jobs,
            answers,
            open: false,
        };
        // Dropping the lane at the end hangs up its channel, which stops the thread.
        body(&mut Lane { inner })
    })
}

/// The lane's thread: runs jobs in order until the caller hangs up.
fn serve<W: Worker>(mut worker: W, inbox: Receiver<Job<W>>, outbox: SyncSender<W::Answer>) {
    while let Some(job) = receive_or_hang_up(&inbox) {
        match job {
            Job::Ask(q) => {
                let a = worker.answer(q);
                if outbox.send(a).is_err() {
                    return;
                }
            }
            Job::Tell(o) => worker.obey(o),
        }
    }
    clear_upper_simd_state();
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    /// Keeps a running mix of its orders; answers with it plus the sum of the question's slice.
    struct Summer {
        total: f64,
    }

    impl Worker for Summer {
        type Question = Arc<Vec<f64>>;
        type Answer = f64;
        type Order = f64;
        fn answer(&mut self, q: Arc<Vec<f64>>) -> f64 {
            self.total + q.iter().sum::<f64>()
        }
        fn obey(&mut self, x: f64) {
            self.total = self.total * 0.5 + x;
        }
    }

    /// One lane or two: the same answers in the same order, and the shared buffer is the
    /// caller's again after each answer (`Arc::get_mut` succeeds), 1000 round trips.
    #[test]
    fn lane_gives_the_same_answers_on_one_thread_or_two() {
        let run = |two: bool| -> Vec<f64> {
            let mut buf = Arc::new(vec![0.0; 8]);
            with_lane(two, Summer { total: 0.0 }, |lane| {
                let mut out = Vec::new();
                for i in 0..1000 {
                    let b = Arc::get_mut(&mut buf).expect("the lane let go of the buffer");
                    b.iter_mut()
                        .enumerate()
                        .for_each(|(j, x)| *x = (i * j) as f64 / 7.0);
                    lane.ask(Arc::clone(&buf));
                    let here = 0.1 * i as f64;
                    let a = lane.answer();
                    lane.tell(a.sqrt() + here);
                    out.push(a);
                }
                out
            })
        };
        let (one, two) = (run(false), run(true));
        assert_eq!(one.len(), 1000);
        assert!(one
            .iter()
            .zip(&two)
            .all(|(a, b)| a.to_bits() == b.to_bits()));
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
            fn answer(&mut self, _: ()) {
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
    use crate::algo::ppo::Ppo;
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
    /// a KL target that stops it after its first epoch.
    #[test]
    fn ppo_update_gives_the_same_bits_on_one_thread_or_two() {
        let r = rollout(256, 8, 1);
        let mut rng = Rng::new(2, Stream::Init, 0);
        let (adv, ret): (Vec<f64>, Vec<f64>) =
            (0..r.len()).map(|_| (rng.normal(), rng.normal())).unzip();
        let run = |threads: usize| {
            let mut agent = Agent::new(&PolicyConfig::default(), Precision::F64, 17, 6, 0);
            let mut ppo = Ppo::new(&PpoConfig::default(), agent.params.len(), 1, threads);
            let first = ppo.update(&mut agent, &r, &adv, &ret, 3e-4, 64);
            ppo.cfg.target_kl = 1e-9;
            let second = ppo.update(&mut agent, &r, &adv, &ret, 2e-4, 64);
            assert_eq!(second.epochs, 1, "the KL target stops the second update");
            (format!("{first:?} {second:?}"), agent.params, ppo.adam)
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
            let (first, _) = nac.learn(&mut agent, &r, &r.rewards);
            let (second, _) = nac.learn(&mut agent, &r, &r.rewards);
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
