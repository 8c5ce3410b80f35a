//! Behaviour of the walker env and the pool against the real MuJoCo model.

use super::*;
use crate::mujoco::Model;

fn builtin() -> Model {
    load_model(&EnvSpec::default()).expect("built-in model loads")
}

#[test]
fn builtin_model_has_walker2d_sizes_and_finite_observation() {
    let m = builtin();
    assert_eq!((m.nq(), m.nv(), m.nu()), (9, 9, 6));
    assert_eq!(m.timestep(), 0.002);
    assert_eq!(m.integrator(), "RK4");
    let mut env = WalkerEnv::new(&m, &EnvSpec::default(), 0, 0).unwrap();
    let mut obs = vec![f64::NAN; env.obs_dim()];
    assert_eq!(obs.len(), 17);
    env.reset(&mut obs);
    assert!(obs.iter().all(|x| x.is_finite()));
    // Torso height starts at 1.25 within the reset noise.
    assert!((obs[0] - 1.25).abs() <= 0.005);
}

#[test]
fn zero_control_falls_and_terminates() {
    let m = builtin();
    let mut env = WalkerEnv::new(&m, &EnvSpec::default(), 1, 0).unwrap();
    let mut obs = vec![0.0; 17];
    env.reset(&mut obs);
    let zero = [0.0; 6];
    for t in 1..=1000 {
        let s = env.step(&zero, &mut obs, 0).unwrap();
        if s.outcome.done() {
            assert_eq!(s.outcome, Outcome::Terminated, "step {t}");
            assert!(!env.healthy());
            assert!(t < 1000);
            return;
        }
    }
    panic!("a walker with no control should fall within 1000 steps");
}

#[test]
fn step_limit_truncates_instead_of_terminating() {
    let m = builtin();
    // Never unhealthy: the only way out is the step limit.
    let spec = EnvSpec {
        max_episode_steps: 25,
        healthy_z_range: [-1e9, 1e9],
        healthy_angle_range: [-1e9, 1e9],
        ..EnvSpec::default()
    };
    let mut env = WalkerEnv::new(&m, &spec, 2, 0).unwrap();
    let mut obs = vec![0.0; 17];
    env.reset(&mut obs);
    for t in 1..=25 {
        let s = env.step(&[0.0; 6], &mut obs, 0).unwrap();
        let want = if t == 25 {
            Outcome::Truncated
        } else {
            Outcome::Running
        };
        assert_eq!(s.outcome, want, "step {t}");
    }
}

#[test]
fn reward_is_forward_velocity_plus_healthy_minus_control_cost() {
    let m = builtin();
    let spec = EnvSpec::default();
    let mut env = WalkerEnv::new(&m, &spec, 3, 0).unwrap();
    let mut obs = vec![0.0; 17];
    env.reset(&mut obs);
    let x0 = env.data().qpos()[0];
    // Out-of-range actions are clipped before the cost is computed: cost = 0.001 * 6 * 1.
    let s = env
        .step(&[2.0, -3.0, 1.0, 1.5, -1.0, 7.0], &mut obs, 0)
        .unwrap();
    assert!(env.data().ctrl().iter().all(|c| c.abs() == 1.0));
    let dx = env.data().qpos()[0] - x0;
    let want = dx / 0.008 + 1.0 - 0.006;
    assert!((s.reward - want).abs() < 1e-12, "{} vs {want}", s.reward);
}

#[test]
fn non_finite_action_is_an_error_and_leaves_the_state_alone() {
    let m = builtin();
    let mut env = WalkerEnv::new(&m, &EnvSpec::default(), 4, 0).unwrap();
    let mut obs = vec![0.0; 17];
    env.reset(&mut obs);
    let before = env.state();
    let err = env
        .step(&[0.0, f64::NAN, 0.0, 0.0, 0.0, 0.0], &mut obs, 7)
        .unwrap_err();
    assert!(
        matches!(
            err,
            EnvError::NonFiniteAction {
                env: 7,
                index: 1,
                ..
            }
        ),
        "{err}"
    );
    assert_eq!(env.state(), before);
}

#[test]
fn reset_noise_stays_within_its_bounds() {
    let m = builtin();
    let spec = EnvSpec {
        reset_noise_scale: 0.1,
        ..EnvSpec::default()
    };
    let mut env = WalkerEnv::new(&m, &spec, 5, 0).unwrap();
    let mut obs = vec![0.0; 17];
    let qpos0 = m.qpos0().to_vec();
    let mut widest = 0.0f64;
    for _ in 0..200 {
        env.reset(&mut obs);
        for (q, q0) in env.data().qpos().iter().zip(&qpos0) {
            let d = (q - q0).abs();
            assert!(d <= 0.1);
            widest = widest.max(d);
        }
        for v in env.data().qvel() {
            assert!(v.abs() <= 0.1);
            widest = widest.max(v.abs());
        }
    }
    // The noise really is there and spans most of its range.
    assert!(widest > 0.09, "widest deviation {widest}");
}

