//! What one env step shows of the gait: which feet touch the floor and how hard, whether
//! anything else of the walker does, where the root is and the legs' joint angles
//! (`docs/gait.md` §1).

use crate::env::{EnvError, Outcome, WalkerEnv};
use crate::mujoco::{Data, Model};

/// Per leg arrays are `[right, left]`. Per leg, the hip, knee and ankle, in the order of [`Legs::joints`].
pub(crate) const JOINTS: [&str; 3] = ["hip", "knee", "ankle"];

/// Where a planar walker's legs are in its model: each foot's geom and each leg's three hinges'
/// `qpos` addresses, found by Walker2d's names.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) struct Legs {
    /// `[right, left]` foot geoms.
    pub feet: [usize; 2],
    /// `[right, left]` × (hip, knee, ankle) `qpos` addresses.
    pub joints: [[usize; 3]; 2],
}

/// Walker2d's names: the right leg's parts are unsuffixed, the left's end in `_left`.
const FOOT_GEOMS: [&str; 2] = ["foot_geom", "foot_left_geom"];
const JOINT_NAMES: [[&str; 3]; 2] = [
    ["thigh_joint", "leg_joint", "foot_joint"],
    ["thigh_left_joint", "leg_left_joint", "foot_left_joint"],
];

impl Legs {
    /// Finds the feet and leg joints in `model` (`name` for messages).
    pub(crate) fn of(model: &Model, name: &str) -> Result<Legs, String> {
        let missing = |what: &str, n: &str| {
            format!(
                "model {name} has no {what} named {n:?}; `walker gait` measures a walker with \
                 Walker2d's legs (models/walker2d.xml: geoms foot_geom and foot_left_geom, \
                 joints thigh_joint, leg_joint, foot_joint and their _left twins)"
            )
        };
        let mut feet = [0; 2];
        for (f, n) in feet.iter_mut().zip(FOOT_GEOMS) {
            *f = model.geom_id(n).ok_or_else(|| missing("geom", n))?;
        }
        let all = model.joints();
        let mut joints = [[0; 3]; 2];
        for (leg, names) in joints.iter_mut().zip(JOINT_NAMES) {
            for (q, n) in leg.iter_mut().zip(names) {
                *q = all
                    .iter()
                    .find(|(jn, _, _)| jn == n)
                    .map(|j| j.1)
                    .ok_or_else(|| missing("joint", n))?;
            }
        }
        Ok(Legs { feet, joints })
    }

    /// What the simulation shows now: contacts as MuJoCo last computed them.
    pub(crate) fn sample(&self, data: &Data<'_>) -> Sample {
        let m = data.model();
        let mut s = Sample {
            x: data.qpos()[0],
            ..Sample::default()
        };
        for c in data.contacts() {
            // Only contacts with the world body's geoms (the floor) count as ground contact.
            let ground = |g: usize| m.geom_body(g) == 0;
            let mut foot = false;
            for (leg, &f) in self.feet.iter().enumerate() {
                if let Some(other) = c.other(f) {
                    if ground(other) {
                        s.contact[leg] = true;
                        s.force[leg] += c.normal_force.max(0.0);
                        foot = true;
                    }
                }
            }
            if !foot && (ground(c.geom1) != ground(c.geom2)) {
                s.other = true;
            }
        }
        for (leg, addrs) in self.joints.iter().enumerate() {
            for (k, &a) in addrs.iter().enumerate() {
                s.angles[leg][k] = data.qpos()[a];
            }
        }
        s
    }
}

/// One env step's view of the gait, `[right, left]` per leg.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(crate) struct Sample {
    /// The foot's geom touches the floor.
    pub contact: [bool; 2],
    /// The normal force between foot and floor, newtons (0 when not in contact).
    pub force: [f64; 2],
    /// Some other part of the walker (shin, thigh, torso) touches the floor.
    pub other: bool,
    /// The root's x (forward) position, metres.
    pub x: f64,
    /// Hip, knee and ankle angles, radians.
    pub angles: [[f64; 3]; 2],
}

/// How an episode ended, for the gait's purposes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub(crate) enum End {
    /// It ran to its step limit.
    Limit,
    /// The walker fell (terminated) or the simulation failed (diverged).
    Fell,
}

/// One episode: a sample after each env step, `dt` seconds apart, and the root's x at reset.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Trace {
    pub dt: f64,
    pub x0: f64,
    pub samples: Vec<Sample>,
    pub end: End,
    /// The sum of the env's rewards.
    pub ret: f64,
}

/// What `record` asks for each action: `(obs, step, last sample, action out)`.
pub(crate) type Act<'a> = dyn FnMut(&[f64], usize, &Sample, &mut [f64]) + 'a;

/// Runs one episode of `env` from a fresh reset, asking `act(obs, step, last, action)` for each
/// action (`last`: the previous step's sample, a default one before the first), and samples
/// the state after every env step. The step a simulation diverges on is not sampled: MuJoCo
/// reset the state behind it.
pub(crate) fn record(
    env: &mut WalkerEnv<'_>,
    legs: &Legs,
    act: &mut Act<'_>,
) -> Result<Trace, EnvError> {
    let mut obs = vec![0.0; env.obs_dim()];
    let mut action = vec![0.0; env.act_dim()];
    env.reset(&mut obs);
    let x0 = env.data().qpos()[0];
    let mut samples = Vec::new();
    let mut last = Sample::default();
    let mut step = 0;
    let end = loop {
        act(&obs, step, &last, &mut action);
        let s = env.step(&action, &mut obs, 0)?;
        step += 1;
        if s.outcome == Outcome::Diverged {
            break End::Fell;
        }
        // Contacts and forces as the step's last evaluation left them (RK4's last stage, an
        // estimate of the step's end). Reading them changes nothing, so the episode is the one
        // `walker eval` runs, bit for bit; an extra mj_forward would not be (it moves the
        // solver's warm start).
        last = legs.sample(env.data());
        samples.push(last);
        match s.outcome {
            Outcome::Running => {}
            Outcome::Truncated => break End::Limit,
            Outcome::Terminated | Outcome::Diverged => break End::Fell,
        }
    };
    Ok(Trace {
        dt: env.control_dt(),
        x0,
        samples,
        end,
        ret: env.episode_return(),
    })
}
