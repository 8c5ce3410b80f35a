//! Population-based training's loop (docs/sweep.md §7): the population trains generation by
//! generation, and at each generation's end the copies [`pbt::exploit_explore`] decides are
//! made, once: `sweep.json` records them, and a resumed sweep reads them back.

use std::path::Path;

use anyhow::Context;

use crate::error::UsageError;
use crate::sweep::jobs;
use crate::sweep::pbt;
use crate::sweep::record::{Generation, Record, Segment, Trial};
use crate::sweep::sampler;
use crate::sweep::setup::Sweep;
use crate::sweep::space::Params;
use crate::sweep::stage::Trainings;

/// Population-based training (docs/sweep.md §7): the population trains to each generation's
/// end; there the bottom quantile copies the top's checkpoints and explores
/// ([`pbt::exploit_explore`]), and every member trains on by `train --resume` with its
/// values set. A generation an earlier run of the command recorded in `sweep.json` had its
/// copies made: the replay checks that it decides the same, and does not copy again.
pub(crate) fn generations(t: &Trainings, record: &mut Record) -> anyhow::Result<()> {
    let (sw, team) = (t.sweep, t.team);
    let root = team.is_root();
    let path = sw.dir.join("sweep.json");
    let before = recorded_generations(&path)?;
    let mut params: Vec<Params> = (0..sw.trials)
        .map(|i| sampler::propose(&sw.space, i, &[]))
        .collect();
    record.trials = params
        .iter()
        .enumerate()
        .map(|(i, p)| Trial {
            trial: i,
            dir: sw.trial_dir(i),
            params: p.clone(),
            scores: Vec::new(),
            schedule: vec![Segment {
                steps: 0,
                copied: None,
                params: p.clone(),
            }],
        })
        .collect();
    for (g, &budget) in sw.budgets.iter().enumerate() {
        let units: Vec<(usize, &Params, u64)> = params
            .iter()
            .enumerate()
            .flat_map(|(i, p)| sw.train_seeds.iter().map(move |&seed| (i, p, seed)))
            .collect();
        let scores = t.stage(&units, budget)?;
        let objectives: Vec<f64> = scores.iter().map(|sc| sc.objective).collect();
        for (t, score) in record.trials.iter_mut().zip(scores) {
            t.scores.push(score);
        }
        if g + 1 == sw.budgets.len() {
            break;
        }
        let (ranking, exploits) = pbt::exploit_explore(&sw.space, g, &objectives, &params);
        let generation = Generation {
            generation: g,
            steps: budget,
            ranking,
            exploits,
        };
        match before.get(g) {
            Some(made) if *made == generation => {}
            Some(_) => {
                return Err(UsageError(format!(
                    "{} records other copies at generation {g} than its trials' metrics give \
                     now: the trials' files were changed since; start the sweep afresh with \
                     another --name",
                    path.display()
                ))
                .into())
            }
            None if root => copy(sw, &generation)?,
            None => {}
        }
        for m in &generation.exploits {
            params[m.member] = m.params.clone();
            let t = &mut record.trials[m.member];
            t.params = m.params.clone();
            t.schedule.push(Segment {
                steps: budget,
                copied: Some(m.from),
                params: m.params.clone(),
            });
        }
        if root {
            for m in &generation.exploits {
                let values: Vec<String> = m
                    .params
                    .iter()
                    .map(|(k, v)| format!("{k} = {}", crate::sweep::record::value_text(v)))
                    .collect();
                errln!(
                    "generation {g} ({budget} steps): trial {} copies trial {}, then {}",
                    m.member,
                    m.from,
                    values.join(", ")
                );
            }
        }
        record.generations.push(generation);
        sw.save(record, root)?;
        // Every rank trains on only once rank 0 has made the copies.
        team.wait_for_all();
    }
    Ok(())
}

/// The generations an earlier run of the sweep recorded in `path` (none if it has no file).
fn recorded_generations(path: &Path) -> anyhow::Result<Vec<Generation>> {
    let Ok(text) = std::fs::read_to_string(path) else {
        return Ok(Vec::new());
    };
    let bad = |why: String| {
        UsageError(format!(
            "{} cannot be read back ({why}); it records which copies population-based \
             training made, so the sweep cannot resume without it: start it afresh with \
             another --name",
            path.display()
        ))
    };
    let v: serde_json::Value = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
    match v.get("generations") {
        None => Ok(Vec::new()),
        Some(g) => serde_json::from_value(g.clone()).map_err(|e| bad(e.to_string()).into()),
    }
}

/// Makes a generation's copies (rank 0): each copying member's run (each of its seeds) gets
/// the copied member's checkpoint at the generation's end, byte for byte, as its
/// `final.safetensors`, which becomes its latest. The copied members have not trained on
/// yet, so making the copies again after a kill makes the same bytes.
fn copy(sw: &Sweep, generation: &Generation) -> anyhow::Result<()> {
    for m in &generation.exploits {
        for &seed in &sw.train_seeds {
            let (from, to) = (sw.unit_dir(m.from, seed), sw.unit_dir(m.member, seed));
            let (steps, src) = jobs::latest(&from)?
                .with_context(|| format!("{} holds no checkpoint to copy", from.display()))?;
            if steps != generation.steps {
                anyhow::bail!(
                    "{} is at {steps} env steps, not at generation {}'s end ({} steps)",
                    src.display(),
                    generation.generation,
                    generation.steps
                );
            }
            let bytes =
                std::fs::read(&src).with_context(|| format!("cannot read {}", src.display()))?;
            let dst = crate::train::checkpoint_dir(&to).join("final.safetensors");
            crate::checkpoint::write_atomic(&dst, &bytes)
                .with_context(|| format!("cannot write {}", dst.display()))?;
            match jobs::latest(&to)? {
                Some((s, p)) if s == steps && p == dst => {}
                other => anyhow::bail!(
                    "{}'s latest checkpoint is {other:?}, not the copy {}",
                    to.display(),
                    dst.display()
                ),
            }
        }
    }
    Ok(())
}
