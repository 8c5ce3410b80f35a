//! Scripted gaits on the real simulation: a one-leg hopper and an alternating walker must be
//! classified as such, and the figures must match contacts counted by hand.

use super::*;
use crate::env::EnvSpec;
use crate::test_util::builtin_model;

/// `clip(kp (target − q) − kd q̇)` to the control range.
fn pd(q: f64, qd: f64, target: f64, kp: f64, kd: f64) -> f64 {
    (kp * (target - q) - kd * qd).clamp(-1.0, 1.0)
}

/// Raw observation layout of the built-in walker: `obs[k] = qpos[k + 1]`, `obs[8 + k] =
/// qvel[k]` (clipped). Joint `j` of the legs (0–2 right hip, knee, ankle; 3–5 left) is
/// `obs[2 + j]`, its speed `obs[11 + j]`.
fn q(obs: &[f64], j: usize) -> (f64, f64) {
    (obs[2 + j], obs[11 + j])
}

/// A Raibert-style hopper on the right leg. The left leg is held folded (hip −0.3, knee −2.2
/// rad, the ankle raising the toe: the foot well off the floor). While the right foot is down
/// the hip holds the torso's pitch, and the knee straightens against the fall and thrusts while
/// the body rises, pushing with the ankle; in the air the hip places the foot by the speed (and
/// its error from a target speed) and the knee bends to clear the floor. It drifts backwards at
/// about 0.4 m/s. The gains were found by a seeded random search on this model (every one of 60
/// starts hops for 250 steps); the earlier gains fell at the first landing, and a C loop over
/// MuJoCo 2.2.2 with them, from the same state, took the same steps to every printed digit.
fn hopper() -> Box<Act<'static>> {
    const PITCH_GAIN: f64 = 1.421;
    const PITCH: f64 = -0.054;
    const SPEED: f64 = 0.581;
    const SPEED_GAIN: f64 = 0.15;
    const THRUST: f64 = 0.627;
    const KNEE_STANCE: f64 = 0.0;
    const KNEE_FLIGHT: f64 = -0.383;
    const PUSH: f64 = 0.333;
    const ANKLE: f64 = -0.038;
    const LEFT_ANKLE: f64 = 0.363;
    Box::new(|obs: &[f64], _: usize, last: &Sample, a: &mut [f64]| {
        let (pitch, vx, vz) = (obs[1], obs[8], obs[9]);
        for (j, target) in [(3, -0.3), (4, -2.2), (5, LEFT_ANKLE)] {
            let (x, v) = q(obs, j);
            a[j] = pd(x, v, target, 2.0, 0.1);
        }
        let ((hip, hip_v), (knee, knee_v), (ankle, ankle_v)) = (q(obs, 0), q(obs, 1), q(obs, 2));
        if last.contact[0] {
            a[0] = (PITCH_GAIN * (PITCH - pitch)).clamp(-1.0, 1.0);
            if vz > 0.0 {
                a[1] = THRUST;
                a[2] = PUSH;
            } else {
                a[1] = pd(knee, knee_v, KNEE_STANCE, 3.0, 0.1);
                a[2] = pd(ankle, ankle_v, ANKLE, 2.0, 0.1);
            }
        } else {
            let ahead = SPEED_GAIN * (vx - SPEED) + 0.1 * vx;
            let target = pitch + (ahead / 0.95).clamp(-0.9, 0.9).asin();
            a[0] = pd(hip, hip_v, target.min(0.0), 3.0, 0.2);
            a[1] = pd(knee, knee_v, KNEE_FLIGHT, 3.0, 0.1);
            a[2] = pd(ankle, ankle_v, ANKLE, 2.0, 0.1);
        }
    })
}

/// An alternating walker: the policy search's periodic gait (`docs/fd.md` §3, `[policy] kind =
/// "gait"`), every joint tracking a sine around a shared frequency, the left leg half a cycle
/// behind the right, with the hips leaning with the torso. Per leg (hip, knee, ankle):
/// amplitude, phase and offset; then frequency (cycles per 100 steps) and torso gain. Found by
/// a random search on this model, from the gait's starting point, for alternating touchdowns.
fn walker() -> Box<Act<'static>> {
    const PER_LEG: [(f64, f64, f64); 3] = [
        (0.335, 0.29, 0.0),
        (0.421, 0.72, -0.017),
        (0.156, -1.443, 0.086),
    ];
    const FREQUENCY: f64 = 1.364;
    const TORSO_GAIN: f64 = 1.192;
    let mut layout = crate::nn::ParamLayout::new();
    let gait = crate::algo::gait::Gait::new(6, &mut layout);
    // The layout is amplitude [6], phase [6], offset [6], frequency, torso gain.
    assert_eq!(layout.len(), 20);
    let mut params = layout.zeros();
    for j in 0..6 {
        let (amplitude, phase, offset) = PER_LEG[j % 3];
        params[j] = amplitude;
        params[6 + j] = phase + (j / 3) as f64 * std::f64::consts::PI;
        params[12 + j] = offset;
    }
    params[18] = FREQUENCY;
    params[19] = TORSO_GAIN;
    Box::new(move |obs: &[f64], step: usize, _: &Sample, a: &mut [f64]| {
        gait.act(&params, obs, step, a);
    })
}

/// Walker2d's task, cut at `steps` env steps.
fn spec(steps: usize) -> EnvSpec {
    EnvSpec {
        max_episode_steps: steps,
        ..EnvSpec::default()
    }
}

