//! One checkpoint's policy walking one episode, a step at a time, with the numbers the overlay
//! shows.
//!
//! Episode `e` is `walker eval`'s episode `e` for the same seed: the env is env `e` of an eval
//! pool (reset noise from `(seed, Env, e)`), actions are sampled from `(seed, Eval, e)` with
//! `--stochastic`, and the policy runs through the same batched forward pass. So the return a
//! video shows is the return eval prints.

use faer::MatRef;

use crate::algo::agent::ActScratch;
use crate::env::{EnvSpec, Outcome, WalkerEnv};
use crate::eval::LoadedPolicy;
use crate::mujoco::{Data, Model};
use crate::nn::gaussian;
use crate::rng::{Rng, Stream};

/// An episode in progress.
pub(crate) struct Episode<'m, 'p> {
    env: WalkerEnv<'m>,
    policy: &'p LoadedPolicy,
    rng: Rng,
    stochastic: bool,
    obs: Vec<f64>,
    norm: Vec<f64>,
    mean: Vec<f64>,
    value: Vec<f64>,
    action: Vec<f64>,
    scratch: ActScratch,
    dt: f64,
    steps: usize,
    ret: f64,
    speed: f64,
    end: Option<Outcome>,
}

impl<'m, 'p> Episode<'m, 'p> {
    /// Starts episode `episode` of `policy` on `model` with the checkpoint's env `spec`.
    pub(crate) fn new(
        model: &'m Model,
        spec: &EnvSpec,
        policy: &'p LoadedPolicy,
        seed: u64,
        episode: usize,
        stochastic: bool,
    ) -> anyhow::Result<Episode<'m, 'p>> {
        let mut env = WalkerEnv::new(model, spec, seed, episode)?;
        let (od, ad) = (env.obs_dim(), env.act_dim());
        if od != policy.agent.obs_dim() || ad != policy.agent.act_dim() {
            anyhow::bail!(
                "the policy takes {} observations and gives {} actions, the model needs {od} and {ad}",
                policy.agent.obs_dim(),
                policy.agent.act_dim()
            );
        }
        let mut obs = vec![0.0; od];
        env.reset(&mut obs);
        Ok(Episode {
            env,
            policy,
            rng: Rng::new(seed, Stream::Eval, episode as u64),
            stochastic,
            obs,
            norm: vec![0.0; od],
            mean: vec![0.0; ad],
            value: vec![0.0; 1],
            action: vec![0.0; ad],
            scratch: ActScratch::default(),
            dt: spec.frame_skip as f64 * model.timestep(),
            steps: 0,
            ret: 0.0,
            speed: 0.0,
            end: None,
        })
    }

    /// Takes one env step, unless the episode has already ended.
    pub(crate) fn step(&mut self) -> anyhow::Result<()> {
        if self.end.is_some() {
            return Ok(());
        }
        let p = self.policy;
        p.obs_norm.normalize(&self.obs, &mut self.norm);
        let m = MatRef::from_column_major_slice(&self.norm, self.norm.len(), 1);
        p.agent.act_batch(
            m,
            &[self.steps],
            &mut self.scratch,
            &mut self.mean,
            &mut self.value,
        );
        if self.stochastic {
            gaussian::sample(
                &self.mean,
                p.agent.log_std(),
                &mut self.rng,
                &mut self.action,
            );
        } else {
            self.action.copy_from_slice(&self.mean);
        }
        let x0 = self.env.data().qpos()[0];
        let step = self.env.step(&self.action, &mut self.obs, 0)?;
        self.speed = (self.env.data().qpos()[0] - x0) / self.dt;
        self.steps += 1;
        self.ret += step.reward;
        if step.outcome.done() {
            self.end = Some(step.outcome);
        }
        Ok(())
    }

    /// How the episode ended, if it has.
    pub(crate) fn end(&self) -> Option<Outcome> {
        self.end
    }
    /// Env steps taken.
    pub(crate) fn steps(&self) -> usize {
        self.steps
    }
    /// Sum of rewards so far.
    pub(crate) fn episode_return(&self) -> f64 {
        self.ret
    }
    /// Simulated seconds so far.
    pub(crate) fn time(&self) -> f64 {
        self.steps as f64 * self.dt
    }
    /// The simulation, for the camera.
    pub(crate) fn data(&self) -> &Data<'m> {
        self.env.data()
    }
    /// The simulation, for the renderer (which reads it through `mjData*`).
    pub(crate) fn data_mut(&mut self) -> &mut Data<'m> {
        self.env.data_mut()
    }

    /// What the overlay shows of this episode (see [`super::overlay::lay_out`]).
    pub(crate) fn status<'a>(
        &self,
        label: &'a str,
        episode: Option<(usize, usize)>,
    ) -> super::overlay::Status<'a> {
        let end = match self.end {
            Some(Outcome::Terminated) => " (fell)",
            Some(Outcome::Diverged) => " (diverged)",
            Some(Outcome::Truncated) => " (end)",
            Some(Outcome::Running) | None => "",
        };
        super::overlay::Status {
            label,
            steps: self.steps,
            end,
            time: self.time(),
            speed: self.speed,
            ret: self.ret,
            episode,
        }
    }
}
