//! `mpirun -np K walker train`: the same bits as one process for every learner and K = 1, 2, 4,
//! resume across K, a killed rank, a bad input on one rank, seeds spread over ranks. Every job
//! runs over Open MPI's TCP transport (`--mca btl tcp,self`), not shared memory.
//!
//! These tests need the `mpi` feature (and `mpirun` on the PATH); built without it they print
//! why they are skipped and pass.

use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use crate::support::{deterministic_metrics, tensors, Walker};

/// Whether this build can run the MPI tests; says why not when it cannot.
fn mpi_built() -> bool {
    if !cfg!(feature = "mpi") {
        eprintln!(
            "skipped: walker was built without the `mpi` feature (cargo test --features mpi)"
        );
        return false;
    }
    true
}

/// `mpirun` over TCP with `k` ranks of the walker binary, in `w`'s temp dir. Root may run it
/// (CI runs as root) and ranks may exceed cores.
fn mpirun(w: &Walker, k: usize, args: &[&str]) -> Command {
    let mut c = Command::new("mpirun");
    c.args([
        "--oversubscribe",
        "--mca",
        "btl",
        "tcp,self",
        "-np",
        &k.to_string(),
    ])
    .arg(env!("CARGO_BIN_EXE_walker"))
    .args(args)
    .current_dir(w.dir.path())
    .env("OMPI_ALLOW_RUN_AS_ROOT", "1")
    .env("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1");
    c
}

fn run(c: &mut Command) -> (Option<i32>, String) {
    let out: Output = c.output().expect("run mpirun (is openmpi-bin installed?)");
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    (out.status.code(), err)
}

/// Asserts the run `name` is run `theirs` of `b`, bit for bit: deterministic metrics and the
/// tensors of every checkpoint file of `a` (the final one and each step's).
fn same_run(a: &Walker, name: &str, b: &Walker, theirs: &str) {
    let (ra, rb) = (
        a.path(&format!("runs/{name}")),
        b.path(&format!("runs/{theirs}")),
    );
    assert_eq!(
        deterministic_metrics(&ra.join("metrics.csv")),
        deterministic_metrics(&rb.join("metrics.csv")),
        "metrics of {name} and {theirs} differ"
    );
    let files = checkpoints(&ra);
    assert!(files.len() >= 2, "{name} wrote checkpoints");
    for f in files {
        let other = rb.join("checkpoints").join(f.file_name().unwrap());
        assert_eq!(tensors(&f), tensors(&other), "{} differs", f.display());
    }
}

fn checkpoints(run: &Path) -> Vec<std::path::PathBuf> {
    let mut v: Vec<_> = std::fs::read_dir(run.join("checkpoints"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "safetensors"))
        .collect();
    v.sort();
    v
}

const RUN: &str = "[env]\nmax_episode_steps = 120\n[run]\nname = \"one\"\nseed = 7\nenvs = 4\n\
                   checkpoint_every = 2\nreturn_window = 5\n";

/// One tiny config per learner, each with 4 envs so that K = 4 gives every rank one; the
/// rollout learners again with `[run] shards = 4`, where the ranks share each update's sums;
/// and the gait's Kohl–Stone search with warm-up climbs, judged and restarted on every rank.
fn learners() -> Vec<(String, String)> {
    let one = |name: &str, config: String| (name.to_string(), config);
    let mut all = vec![
        one(
            "ppo",
            format!(
                "algo = \"ppo\"\n{RUN}total_steps = 1536\n[policy]\nhidden = [16]\n\
                 value_hidden = [16]\n[ppo]\nsteps_per_env = 64\nepochs = 2\nminibatches = 4\n"
            ),
        ),
        one(
            "nac-cg",
            format!(
                "algo = \"nac\"\n{RUN}total_steps = 2048\n[policy]\nhidden = [16]\n\
                 value_hidden = [16]\n[nac]\nvariant = \"cg\"\nsteps_per_env = 128\n\
                 kl_target = 0.002\n[nac.cg]\nvalue_minibatches = 4\n"
            ),
        ),
        one(
            "lstd-q",
            format!(
                "algo = \"nac\"\n{RUN}total_steps = 2048\n[policy]\nkind = \"linear\"\n\
                 [nac]\nvariant = \"lstd\"\nsteps_per_env = 128\nkl_target = 0.002\n\
                 [nac.basis]\nrff_features = 32\n"
            ),
        ),
        one(
            "ppo shared trunk, 4 shards",
            format!(
                "algo = \"ppo\"\n{RUN}shards = 4\ntotal_steps = 1536\n[policy]\nhidden = [16]\n\
                 shared = true\n[ppo]\nsteps_per_env = 64\nepochs = 2\nminibatches = 4\n"
            ),
        ),
        one(
            "enac",
            format!(
                "algo = \"nac\"\n{RUN}total_steps = 10240\n[policy]\nkind = \"linear\"\n\
                 [nac]\nvariant = \"episodic\"\nsteps_per_env = 128\nkl_target = 0.002\n\
                 [nac.episodic]\nepisodes = 120\n"
            ),
        ),
        one(
            "kohl-stone gait, 2 warm-up climbs",
            format!(
                "algo = \"fd\"\n{RUN}total_steps = 1800\n[policy]\nkind = \"gait\"\n\
                 normalize_obs = false\n[fd]\nmethod = \"kohl-stone\"\ndirections = 5\n\
                 horizon = 60\nwarmup_horizon = 30\nwarmup_steps = 600\nwarmup_climbs = 2\n"
            ),
        ),
        one(
            "fd",
            format!(
                "algo = \"fd\"\n{RUN}total_steps = 2400\n[policy]\nkind = \"linear\"\n\
                 [fd]\nmethod = \"ars\"\ndirections = 3\ntop_directions = 2\nhorizon = 60\n"
            ),
        ),
    ];
    // The rollout learners again with their sums shared among the ranks.
    let sharded: Vec<_> = ["ppo", "nac-cg", "lstd-q", "enac"]
        .iter()
        .map(|&name| {
            let (_, config) = all.iter().find(|(n, _)| n == name).unwrap();
            let config = config.replacen("envs = 4\n", "envs = 4\nshards = 4\n", 1);
            (format!("{name}, 4 shards"), config)
        })
        .collect();
    all.extend(sharded);
    // Evaluation during training: 3 eval envs, so with K = 4 one rank has none; the ranks
    // gather the episodes and pick the same best.safetensors.
    for name in ["ppo", "fd"] {
        let (_, config) = all.iter().find(|(n, _)| n == name).unwrap();
        let config = config.replacen(
            "envs = 4\n",
            "envs = 4\neval_every = 2\neval_episodes = 3\n",
            1,
        );
        all.push((format!("{name}, evaluating"), config));
    }
    all
}