fn figures_of(
    actor: fn() -> Box<Act<'static>>,
    steps: usize,
    episodes: usize,
    threads: usize,
) -> (Figures, Vec<(Tally, f64, usize)>) {
    let m = builtin_model();
    let legs = Legs::of(&m, "built-in").unwrap();
    let per = run_episodes(&m, &spec(steps), &legs, 0, episodes, threads, &actor).unwrap();
    let mut t = Tally::default();
    for (e, _, _) in &per {
        t.merge(e);
    }
    (t.figures(), per)
}

#[test]
fn scripted_one_leg_hopper_is_a_one_leg_hop() {
    let (f, per) = figures_of(hopper, 250, 3, 2);
    // Every episode hops to its step limit.
    assert!(per.iter().all(|e| e.2 == 250), "{per:?}");
    let class = GaitClass::of(&f);
    assert_eq!(class, GaitClass::OneLegHop, "{f:#?}");
    let [right, left] = &f.feet;
    assert!(left.weight_share.unwrap() < 0.02, "{f:#?}");
    assert!(right.touchdowns_per_episode >= 4.0, "{f:#?}");
    assert!(f.flight >= 0.05 && f.speed.abs() >= 0.1, "{f:#?}");
    assert!(f.phase_lag.is_none(), "{f:#?}");
    assert!(f.symmetry.stance_seconds.unwrap() > 1.9, "{f:#?}");
}

#[test]
fn scripted_alternating_walker_alternates() {
    let (f, _) = figures_of(walker, 400, 3, 2);
    let class = GaitClass::of(&f);
    assert!(
        matches!(class, GaitClass::Walk | GaitClass::Run),
        "{class:?}: {f:#?}"
    );
    let lag = f.phase_lag.as_ref().unwrap();
    assert!((lag.mean - 0.5).abs() < 0.15, "{f:#?}");
    for foot in &f.feet {
        assert!(foot.weight_share.unwrap() > 0.25, "{f:#?}");
        assert!(foot.touchdowns_per_episode >= 4.0, "{f:#?}");
    }
    assert!(f.symmetry.stance_seconds.unwrap() < 0.5, "{f:#?}");
}

/// The same episodes on 1 and 3 threads give the same sums, bit for bit.
#[test]
fn figures_do_not_depend_on_the_threads() {
    let (a, pa) = figures_of(hopper, 60, 4, 1);
    let (b, pb) = figures_of(hopper, 60, 4, 3);
    assert_eq!(pa, pb);
    assert_eq!(a, b);
}

/// A short episode of the walker, recorded by `trace::record`, against the same episode
/// stepped here and its contacts read from MuJoCo's contact list by this test's own loop: the
/// contact fractions, touchdown counts, double support and flight match a count by hand (with
/// bounces of 1 or 2 samples filled in by hand too).
#[test]
fn figures_match_contacts_counted_by_hand() {
    let m = builtin_model();
    let legs = Legs::of(&m, "built-in").unwrap();
    let sp = spec(250);
    let mut env = WalkerEnv::new(&m, &sp, 0, 0).unwrap();
    let mut act = walker();
    let t = trace::record(&mut env, &legs, &mut *act).unwrap();
    // Again, by hand.
    let feet = [
        m.geom_id("foot_geom").unwrap(),
        m.geom_id("foot_left_geom").unwrap(),
    ];
    let floor = m.geom_id("floor").unwrap();
    let mut env = WalkerEnv::new(&m, &sp, 0, 0).unwrap();
    let mut act = walker();
    let mut obs = vec![0.0; env.obs_dim()];
    let mut action = vec![0.0; env.act_dim()];
    env.reset(&mut obs);
    let mut down: Vec<[bool; 2]> = Vec::new();
    let mut last = Sample::default();
    for step in 0.. {
        act(&obs, step, &last, &mut action);
        let s = env.step(&action, &mut obs, 0).unwrap();
        let contacts = env.data().contacts();
        let mut now = [false; 2];
        for (leg, &foot) in feet.iter().enumerate() {
            now[leg] = contacts.iter().any(|c| c.pairs(foot, floor));
        }
        down.push(now);
        last.contact = now;
        if s.outcome.done() {
            break;
        }
    }
    assert_eq!(down.len(), t.samples.len());
    let traced: Vec<[bool; 2]> = t.samples.iter().map(|s| s.contact).collect();
    assert_eq!(traced, down);
    // Fill in bounces by hand: a gap of 1 or 2 samples (8 ms each) between contacts.
    assert_eq!(t.dt, 0.008);
    for leg in 0..2 {
        let mut i = 1;
        while i < down.len() {
            if !down[i][leg] && down[i - 1][leg] {
                let mut j = i;
                while j < down.len() && !down[j][leg] {
                    j += 1;
                }
                if j < down.len() && j - i <= 2 {
                    for d in &mut down[i..j] {
                        d[leg] = true;
                    }
                }
                i = j;
            } else {
                i += 1;
            }
        }
    }
    let f = Tally::of(&t).figures();
    let n = down.len() as f64;
    for leg in 0..2 {
        let mut touchdowns = 0;
        for i in 1..down.len() {
            if down[i][leg] && !down[i - 1][leg] {
                touchdowns += 1;
            }
        }
        let frac = down.iter().filter(|d| d[leg]).count() as f64 / n;
        assert!(touchdowns >= 2, "leg {leg}: {touchdowns} touchdowns");
        assert_eq!(f.feet[leg].touchdowns_per_episode, touchdowns as f64);
        assert_eq!(f.feet[leg].contact_fraction, frac);
    }
    let both = down.iter().filter(|d| d[0] && d[1]).count() as f64 / n;
    assert_eq!(f.double_support, both);
    // Flight also needs nothing else on the floor; this walker stays on its feet.
    assert_eq!(f.other_contact, 0.0);
    let none = down.iter().filter(|d| !d[0] && !d[1]).count() as f64 / n;
    assert_eq!(f.flight, none);
}
