//! The wire between ranks: nothing for one process, MPI (rsmpi) with the `mpi` feature. The
//! only collective walker needs is an all-gather of bytes in rank order; everything else is
//! built on it in [`super`].

/// How many ranks the launcher started, from the variables `mpirun` (Open MPI, MPICH's Hydra)
/// and Slurm's `srun` (PMI/PMIx) set; `None` when no launcher did.
pub(super) fn launched_size() -> Option<usize> {
    launched_size_in(|name| std::env::var(name).ok())
}

/// The job size that the launcher variables `var` gives, if a launcher started this process
/// as one of a job's ranks. Only variables set per rank count: Open MPI's
/// `OMPI_COMM_WORLD_SIZE`, PMI's and PMIx's sizes, and Slurm's `SLURM_STEP_NUM_TASKS`, which
/// `srun` sets for the tasks of a job step. `SLURM_NTASKS` does not count: every shell of an
/// `sbatch -n 4` or `salloc -n 4` allocation has it, so a plain `walker train` typed there is
/// one process, not one of four.
fn launched_size_in(var: impl Fn(&str) -> Option<String>) -> Option<usize> {
    [
        "OMPI_COMM_WORLD_SIZE",
        "PMI_SIZE",
        "PMIX_SIZE",
        "SLURM_STEP_NUM_TASKS",
    ]
    .iter()
    .find_map(|v| var(v)?.trim().parse().ok())
}

pub(super) enum Link {
    Solo,
    #[cfg(feature = "mpi")]
    Mpi {
        world: mpi::topology::SimpleCommunicator,
        /// Finalises MPI when the team is dropped.
        _universe: mpi::environment::Universe,
    },
}

impl Link {
    /// Joins the job the launcher started (`launched` ranks, if it said).
    #[cfg(feature = "mpi")]
    pub(super) fn connect(_launched: usize) -> anyhow::Result<Link> {
        use mpi::traits::Communicator;
        // Only the main thread talks MPI; the env pool's threads never do.
        let (universe, _) = mpi::initialize_with_threading(mpi::Threading::Funneled)
            .ok_or_else(|| anyhow::anyhow!("MPI was already initialised in this process"))?;
        let world = universe.world();
        if world.size() == 1 {
            return Ok(Link::Solo);
        }
        Ok(Link::Mpi {
            world,
            _universe: universe,
        })
    }

    #[cfg(not(feature = "mpi"))]
    pub(super) fn connect(launched: usize) -> anyhow::Result<Link> {
        Err(crate::error::UsageError(format!(
            "this process is one of {} ranks of an MPI job, but this walker was built without \
             MPI: rebuild it with `cargo build --release --features mpi` (needs \
             libopenmpi-dev), or run it without mpirun",
            launched
        ))
        .into())
    }

    /// (rank, size, host name).
    pub(super) fn place(&self) -> (usize, usize, String) {
        match self {
            Link::Solo => (0, 1, host_name()),
            #[cfg(feature = "mpi")]
            Link::Mpi { world, .. } => {
                use mpi::traits::Communicator;
                let host = mpi::environment::processor_name().unwrap_or_else(|_| host_name());
                (world.rank() as usize, world.size() as usize, host)
            }
        }
    }

    pub(super) fn all_gather(&self, mine: &[u8]) -> Vec<Vec<u8>> {
        match self {
            Link::Solo => vec![mine.to_vec()],
            #[cfg(feature = "mpi")]
            Link::Mpi { world, .. } => {
                use mpi::traits::{Communicator, CommunicatorCollectives};
                let k = world.size() as usize;
                let len = mpi::Count::try_from(mine.len())
                    .expect("a message between ranks is over 2 GiB");
                let mut counts = vec![0 as mpi::Count; k];
                world.all_gather_into(&len, &mut counts[..]);
                let buf = gather_varcount(world, mine, &counts);
                let displs = displacements(&counts);
                counts
                    .iter()
                    .zip(&displs)
                    .map(|(&c, &d)| buf[d as usize..(d + c) as usize].to_vec())
                    .collect()
            }
        }
    }

    /// Every rank's `mine`, concatenated in rank order, when every rank knows how many
    /// numbers each sends (`counts`, in rank order): one collective.
    pub(super) fn all_gather_f64s(&self, mine: &[f64], counts: &[usize]) -> Vec<f64> {
        match self {
            Link::Solo => {
                debug_assert_eq!(counts, [mine.len()]);
                mine.to_vec()
            }
            #[cfg(feature = "mpi")]
            Link::Mpi { world, .. } => {
                let counts: Vec<mpi::Count> = counts
                    .iter()
                    .map(|&c| mpi::Count::try_from(c).expect("a message between ranks is too long"))
                    .collect();
                gather_varcount(world, mine, &counts)
            }
        }
    }