/// For each learner: K = 1, 2 and 4 ranks (one thread each) give one process's metrics and
/// every checkpoint's tensors, bit for bit; one process ran on two threads.
#[test]
fn k_ranks_give_the_bits_of_one_process() {
    if !mpi_built() {
        return;
    }
    for (learner, config) in learners() {
        let w = Walker::new(&["train", "-c", "c.toml", "--threads", "2"]).file("c.toml", &config);
        let (w, _, _) = w.status(0);
        for k in [1, 2, 4] {
            let name = format!("k{k}");
            let (code, err) = run(&mut mpirun(
                &w,
                k,
                &["train", "-c", "c.toml", "--name", &name, "--threads", "1"],
            ));
            assert_eq!(code, Some(0), "{learner}, K = {k}:\n{err}");
            if k > 1 {
                assert!(err.contains(&format!("{k} ranks")), "{learner}: {err}");
            }
            same_run(&w, &name, &w, "one");
        }
        eprintln!("{learner}: K = 1, 2, 4 match one process");
    }
}

/// A checkpoint written by 2 ranks resumes on 4 ranks, and on one process, to the same end
/// as the uninterrupted run.
#[test]
fn a_checkpoint_resumes_with_another_number_of_ranks() {
    if !mpi_built() {
        return;
    }
    let (_, config) = learners().remove(0);
    let w = Walker::new(&["train", "-c", "c.toml"]).file("c.toml", &config);
    let (w, _, _) = w.status(0);
    let (code, err) = run(&mut mpirun(
        &w,
        2,
        &["train", "-c", "c.toml", "--name", "two"],
    ));
    assert_eq!(code, Some(0), "{err}");
    for (k, copy) in [(4, "four"), (1, "alone")] {
        // Continue a copy of the 2-rank run from its first step checkpoint.
        let src = w.path("runs/two");
        let dst = w.path(&format!("runs/{copy}"));
        copy_dir(&src, &dst);
        let first = checkpoints(&dst)
            .into_iter()
            .find(|p| {
                p.file_name()
                    .unwrap()
                    .to_string_lossy()
                    .starts_with("step-")
            })
            .expect("a step checkpoint");
        let first = first.to_string_lossy().into_owned();
        let (code, err) = if k == 1 {
            run(Command::new(env!("CARGO_BIN_EXE_walker"))
                .args(["train", "--resume", &first])
                .current_dir(w.dir.path()))
        } else {
            run(&mut mpirun(&w, k, &["train", "--resume", &first]))
        };
        assert_eq!(code, Some(0), "resume on {k}:\n{err}");
        let final_of =
            |run: &str| tensors(&w.path(&format!("runs/{run}/checkpoints/final.safetensors")));
        assert_eq!(final_of(copy), final_of("one"), "resumed on {k} ranks");
        assert_eq!(
            deterministic_metrics(&w.path(&format!("runs/{copy}/metrics.csv"))),
            deterministic_metrics(&w.path("runs/one/metrics.csv"))
        );
    }
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to.join("checkpoints")).unwrap();
    for sub in ["", "checkpoints"] {
        for e in std::fs::read_dir(from.join(sub)).unwrap() {
            let p = e.unwrap().path();
            if p.is_file() {
                std::fs::copy(&p, to.join(sub).join(p.file_name().unwrap())).unwrap();
            }
        }
    }
}