#[test]
fn charaja_preset_falls_at_fifty_degrees() {
    let m = builtin();
    let spec = EnvSpec::preset(Preset::Charaja);
    assert!((spec.healthy_angle_range[1] - 50f64.to_radians()).abs() < 1e-15);
    let mut env = WalkerEnv::new(&m, &spec, 6, 0).unwrap();
    let mut obs = vec![0.0; 17];
    for (angle, falls) in [(49.5f64, false), (50.5, true), (-50.5, true)] {
        env.reset(&mut obs);
        env.data_mut().qpos_mut()[2] = angle.to_radians();
        env.data_mut().qvel_mut().fill(0.0);
        let s = env.step(&[0.0; 6], &mut obs, 0).unwrap();
        assert_eq!(s.outcome == Outcome::Terminated, falls, "angle {angle}");
    }
    // v4 would call 50.5° healthy (its limit is 1 rad = 57.3°).
    let mut v4 = WalkerEnv::new(&m, &EnvSpec::default(), 6, 0).unwrap();
    v4.reset(&mut obs);
    v4.data_mut().qpos_mut()[2] = 50.5f64.to_radians();
    v4.data_mut().qvel_mut().fill(0.0);
    assert_eq!(
        v4.step(&[0.0; 6], &mut obs, 0).unwrap().outcome,
        Outcome::Running
    );
}

#[test]
fn injected_non_finite_velocity_ends_the_episode_as_diverged() {
    let m = builtin();
    let mut env = WalkerEnv::new(&m, &EnvSpec::default(), 8, 0).unwrap();
    let mut obs = vec![0.0; 17];
    env.reset(&mut obs);
    env.data_mut().qvel_mut()[3] = f64::NAN;
    let s = env.step(&[0.0; 6], &mut obs, 0).unwrap();
    assert_eq!(s.outcome, Outcome::Diverged);
    assert_eq!(s.reward, 0.0);
    assert!(obs.iter().all(|x| x.is_finite()));
}

#[test]
fn absurd_gear_diverges_and_the_pool_carries_on() {
    let xml = BUILTIN_MODEL_XML.replace("gear=\"100\"", "gear=\"1e30\"");
    let m = Model::from_xml_str(&xml, "absurd-gear.xml").unwrap();
    let spec = EnvSpec::default();
    std::thread::scope(|s| {
        let mut pool = EnvPool::new(s, &m, &spec, 3, 2, 9).unwrap();
        let mut actions = vec![0.0; 3 * 6];
        // Env 1 pushes with full force; envs 0 and 2 stay passive and healthy for a while.
        actions[6..12].fill(1.0);
        let b = pool.step(&actions).unwrap();
        assert_eq!(b.outcome[1], Outcome::Diverged);
        assert_eq!(b.outcome[0], Outcome::Running);
        assert_eq!(b.outcome[2], Outcome::Running);
        assert!(b.obs.iter().all(|x| x.is_finite()));
        for _ in 0..5 {
            pool.step(&[0.0; 18]).unwrap();
        }
        assert_eq!(pool.counters().diverged, 1);
        assert_eq!(pool.counters().steps, 18);
    });
}

#[test]
fn missing_and_malformed_models_return_mujoco_messages() {
    let missing = Model::from_file(std::path::Path::new("/nonexistent/walker.xml")).unwrap_err();
    assert!(
        missing.to_string().contains("/nonexistent/walker.xml"),
        "{missing}"
    );
    let bad = Model::from_xml_str("<mujoco><worldbody><body>", "broken.xml").unwrap_err();
    let text = bad.to_string();
    assert!(
        text.contains("broken.xml") && text.contains("XML"),
        "{text}"
    );
    let unknown = Model::from_xml_str(
        "<mujoco><actuator><motor joint=\"nope\"/></actuator></mujoco>",
        "unknown-joint.xml",
    )
    .unwrap_err();
    assert!(unknown.to_string().contains("nope"), "{unknown}");
    assert!(!std::path::Path::new("MUJOCO_LOG.TXT").exists());
}

fn rollout(threads: usize, envs: usize, steps: usize) -> (Vec<f64>, Vec<f64>, Vec<Outcome>) {
    rollout_resting(threads, envs, steps, usize::MAX)
}