    /// MPI's own all-reduce (sum) of `mine`. Its order of additions is the implementation's
    /// and may change with K, so training never uses it; `walker bench --mpi` times it beside
    /// walker's own tree sum (`tree`).
    pub(super) fn all_reduce_sum(&self, mine: &[f64]) -> Vec<f64> {
        match self {
            Link::Solo => mine.to_vec(),
            #[cfg(feature = "mpi")]
            Link::Mpi { world, .. } => {
                use mpi::collective::SystemOperation;
                use mpi::traits::CommunicatorCollectives;
                let mut out = vec![0.0; mine.len()];
                world.all_reduce_into(mine, &mut out[..], SystemOperation::sum());
                out
            }
        }
    }

    /// Returns once every rank has called it, sleeping between polls rather than spinning, so
    /// that a rank that finished its share early leaves the cores to those still working.
    pub(super) fn wait_for_all(&self) {
        match self {
            Link::Solo => {}
            #[cfg(feature = "mpi")]
            Link::Mpi { world, .. } => {
                use mpi::traits::CommunicatorCollectives;
                let mut request = world.immediate_barrier();
                loop {
                    match request.test() {
                        Ok(_) => return,
                        Err(pending) => request = pending,
                    }
                    std::thread::sleep(std::time::Duration::from_millis(20));
                }
            }
        }
    }

    pub(super) fn abort(&self, code: u8) -> ! {
        match self {
            Link::Solo => std::process::exit(code.into()),
            #[cfg(feature = "mpi")]
            Link::Mpi { world, .. } => {
                use mpi::traits::Communicator;
                world.abort(code.into())
            }
        }
    }
}

/// This machine's name, from the kernel.
fn host_name() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|_| "this host".into())
}

/// Where each rank's part starts in the concatenation of parts of `counts` items.
#[cfg(feature = "mpi")]
fn displacements(counts: &[mpi::Count]) -> Vec<mpi::Count> {
    counts
        .iter()
        .scan(0, |at, &c| {
            let d = *at;
            *at += c;
            Some(d)
        })
        .collect()
}

/// Every rank's `mine` (rank r sends `counts[r]` items), concatenated in rank order.
#[cfg(feature = "mpi")]
fn gather_varcount<T>(
    world: &mpi::topology::SimpleCommunicator,
    mine: &[T],
    counts: &[mpi::Count],
) -> Vec<T>
where
    T: mpi::datatype::Equivalence + Default + Clone,
{
    use mpi::datatype::PartitionMut;
    use mpi::traits::CommunicatorCollectives;
    let displs = displacements(counts);
    let total: usize = counts.iter().map(|&c| c as usize).sum();
    let mut buf = vec![T::default(); total];
    {
        let mut part = PartitionMut::new(&mut buf[..], counts, &displs[..]);
        world.all_gather_varcount_into(mine, &mut part);
    }
    buf
}

#[cfg(test)]
mod tests {
    use super::launched_size_in;

    fn env<'a>(vars: &'a [(&str, &str)]) -> impl Fn(&str) -> Option<String> + 'a {
        move |name| {
            vars.iter()
                .find(|(k, _)| *k == name)
                .map(|(_, v)| v.to_string())
        }
    }

    /// Issue 28: a plain run in an `sbatch -n 4` / `salloc` shell (SLURM_NTASKS set, no job
    /// step) is one process; `srun`'s tasks and mpirun's ranks are one of several.
    #[test]
    fn a_slurm_allocation_shell_is_not_a_job_of_ranks() {
        let allocation = [("SLURM_NTASKS", "4"), ("SLURM_JOB_ID", "17")];
        assert_eq!(launched_size_in(env(&allocation)), None);
        let srun = [("SLURM_NTASKS", "4"), ("SLURM_STEP_NUM_TASKS", "4")];
        assert_eq!(launched_size_in(env(&srun)), Some(4));
        let mpirun = [("OMPI_COMM_WORLD_SIZE", "2")];
        assert_eq!(launched_size_in(env(&mpirun)), Some(2));
        assert_eq!(launched_size_in(env(&[])), None);
    }
}
