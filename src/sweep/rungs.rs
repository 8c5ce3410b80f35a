//! Search without population: the trials proposed batch by batch (TPE's after its startup
//! trials, `batch` at a time), each trained to the first budget, then successive halving's
//! rungs, each training on the trials the rung before promotes.

use crate::sweep::halving;
use crate::sweep::record::{Record, Rung, Trial};
use crate::sweep::sampler::{self, Observation};
use crate::sweep::space::{Params, SamplerKind};
use crate::sweep::stage::Trainings;

/// The trials, batch by batch, then the rungs of halving (if any).
pub(crate) fn trials_and_rungs(t: &Trainings, record: &mut Record) -> anyhow::Result<()> {
    let sw = t.sweep;
    let root = t.team.is_root();
    let s = &sw.space.settings;
    let mut history: Vec<Observation> = Vec::new();
    // The batches of proposals: all at once, but TPE's startup trials, then `batch` at a time.
    let mut starts = vec![0];
    if s.sampler == SamplerKind::Tpe {
        let mut at = s.startup_trials.min(sw.trials);
        while at < sw.trials {
            starts.push(at);
            at += s.batch;
        }
    }
    starts.push(sw.trials);
    starts.dedup();
    for w in starts.windows(2) {
        let batch: Vec<(usize, Params)> = (w[0]..w[1])
            .map(|i| (i, sampler::propose(&sw.space, i, &history)))
            .collect();
        // Every training of the batch is planned before any trains: a bad combination stops
        // the sweep here, naming the trial and its values.
        let units = batch
            .iter()
            .flat_map(|(i, p)| sw.train_seeds.iter().map(move |&seed| (*i, p, seed)))
            .collect::<Vec<_>>();
        let scores = t.stage(&units, sw.budgets[0])?;
        for ((i, params), score) in batch.into_iter().zip(scores) {
            history.push((params.clone(), score.objective));
            record.trials.push(Trial {
                trial: i,
                dir: sw.trial_dir(i),
                params,
                scores: vec![score],
                schedule: Vec::new(),
            });
        }
        sw.save(record, root)?;
    }
    let mut alive: Vec<usize> = (0..sw.trials).collect();
    for k in 1..sw.budgets.len() {
        let scored: Vec<(usize, f64)> = alive
            .iter()
            .map(|&i| (i, record.trials[i].scores[k - 1].objective))
            .collect();
        let promoted = halving::promote(&scored, s.direction, s.reduction_factor);
        record.rungs.push(Rung {
            steps: sw.budgets[k - 1],
            trials: alive.clone(),
            promoted: promoted.clone(),
        });
        if root {
            errln!(
                "rung {} ({} steps): trial{} {} of {} go{} on to {} steps",
                k - 1,
                sw.budgets[k - 1],
                if promoted.len() == 1 { "" } else { "s" },
                list(&promoted),
                scored.len(),
                if promoted.len() == 1 { "es" } else { "" },
                sw.budgets[k]
            );
        }
        alive = promoted;
        let units: Vec<(usize, &Params, u64)> = alive
            .iter()
            .flat_map(|&i| {
                let p = &record.trials[i].params;
                sw.train_seeds.iter().map(move |&seed| (i, p, seed))
            })
            .collect();
        let scores = t.stage(&units, sw.budgets[k])?;
        for (&i, score) in alive.iter().zip(scores) {
            record.trials[i].scores.push(score);
        }
        sw.save(record, root)?;
    }
    record.rungs.push(Rung {
        steps: *sw.budgets.last().expect("one budget at least"),
        trials: alive,
        promoted: Vec::new(),
    });
    Ok(())
}

fn list(xs: &[usize]) -> String {
    xs.iter()
        .map(usize::to_string)
        .collect::<Vec<_>>()
        .join(", ")
}
