//! The search, from the first batch to the last rung or generation.
//!
//! The search is replayed from the start every time the command runs: trial `i`'s values are a
//! function of the space, the sweep's seed and the objectives of the batches before it, and
//! a trial already trained to a rung's budget is read, not trained again. So a sweep stopped
//! by Ctrl-C or killed resumes by running the same command, and `--jobs` or `mpirun -np K`
//! change only how many trainings run at once, never a value, a decision or a result. Under
//! MPI every rank replays the same search and trains every K-th training of each stage; rank
//! 0 writes the sweep's own files. Population-based training's copies are the one thing a
//! replay cannot read back from the trials' files, so `sweep.json` records each generation's
//! once they are made, and a resumed sweep does not make them again.

use crate::sweep::population;
use crate::sweep::record::{PbtSettings, Record};
use crate::sweep::rungs;
use crate::sweep::space::SchedulerKind;
use crate::sweep::stage::Trainings;

/// Runs the sweep's search and returns its record, ranked; `sweep.json` (rank 0) is written
/// as each stage ends and once the search is done.
pub(crate) fn run(t: &Trainings) -> anyhow::Result<Record> {
    let sw = t.sweep;
    let s = &sw.space.settings;
    let root = t.team.is_root();
    let mut record = Record::new(&sw.name, s, sw.train_seeds.clone(), sw.budgets.clone());
    if s.scheduler == SchedulerKind::Pbt {
        record.pbt = Some(PbtSettings {
            generation_steps: sw.budgets[0],
            quantile: s.quantile,
            resample_probability: s.resample_probability,
        });
        population::generations(t, &mut record)?;
    } else {
        rungs::trials_and_rungs(t, &mut record)?;
    }
    record.status = "done";
    sw.save(&mut record, root)?;
    Ok(record)
}