/// [`rollout`], with [`EnvPool::rest`] after every `rest_every`-th step (checked to leave the
/// batch as it was).
fn rollout_resting(
    threads: usize,
    envs: usize,
    steps: usize,
    rest_every: usize,
) -> (Vec<f64>, Vec<f64>, Vec<Outcome>) {
    let m = builtin();
    let spec = EnvSpec {
        max_episode_steps: 40,
        ..EnvSpec::default()
    };
    std::thread::scope(|s| {
        let mut pool = EnvPool::new(s, &m, &spec, envs, threads, 11).unwrap();
        let mut rng = crate::rng::Rng::new(11, crate::rng::Stream::Action, 0);
        let (mut obs, mut rew, mut out) = (pool.batch().obs.clone(), vec![], vec![]);
        for t in 1..=steps {
            let a: Vec<f64> = (0..envs * 6).map(|_| rng.uniform_in(-1.5, 1.5)).collect();
            let b = pool.step(&a).unwrap().clone();
            if t % rest_every == 0 {
                let before = (b.obs.clone(), b.final_obs.clone(), b.reward.clone());
                pool.rest().unwrap();
                let after = pool.batch();
                assert_eq!(
                    before,
                    (
                        after.obs.clone(),
                        after.final_obs.clone(),
                        after.reward.clone()
                    )
                );
            }
            obs.extend_from_slice(&b.obs);
            obs.extend_from_slice(&b.final_obs);
            rew.extend_from_slice(&b.reward);
            out.extend_from_slice(&b.outcome);
        }
        (obs, rew, out)
    })
}

#[test]
fn same_seed_gives_identical_batches_for_1_2_and_4_threads() {
    let one = rollout(1, 5, 120);
    assert!(
        one.2.iter().any(|o| o.done()),
        "episodes should end within the test"
    );
    for t in [2, 4] {
        let other = rollout(t, 5, 120);
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&one.0), bits(&other.0), "{t} threads: observations");
        assert_eq!(bits(&one.1), bits(&other.1), "{t} threads: rewards");
        assert_eq!(one.2, other.2, "{t} threads: outcomes");
    }
}

/// Resting the workers between steps (as training does before each update) changes no bit.
#[test]
fn resting_the_workers_changes_nothing() {
    let plain = rollout(1, 5, 60);
    let resting = rollout_resting(2, 5, 60, 7);
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&plain.0), bits(&resting.0));
    assert_eq!(bits(&plain.1), bits(&resting.1));
    assert_eq!(plain.2, resting.2);
}

#[test]
fn pool_state_round_trip_continues_bit_for_bit() {
    let m = builtin();
    let spec = EnvSpec::default();
    std::thread::scope(|s| {
        let mut a = EnvPool::new(s, &m, &spec, 3, 2, 12).unwrap();
        let act: Vec<f64> = (0..18).map(|i| ((i * 7 % 11) as f64 / 5.5) - 1.0).collect();
        for _ in 0..10 {
            a.step(&act).unwrap();
        }
        let states = a.states().unwrap();
        let mut b = EnvPool::new(s, &m, &spec, 3, 1, 99).unwrap();
        b.restore(&states).unwrap();
        assert_eq!(a.batch().obs, b.batch().obs);
        for _ in 0..30 {
            let ra = a.step(&act).unwrap().clone();
            let rb = b.step(&act).unwrap().clone();
            assert_eq!(ra.obs, rb.obs);
            assert_eq!(ra.reward, rb.reward);
        }
    });
}

#[test]
fn mujoco_error_becomes_a_rust_error_not_an_exit() {
    // A stack far too small for one step makes mj_step call mju_error ("Stack overflow"),
    // whose default handler waits for Enter and calls exit(1).
    let xml = BUILTIN_MODEL_XML.replace(
        "<size njmax=\"100\" nconmax=\"25\"/>",
        "<size njmax=\"100\" nconmax=\"25\" nstack=\"600\"/>",
    );
    let m = Model::from_xml_str(&xml, "tiny-stack.xml").unwrap();
    let mut d = crate::mujoco::Data::new(&m).unwrap();
    d.qpos_mut()[1] = 0.3;
    let err = d.step(1).unwrap_err();
    assert!(err.to_string().contains("mj_step"), "{err}");
    // The simulation was reset, and the process and MuJoCo both carry on.
    assert_eq!(d.qpos()[1], m.qpos0()[1]);
    assert_eq!(d.time(), 0.0);
    let ok = builtin();
    let mut d2 = crate::mujoco::Data::new(&ok).unwrap();
    d2.step(3).unwrap();
    assert!(!std::path::Path::new("MUJOCO_LOG.TXT").exists());
}

#[test]
fn memory_per_env_is_under_one_megabyte() {
    let m = builtin();
    let d = crate::mujoco::Data::new(&m).unwrap();
    assert!(d.memory_bytes() < 1 << 20, "{} bytes", d.memory_bytes());
}