/// A 2-rank PPO job that would run for hours, started in `w` with stderr piped, and once
/// `ready(run_dir)` holds; the run directory is `runs/one`.
fn long_job(w: &Walker, ready: impl Fn(&Path) -> bool) -> std::process::Child {
    let (_, config) = learners().remove(0);
    let config = config.replace("total_steps = 1536", "total_steps = 10000000");
    std::fs::write(w.path("c.toml"), config).unwrap();
    let child = mpirun(w, 2, &["train", "-c", "c.toml", "--threads", "1"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start mpirun");
    let run_dir = w.path("runs/one");
    let deadline = Instant::now() + Duration::from_secs(60);
    while !ready(&run_dir) {
        assert!(Instant::now() < deadline, "the job never got going");
        std::thread::sleep(Duration::from_millis(50));
    }
    child
}

/// Whether the run has written at least `n` checkpoints.
fn has_checkpoints(run_dir: &Path, n: usize) -> bool {
    run_dir.join("checkpoints").exists() && checkpoints(run_dir).len() >= n
}

/// The pid of rank `rank` among `parent`'s children (mpirun starts local ranks itself).
fn rank_pid(parent: u32, rank: usize) -> Option<u32> {
    for e in std::fs::read_dir("/proc").ok()? {
        let Ok(pid) = e.ok()?.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else {
            continue;
        };
        // Field 4, after the parenthesised command name, is the parent pid.
        let ppid = stat.rsplit(')').next()?.split_whitespace().nth(1)?;
        if ppid != parent.to_string() {
            continue;
        }
        let env = std::fs::read(format!("/proc/{pid}/environ")).unwrap_or_default();
        let want = format!("OMPI_COMM_WORLD_RANK={rank}");
        if env.split(|&b| b == 0).any(|v| v == want.as_bytes()) {
            return Some(pid);
        }
    }
    None
}

/// SIGKILL to one rank of a training job ends the whole job within 10 s, with a non-zero exit
/// and a last checkpoint that loads and resumes.
#[test]
fn a_killed_rank_ends_the_job_and_leaves_a_checkpoint() {
    if !mpi_built() {
        return;
    }
    let w = Walker::new(&[]);
    let mut child = long_job(&w, |run| has_checkpoints(run, 2));
    let victim = rank_pid(child.id(), 1).expect("rank 1's process");
    let killed = Instant::now();
    Command::new("kill")
        .args(["-KILL", &victim.to_string()])
        .status()
        .unwrap();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(
            killed.elapsed() < Duration::from_secs(10),
            "the job still runs 10 s after a rank was killed"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    eprintln!(
        "job ended {:.2} s after the kill",
        killed.elapsed().as_secs_f64()
    );
    assert!(!status.success());
    // Step checkpoints sort last, the latest last of all.
    let last = checkpoints(&w.path("runs/one")).pop().unwrap();
    let bag = walker::checkpoint::TensorBag::load(&last).expect("the last checkpoint loads");
    let at: u64 = bag.meta_num("env_steps").unwrap();
    let more = (at + 512).to_string();
    let resumed = w.again(&[
        "train",
        "--resume",
        &last.to_string_lossy(),
        "--steps",
        &more,
    ]);
    resumed.status(0);
}

/// A config only one rank cannot use stops every rank before training, with one error line
/// naming that rank, exit 2 and no run directory; two valid but different configs are refused
/// the same way.
#[test]
fn a_bad_input_on_one_rank_stops_all_ranks() {
    if !mpi_built() {
        return;
    }
    let (_, good) = learners().remove(0);
    let bad = good.replace("envs = 4", "envs = 0");
    let other = good.replace("seed = 7", "seed = 8");
    let w = Walker::new(&[])
        .file("good.toml", &good)
        .file("bad.toml", &bad)
        .file("other.toml", &other);
    let bin = env!("CARGO_BIN_EXE_walker");
    for (second, want) in [("bad.toml", "rank 1"), ("other.toml", "another config")] {
        let mut c = mpirun(&w, 1, &["train", "-c", "good.toml"]);
        c.args([":", "-np", "1", bin, "train", "-c", second]);
        let started = Instant::now();
        let (code, err) = run(&mut c);
        assert_eq!(code, Some(2), "{second}:\n{err}");
        // mpirun's own banner may run into a rank's line, so count messages, not line starts.
        assert_eq!(
            err.matches("error: ").count(),
            1,
            "{second}: one error:\n{err}"
        );
        let line = err.lines().find(|l| l.contains("error: ")).unwrap();
        assert!(line.contains(want), "{second}: {err}");
        assert!(!w.path("runs/one").exists(), "{second}: nothing written");
        assert!(started.elapsed() < Duration::from_secs(30));
    }
}

/// More ranks than envs is refused on every rank alike.
#[test]
fn more_ranks_than_envs_is_refused() {
    if !mpi_built() {
        return;
    }
    let (_, config) = learners().remove(0);
    let w = Walker::new(&[]).file("c.toml", &config.replace("envs = 4", "envs = 1"));
    let (code, err) = run(&mut mpirun(&w, 2, &["train", "-c", "c.toml"]));
    assert_eq!(code, Some(2), "{err}");
    assert_eq!(
        err.lines().filter(|l| l.starts_with("error")).count(),
        1,
        "{err}"
    );
    assert!(err.contains("at least one env"), "{err}");
}

/// `--seeds` under mpirun spreads the seeds over the ranks: each seed is the run one process
/// trains for it, and rank 0 writes the group's summary.
#[test]
fn seeds_spread_over_ranks() {
    if !mpi_built() {
        return;
    }
    let (_, config) = learners().remove(0);
    let w = Walker::new(&[]).file("c.toml", &config);
    let (code, err) = run(&mut mpirun(
        &w,
        2,
        &["train", "-c", "c.toml", "--seeds", "1-3", "--name", "g"],
    ));
    assert_eq!(code, Some(0), "{err}");
    for seed in 1..=3 {
        assert!(
            err.contains(&format!("seed {seed} (rank {})", (seed - 1) % 2)),
            "{err}"
        );
    }
    assert!(err.contains("group summary"), "{err}");
    let w = w.again(&["train", "-c", "c.toml", "--seed", "2", "--name", "solo"]);
    let (w, _, _) = w.status(0);
    same_run(&w, "g/seed-2", &w, "solo");
}

/// `walker sweep` under mpirun spreads the trials over the ranks and writes the sweep.json of
/// one process, byte for byte.
#[test]
fn a_sweep_over_two_ranks_is_the_sweep_of_one() {
    if !mpi_built() {
        return;
    }
    use crate::cli_sweep::{BASE, SPACE};
    let args = [
        "sweep",
        "-c",
        "base.toml",
        "--space",
        "s.toml",
        "--threads",
        "1",
    ];
    let (one, _, _) = Walker::new(&args)
        .file("base.toml", BASE)
        .file("s.toml", SPACE)
        .status(0);
    let w = Walker::new(&[])
        .file("base.toml", BASE)
        .file("s.toml", SPACE);
    let (code, err) = run(&mut mpirun(&w, 2, &args));
    assert_eq!(code, Some(0), "{err}");
    let read = |w: &Walker, p: &str| std::fs::read_to_string(w.path(p)).unwrap();
    assert_eq!(
        read(&w, "runs/s/sweep.json"),
        read(&one, "runs/s/sweep.json")
    );
    assert_eq!(read(&w, "runs/s/best.toml"), read(&one, "runs/s/best.toml"));
}

/// Population-based training over two ranks: each rank trains every other member of a
/// generation, rank 0 makes the copies, and both train on from them, so the population, its
/// copies and its best are those of one process.
#[test]
fn a_pbt_sweep_over_two_ranks_is_the_sweep_of_one() {
    if !mpi_built() {
        return;
    }
    use crate::cli_sweep::{BASE, PBT, PBT_ARGS};
    let mut args = PBT_ARGS.to_vec();
    args.extend(["--threads", "1"]);
    let (one, _, _) = Walker::new(&args)
        .file("base.toml", BASE)
        .file("p.toml", PBT)
        .status(0);
    let w = Walker::new(&[]).file("base.toml", BASE).file("p.toml", PBT);
    let (code, err) = run(&mut mpirun(&w, 2, &args));
    assert_eq!(code, Some(0), "{err}");
    assert!(err.contains("generation 0 (256 steps): trial "), "{err}");
    let read = |w: &Walker, p: &str| std::fs::read_to_string(w.path(p)).unwrap();
    assert_eq!(read(&w, "sw/p/sweep.json"), read(&one, "sw/p/sweep.json"));
    assert_eq!(read(&w, "sw/p/best.toml"), read(&one, "sw/p/best.toml"));
}

/// Ctrl-C on `mpirun` (it sends every rank SIGTERM, then SIGKILL a second later): the ranks
/// stop at the same update, rank 0 writes `interrupted.safetensors` and says so, and the
/// checkpoint resumes.
#[test]
fn ctrl_c_on_mpirun_checkpoints_the_job() {
    if !mpi_built() {
        return;
    }
    let w = Walker::new(&[]);
    let child = long_job(&w, |run| {
        std::fs::read_to_string(run.join("metrics.csv")).map_or(0, |t| t.lines().count()) >= 3
    });
    Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("interrupted: checkpoint written"), "{err}");
    let ckpt = w.path("runs/one/checkpoints/interrupted.safetensors");
    let bag = walker::checkpoint::TensorBag::load(&ckpt).expect("interrupted checkpoint loads");
    let more = (bag.meta_num::<u64>("env_steps").unwrap() + 512).to_string();
    w.again(&[
        "train",
        "--resume",
        "runs/one/checkpoints/interrupted.safetensors",
        "--steps",
        &more,
    ])
    .status(0);
}

/// Two "hosts" as network namespaces joined by a veth pair (`scripts/mpi-netns.sh`): rank 1
/// runs in the other namespace and the ranks talk TCP across the pair; the run is one
/// process's, bit for bit. Needs root's network privileges; without them it says so.
#[test]
fn a_job_across_two_network_namespaces() {
    if !mpi_built() {
        return;
    }
    let probe = Command::new("ip")
        .args(["netns", "add", "walker-probe"])
        .output();
    match probe {
        Ok(o) if o.status.success() => {
            Command::new("ip")
                .args(["netns", "del", "walker-probe"])
                .status()
                .unwrap();
        }
        other => {
            eprintln!("skipped: cannot create a network namespace here ({other:?})");
            return;
        }
    }
    let (_, config) = learners().remove(0);
    let w = Walker::new(&["train", "-c", "c.toml"]).file("c.toml", &config);
    let (w, _, _) = w.status(0);
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/mpi-netns.sh");
    let out = Command::new(script)
        .args(["train", "-c", "c.toml", "--name", "netns", "--threads", "1"])
        .env("WALKER", env!("CARGO_BIN_EXE_walker"))
        .current_dir(w.dir.path())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(err.contains("2 ranks"), "{err}");
    same_run(&w, "netns", &w, "one");
    // Nothing is left behind.
    let list = Command::new("ip").args(["netns", "list"]).output().unwrap();
    assert!(!String::from_utf8_lossy(&list.stdout).contains("walker-"));
}

/// A rank that fails on its own (here rank 0, whose checkpoint directory is replaced by a
/// file mid-run) says so with its rank and host and ends the whole job through `MPI_Abort`:
/// no rank is left waiting in a collective.
#[test]
fn a_failing_rank_ends_the_job_with_one_message() {
    if !mpi_built() {
        return;
    }
    let w = Walker::new(&[]);
    let child = long_job(&w, |run| has_checkpoints(run, 1));
    let run_dir = w.path("runs/one");
    std::fs::rename(run_dir.join("checkpoints"), run_dir.join("kept")).unwrap();
    std::fs::write(run_dir.join("checkpoints"), "not a directory").unwrap();
    let broken = Instant::now();
    let out = child.wait_with_output().unwrap();
    assert!(
        broken.elapsed() < Duration::from_secs(10),
        "the job outlived its failing rank"
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert_eq!(err.matches("error: ").count(), 1, "{err}");
    assert!(err.contains("error: rank 0 on "), "{err}");
    assert!(err.contains("cannot write checkpoint"), "{err}");
}

/// A NAC-CG config whose update takes seconds (the value network's 1000 epochs over the
/// batch: about 3.4 s on a quiet 2-core machine), so that a signal finds the ranks in the middle
/// of one even after mpirun's 1 s before it passes SIGTERM on; 512 steps per update, a step
/// checkpoint after every update. (With 300 epochs an update took 1.0 s on a quiet machine and
/// ended before the ranks saw the signal: the tests passed only under load.)
const SLOW_NAC: &str = "algo = \"nac\"\n[env]\nmax_episode_steps = 120\n[run]\nname = \"one\"\n\
    seed = 7\nenvs = 2\ntotal_steps = 10000000\ncheckpoint_every = 1\nreturn_window = 5\n\
    [policy]\nhidden = [16]\nvalue_hidden = [256, 256]\n[nac]\nvariant = \"cg\"\n\
    steps_per_env = 256\nkl_target = 0.002\n[nac.cg]\nvalue_epochs = 1000\nvalue_minibatches = 2\n";

/// Rows in a run's metrics.csv.
fn rows(run_dir: &Path) -> usize {
    std::fs::read_to_string(run_dir.join("metrics.csv"))
        .map_or(0, |t| t.lines().count().saturating_sub(1))
}

/// A signal to `mpirun` while the ranks are in the middle of a multi-second NAC update: the
/// job ends within seconds, rank 0 having written `interrupted.safetensors` of the last
/// completed update, which resumes to the bits of an uninterrupted run.
///
/// - SIGTERM (scancel, a batch time limit) and SIGINT (Ctrl-C): mpirun passes SIGTERM on to
///   the ranks a second later and SIGKILL a second after that, so rank 0 writes the update
///   it keeps in memory at once and exits 130, without waiting for the update in progress.
///   mpirun itself ends with 1: Open MPI's mpirun exits 1 whenever it was signalled, whatever
///   its ranks returned.
/// - SIGUSR1, which mpirun forwards to the ranks without ending the job: the ranks finish the
///   update in progress, stop together, and every rank exits 130, so mpirun does too.
#[test]
fn a_signal_to_mpirun_mid_update_checkpoints_the_last_completed_update() {
    if !mpi_built() {
        return;
    }
    // The uninterrupted run: 2 updates, one process, a checkpoint after each.
    let w = Walker::new(&["train", "-c", "c.toml", "--name", "ref", "--steps", "1024"])
        .file("c.toml", SLOW_NAC);
    let (mut w, _, _) = w.status(0);
    // The uninterrupted run's checkpoint after `steps` steps.
    let reference = |w: &Walker, steps: u64| {
        let ckpt = if steps == 1024 {
            "final".to_string()
        } else {
            format!("step-{steps:012}")
        };
        tensors(&w.path(&format!("runs/ref/checkpoints/{ckpt}.safetensors")))
    };
    for (signal, code) in [("TERM", 1), ("INT", 1), ("USR1", 130)] {
        let run_dir = w.path("runs/one");
        let _ = std::fs::remove_dir_all(&run_dir);
        let mut child = mpirun(&w, 2, &["train", "-c", "c.toml", "--threads", "1"])
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start mpirun");
        // SIGTERM and SIGINT in the second update, SIGUSR1 in the first. The first update's
        // step checkpoint is written after rank 0 kept it in memory, which waits for the
        // slower rank to finish that update too.
        let started = |run: &Path| match signal {
            "USR1" => run.join("config.toml").exists(),
            _ => run
                .join("checkpoints/step-000000000512.safetensors")
                .exists(),
        };
        let deadline = Instant::now() + Duration::from_secs(300);
        while !started(&run_dir) {
            assert!(
                Instant::now() < deadline,
                "SIG{signal}: the job never got going"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
        // Into the update, which takes seconds.
        std::thread::sleep(Duration::from_millis(300));
        let done = rows(&run_dir);
        let sent = Instant::now();
        Command::new("kill")
            .args([&format!("-{signal}"), &child.id().to_string()])
            .status()
            .unwrap();
        while child.try_wait().unwrap().is_none() {
            assert!(
                sent.elapsed() < Duration::from_secs(300),
                "SIG{signal}: mpirun still runs 5 minutes after the signal"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
        let out = child.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        eprintln!(
            "SIG{signal}: mpirun ended {:.2} s after the signal with {:?}",
            sent.elapsed().as_secs_f64(),
            out.status.code()
        );
        assert_eq!(out.status.code(), Some(code), "SIG{signal}:\n{err}");
        assert!(
            err.contains("interrupted: checkpoint written"),
            "SIG{signal}:\n{err}"
        );
        let ckpt = run_dir.join("checkpoints/interrupted.safetensors");
        let bag = walker::checkpoint::TensorBag::load(&ckpt).expect("interrupted checkpoint loads");
        let steps = bag.meta_num::<u64>("env_steps").unwrap();
        if signal == "USR1" {
            // The update in progress was finished.
            assert_eq!(steps, 512 * (done as u64 + 1), "SIG{signal}");
        } else {
            // Written mid-update: the update in progress never ended.
            assert_eq!(
                rows(&run_dir),
                done,
                "SIG{signal}: the update in progress ended"
            );
            assert_eq!(steps, 512 * done as u64, "SIG{signal}");
        }
        assert!(steps <= 512, "SIG{signal}: stopped at {steps} steps");
        assert_eq!(
            tensors(&ckpt),
            tensors(&run_dir.join(format!("checkpoints/step-{steps:012}.safetensors"))),
            "SIG{signal}: the interrupted checkpoint is the last completed update's"
        );
        // One more update from it, on one process: the uninterrupted run's bits.
        let more = (steps + 512).to_string();
        let resume = [
            "train",
            "--resume",
            "runs/one/checkpoints/interrupted.safetensors",
        ];
        w = w
            .again(&[&resume[..], &["--steps", &more]].concat())
            .status(0)
            .0;
        assert_eq!(
            tensors(&run_dir.join("checkpoints/final.safetensors")),
            reference(&w, steps + 512),
            "SIG{signal}: resumed from {steps} steps"
        );
        assert_eq!(
            deterministic_metrics(&run_dir.join("metrics.csv")),
            deterministic_metrics(&w.path("runs/ref/metrics.csv")),
            "SIG{signal}: the resumed run's metrics"
        );
    }
}

/// `walker mpirun` over TCP with `k` ranks, as [`mpirun`] starts them, running `args`.
fn launcher(w: &Walker, k: usize, args: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_walker"));
    c.args([
        "mpirun",
        "--oversubscribe",
        "--mca",
        "btl",
        "tcp,self",
        "-np",
        &k.to_string(),
        "--",
    ])
    .args(args)
    .current_dir(w.dir.path())
    .env("OMPI_ALLOW_RUN_AS_ROOT", "1")
    .env("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1");
    c
}

/// Waits until `ready` holds, failing after `secs` seconds with `what`.
fn wait_until(what: &str, secs: u64, ready: impl Fn() -> bool) {
    let deadline = Instant::now() + Duration::from_secs(secs);
    while !ready() {
        assert!(Instant::now() < deadline, "{what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Sends `signal` (`TERM`, `INT`, ...) to `pid`.
fn signal(signal: &str, pid: u32) {
    let sent = Command::new("kill")
        .args([&format!("-{signal}"), &pid.to_string()])
        .status()
        .unwrap();
    assert!(sent.success());
}

/// Waits at most `secs` seconds for `child` to end; its exit code and stderr.
fn ended(mut child: std::process::Child, secs: u64) -> (Option<i32>, String) {
    let since = Instant::now();
    while child.try_wait().unwrap().is_none() {
        assert!(
            since.elapsed() < Duration::from_secs(secs),
            "the job still runs {secs} s after the signal"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let out = child.wait_with_output().unwrap();
    eprintln!(
        "the job ended {:.2} s after the signal with {:?}",
        since.elapsed().as_secs_f64(),
        out.status.code()
    );
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    (out.status.code(), err)
}

/// SIGTERM to `walker mpirun` (what `scancel` and a batch time limit send): the launcher asks
/// the ranks through mpirun's SIGUSR1 to stop after the update in progress, they checkpoint
/// it, and the launcher exits 130. The checkpoint resumes on one process to the final tensors
/// and metrics of a run never stopped, bit for bit.
#[test]
fn a_sigterm_to_walker_mpirun_stops_the_job_cleanly_with_130() {
    if !mpi_built() {
        return;
    }
    // Short NAC-CG updates of 512 steps, a checkpoint after each.
    let config = SLOW_NAC
        .replace("value_hidden = [256, 256]", "value_hidden = [16]")
        .replace("value_epochs = 1000\n", "");
    let (w, _, _) = Walker::new(&["train", "-c", "c.toml", "--name", "ref", "--steps", "4096"])
        .file("c.toml", &config)
        .status(0);
    let child = launcher(&w, 2, &["train", "-c", "c.toml", "--threads", "1"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start walker mpirun");
    let run_dir = w.path("runs/one");
    let first = run_dir.join("checkpoints/step-000000000512.safetensors");
    wait_until("the job never got going", 120, || first.exists());
    signal("TERM", child.id());
    let (code, err) = ended(child, 120);
    assert_eq!(code, Some(130), "{err}");
    assert!(
        err.contains("walker mpirun: SIGTERM: the ranks stop after the update in progress"),
        "{err}"
    );
    assert!(err.contains("interrupted: checkpoint written"), "{err}");
    let ckpt = run_dir.join("checkpoints/interrupted.safetensors");
    let bag = walker::checkpoint::TensorBag::load(&ckpt).expect("interrupted checkpoint loads");
    let steps = bag.meta_num::<u64>("env_steps").unwrap();
    // At 512 when a rank heard it before its first update's end.
    assert!((512..4096).contains(&steps), "stopped at {steps} steps");
    assert_eq!(
        steps,
        512 * rows(&run_dir) as u64,
        "the update in progress was finished"
    );
    let resume = [
        "train",
        "--resume",
        "runs/one/checkpoints/interrupted.safetensors",
    ];
    let (w, _, _) = w
        .again(&[&resume[..], &["--steps", "4096"]].concat())
        .status(0);
    assert_eq!(
        tensors(&run_dir.join("checkpoints/final.safetensors")),
        tensors(&w.path("runs/ref/checkpoints/final.safetensors")),
        "resumed from {steps} steps"
    );
    assert_eq!(
        deterministic_metrics(&run_dir.join("metrics.csv")),
        deterministic_metrics(&w.path("runs/ref/metrics.csv"))
    );
}

/// A second signal to `walker mpirun` soon after the first stops the job now, in the middle
/// of a NAC update of seconds: rank 0 writes the last completed update it keeps in memory,
/// and the launcher exits 130 (mpirun itself exits 1 on that path).
#[test]
fn a_second_signal_to_walker_mpirun_stops_the_job_now() {
    if !mpi_built() {
        return;
    }
    let w = Walker::new(&[]).file("c.toml", SLOW_NAC);
    let child = launcher(&w, 2, &["train", "-c", "c.toml", "--threads", "1"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start walker mpirun");
    let run_dir = w.path("runs/one");
    let first = run_dir.join("checkpoints/step-000000000512.safetensors");
    wait_until("the job never got going", 300, || first.exists());
    // Into the second update, which takes seconds.
    std::thread::sleep(Duration::from_millis(300));
    let done = rows(&run_dir);
    signal("TERM", child.id());
    std::thread::sleep(Duration::from_millis(200));
    signal("INT", child.id());
    let (code, err) = ended(child, 120);
    assert_eq!(code, Some(130), "{err}");
    assert!(err.contains("SIGINT: the ranks stop now"), "{err}");
    assert!(err.contains("interrupted: checkpoint written"), "{err}");
    assert_eq!(rows(&run_dir), done, "the update in progress ended");
    let ckpt = run_dir.join("checkpoints/interrupted.safetensors");
    let bag = walker::checkpoint::TensorBag::load(&ckpt).expect("interrupted checkpoint loads");
    let steps = bag.meta_num::<u64>("env_steps").unwrap();
    assert_eq!(steps, 512 * done as u64);
    assert_eq!(
        tensors(&ckpt),
        tensors(&run_dir.join(format!("checkpoints/step-{steps:012}.safetensors"))),
        "the interrupted checkpoint is the last completed update's"
    );
}

/// `walker mpirun` says what is missing, in one line with exit 2: `--` before the command; the
/// `mpi` feature; `mpirun` on the PATH (and the package that has it).
#[test]
fn walker_mpirun_says_what_is_missing() {
    let (w, _, err) = Walker::new(&["mpirun", "-np", "2", "train"]).status(2);
    assert!(err.contains("put `--` between"), "{err}");
    let empty = w.path("empty");
    std::fs::create_dir(&empty).unwrap();
    let out = w
        .again(&["mpirun", "-np", "2", "--", "train"])
        .command()
        .env("PATH", &empty)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    if cfg!(feature = "mpi") {
        assert!(
            err.contains("not on PATH") && err.contains("openmpi-bin"),
            "{err}"
        );
    } else {
        assert!(err.contains("--features mpi"), "{err}");
    }
}

/// Issue 28: `--seeds` under mpirun keeps each running seed's last completed update in
/// memory, so a SIGTERM to mpirun in the middle of the seeds' multi-second NAC updates writes
/// each seed's `interrupted.safetensors` at once; the same command again (here through
/// `walker mpirun`) resumes the group, and a resumed seed ends as its run trained alone.
#[test]
fn a_sigterm_during_a_seed_group_checkpoints_each_running_seed_at_once() {
    if !mpi_built() {
        return;
    }
    let args = [
        "train",
        "-c",
        "c.toml",
        "--seeds",
        "1-2",
        "--name",
        "g",
        "--steps",
        "1536",
        "--threads",
        "1",
    ];
    let w = Walker::new(&[]).file("c.toml", SLOW_NAC);
    let child = mpirun(&w, 2, &args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start mpirun");
    let group = w.path("runs/g");
    let seed = |s: u64| group.join(format!("seed-{s}"));
    let first = |s: u64| seed(s).join("checkpoints/step-000000000512.safetensors");
    wait_until("the seeds never got going", 300, || {
        first(1).exists() && first(2).exists()
    });
    std::thread::sleep(Duration::from_millis(300));
    let done = [rows(&seed(1)), rows(&seed(2))];
    signal("TERM", child.id());
    let (code, err) = ended(child, 120);
    assert_eq!(code, Some(1), "mpirun's own code after a SIGTERM:\n{err}");
    let mut cut = 0;
    for s in [1, 2] {
        let run = seed(s);
        let ckpt = run.join("checkpoints/interrupted.safetensors");
        let bag = walker::checkpoint::TensorBag::load(&ckpt)
            .unwrap_or_else(|e| panic!("seed {s}: {e}\n{err}"));
        let steps = bag.meta_num::<u64>("env_steps").unwrap();
        // The last completed update: the one in progress at the signal, if it ended within
        // mpirun's second (a seed that started earlier may be near its end), else the one
        // before it.
        assert_eq!(steps, 512 * rows(&run) as u64, "seed {s}");
        assert_eq!(
            tensors(&ckpt),
            tensors(&run.join(format!("checkpoints/step-{steps:012}.safetensors"))),
            "seed {s}: the interrupted checkpoint is the last completed update's"
        );
        cut += (rows(&run) == done[s as usize - 1]) as usize;
    }
    // Written at once: without the kept update, a seed cut mid-update leaves no checkpoint.
    assert!(cut >= 1, "no seed was stopped mid-update: {done:?}");
    let (code, err) = run(&mut launcher(&w, 2, &args));
    assert_eq!(code, Some(0), "{err}");
    assert!(err.contains("seed 1: resuming from"), "{err}");
    assert!(err.contains("group summary"), "{err}");
    let (w, _, _) = w
        .again(&[
            "train", "-c", "c.toml", "--seed", "1", "--steps", "1536", "--name", "solo",
        ])
        .status(0);
    assert_eq!(
        tensors(&seed(1).join("checkpoints/final.safetensors")),
        tensors(&w.path("runs/solo/checkpoints/final.safetensors")),
        "seed 1 resumed"
    );
}
