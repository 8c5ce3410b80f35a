//! `walker mpirun [MPIRUN-ARGS…] -- COMMAND…`: Open MPI's `mpirun` over this walker binary, so
//! that the signals which end a job end it cleanly, with exit 130 (`docs/mpi.md` §3).
//!
//! `mpirun` answers SIGTERM and SIGINT by ending the job itself (its ranks get SIGTERM a
//! second later, SIGKILL a second after that) and then exits 1 whatever its ranks returned.
//! SIGUSR1 it forwards to every rank and lets the job end on its own; walker's ranks then
//! finish the update in progress, checkpoint and all exit 130 (`interrupt::watch_user_signals`).
//! So the launcher starts `mpirun` in a process group of its own, where a terminal's Ctrl-C
//! reaches only the launcher, and relays:
//!
//! - the first SIGTERM, SIGINT or SIGHUP as SIGUSR1: stop after the update in progress;
//! - another within [`HARD_STOP_WINDOW`] of the one before as SIGTERM: stop now (rank 0 writes
//!   the last completed update it keeps in memory, `checkpoint::Standby`);
//! - SIGUSR1 and SIGUSR2 as they are.
//!
//! It exits with `mpirun`'s status, and with 130 when the job stopped on a signal.

use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::process::{Child, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;
use nix::sys::signal::{SigSet, Signal};

use crate::error::{Quiet, UsageError};

#[derive(Debug, clap::Args)]
#[command(override_usage = "walker mpirun [MPIRUN-ARGS]... -- <COMMAND>...")]
pub struct Args {
    /// `mpirun`'s own arguments (e.g. `-np 4 --hostfile hosts`), then `--`, then the walker
    /// command every rank runs (e.g. `train -c ppo`): `walker mpirun -np 4 -- train -c ppo`
    /// runs `mpirun -np 4 /path/to/walker train -c ppo`.
    #[arg(
        value_name = "MPIRUN-ARGS -- COMMAND",
        required = true,
        trailing_var_arg = true,
        allow_hyphen_values = true
    )]
    pub args: Vec<String>,
}

/// Two stop signals this close together mean "now", as two Ctrl-C's within 5 s make `mpirun`
/// itself exit at once.
const HARD_STOP_WINDOW: Duration = Duration::from_secs(5);

/// The exit status `mpirun` gives after a SIGTERM or SIGINT, whatever its ranks returned.
const MPIRUN_ABORTED: i32 = 1;

/// The `walker mpirun` command; `cli` is walker's command line, which checks the ranks'.
pub(crate) fn run(a: Args, cli: clap::Command) -> anyhow::Result<()> {
    let (mpirun_args, command) = split(&a.args)?;
    if !cfg!(feature = "mpi") {
        return Err(UsageError(
            "this walker was built without MPI, so its ranks could not form one job: rebuild \
             with `cargo build --release --features mpi` (needs Debian's libopenmpi-dev), or \
             run the command without `walker mpirun`"
                .into(),
        )
        .into());
    }
    check_command(command, cli)?;
    let me = std::env::current_exe().context("cannot find the path of this walker binary")?;
    let child = std::process::Command::new("mpirun")
        .args(mpirun_args)
        .arg(&me)
        .args(command)
        // Out of the terminal's foreground group, so Ctrl-C is the launcher's alone; and with
        // nothing to read, as a background group reading the terminal would be stopped.
        .process_group(0)
        .stdin(Stdio::null())
        .spawn()
        .map_err(|e| match e.kind() {
            std::io::ErrorKind::NotFound => anyhow::Error::new(UsageError(
                "cannot start `mpirun`: it is not on PATH; install Open MPI's launcher \
                 (Debian and Ubuntu: `apt-get install openmpi-bin`) or add its directory to \
                 PATH"
                    .into(),
            )),
            _ => anyhow::anyhow!("cannot start `mpirun`: {e}"),
        })?;
    let job = Arc::new(Mutex::new(Job {
        child,
        ended: None,
        last_stop: None,
        hard: false,
    }));
    // Blocked only now: mpirun would inherit the mask (std leaves it to the child), and a
    // blocked SIGUSR1 would never reach its ranks. Still before any other thread starts, so
    // that every thread has them blocked and the relay's takes them. (A signal in the
    // microseconds since the spawn ends this launcher alone, as it would have without it.)
    match Relayed::block() {
        Ok(signals) => signals.relay_to(job.clone()),
        Err(e) => errln!("walker mpirun: warning: {e:#}; a signal ends this launcher alone"),
    }
    let (status, hard) = wait(&job)?;
    match exit_code(status, hard) {
        0 => Ok(()),
        code => Err(Quiet(code).into()),
    }
}

/// `mpirun`'s arguments and the walker command, split at the first `--`. Clap takes a `--`
/// that comes first itself, so a list without one is all command.
fn split(args: &[String]) -> Result<(&[String], &[String]), UsageError> {
    let (mpirun, command) = match args.iter().position(|a| a == "--") {
        Some(i) => (&args[..i], &args[i + 1..]),
        None => (&args[..0], args),
    };
    match command.first() {
        None => Err(UsageError(
            "no walker command after `--`: give one, e.g. `walker mpirun -np 2 -- train -c ppo`"
                .into(),
        )),
        Some(first) if first.starts_with('-') => Err(UsageError(format!(
            "`{}` is not a walker command: put `--` between mpirun's arguments and the walker \
             command, e.g. `walker mpirun -np 2 -- train -c ppo`",
            command.join(" ")
        ))),
        // Clap took a leading `--`, so `walker mpirun -- train -- …` reads as mpirun's `train`.
        Some(_) if mpirun.first().is_some_and(|a| !a.starts_with('-')) => Err(UsageError(format!(
            "mpirun's arguments `{}` do not start with an option: give them before the one \
             `--`, e.g. `walker mpirun -np 2 -- train -c ppo`",
            mpirun.join(" ")
        ))),
        Some(_) => Ok((mpirun, command)),
    }
}

/// Parses the ranks' command line here, once, with `cli` (walker's), so that a mistake is one
/// message rather than one per rank; `--help` prints the command's help. A launcher inside a
/// launcher is refused.
fn check_command(command: &[String], cli: clap::Command) -> anyhow::Result<()> {
    let line = std::iter::once("walker".to_string()).chain(command.iter().cloned());
    let matches = cli.try_get_matches_from(line).unwrap_or_else(|e| e.exit());
    if matches.subcommand_name() == Some("mpirun") {
        return Err(UsageError(
            "`walker mpirun -- mpirun …` would start a launcher on every rank: give the walker \
             command itself, e.g. `walker mpirun -np 2 -- train -c ppo`"
                .into(),
        )
        .into());
    }
    Ok(())
}

/// The running `mpirun` and what the launcher has done to it.
struct Job {
    child: Child,
    /// Its status, once reaped; no signal is sent after that (its pid may be reused).
    ended: Option<ExitStatus>,
    /// When the last SIGTERM, SIGINT or SIGHUP came.
    last_stop: Option<Instant>,
    /// Whether a stop "now" (SIGTERM) was relayed.
    hard: bool,
}

/// The signals the launcher relays, blocked in this thread and every thread started later.
struct Relayed(SigSet);

impl Relayed {
    fn block() -> anyhow::Result<Relayed> {
        let mut set = SigSet::empty();
        for s in [
            Signal::SIGTERM,
            Signal::SIGINT,
            Signal::SIGHUP,
            Signal::SIGUSR1,
            Signal::SIGUSR2,
        ] {
            set.add(s);
        }
        set.thread_block()
            .context("cannot block the signals the launcher relays")?;
        Ok(Relayed(set))
    }

    /// Takes the signals on a thread of their own and passes each on to `job`'s `mpirun`.
    /// (`std::process::Command` starts `mpirun` with no signal blocked.)
    fn relay_to(self, job: Arc<Mutex<Job>>) {
        std::thread::spawn(move || {
            while let Ok(signal) = self.0.wait() {
                let mut job = job.lock().unwrap_or_else(|e| e.into_inner());
                if job.ended.is_some() {
                    continue;
                }
                let sent = relay(&mut job, signal, Instant::now());
                let pid = nix::unistd::Pid::from_raw(job.child.id() as i32);
                // mpirun may have ended a moment ago; then there is no one left to tell.
                let _ = nix::sys::signal::kill(pid, sent);
                errln!("walker mpirun: {}", relay_line(signal, sent));
            }
        });
    }
}

/// The signal to send `mpirun` when the launcher receives `signal` at `now`.
fn relay(job: &mut Job, signal: Signal, now: Instant) -> Signal {
    match signal {
        Signal::SIGTERM | Signal::SIGINT | Signal::SIGHUP => {
            let again = job
                .last_stop
                .is_some_and(|t| now.duration_since(t) < HARD_STOP_WINDOW);
            job.last_stop = Some(now);
            if again || job.hard {
                job.hard = true;
                Signal::SIGTERM
            } else {
                Signal::SIGUSR1
            }
        }
        other => other,
    }
}

/// What the launcher says when it relays a signal.
fn relay_line(got: Signal, sent: Signal) -> String {
    match sent {
        Signal::SIGUSR1 if got != Signal::SIGUSR1 => format!(
            "{}: the ranks stop after the update in progress and checkpoint (SIGUSR1 to \
             mpirun); another signal within {} s stops them now",
            got.as_str(),
            HARD_STOP_WINDOW.as_secs()
        ),
        Signal::SIGTERM => format!(
            "{}: the ranks stop now; rank 0 writes the last completed update (SIGTERM to \
             mpirun)",
            got.as_str()
        ),
        other => format!("{} passed on to mpirun", other.as_str()),
    }
}

/// Waits for `mpirun` to end, reaping it under the lock the signal thread takes, so that no
/// signal goes to its pid once another process may have it.
fn wait(job: &Mutex<Job>) -> anyhow::Result<(ExitStatus, bool)> {
    loop {
        {
            let mut job = job.lock().unwrap_or_else(|e| e.into_inner());
            if let Some(status) = job.child.try_wait().context("cannot wait for mpirun")? {
                job.ended = Some(status);
                return Ok((status, job.hard));
            }
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The launcher's exit code: `mpirun`'s, 130 when a stop "now" made it abort (it exits 1
/// then, whatever the ranks did), 128 + N when a signal N killed it.
fn exit_code(status: ExitStatus, hard: bool) -> u8 {
    match (status.code(), status.signal()) {
        (Some(MPIRUN_ABORTED), _) if hard => 130,
        (Some(code), _) => u8::try_from(code).unwrap_or(1),
        (None, Some(signal)) => u8::try_from(128 + signal).unwrap_or(1),
        (None, None) => 1,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn strings(s: &str) -> Vec<String> {
        s.split_whitespace().map(String::from).collect()
    }

    /// `mpirun`'s arguments end at the first `--`; without one, all is the command (clap took
    /// a leading `--`); a command that starts with a flag or is empty is refused, saying how.
    #[test]
    fn arguments_split_at_the_first_double_dash() {
        let args = strings("-np 2 --mca btl tcp,self -- train -c ppo");
        let (m, c) = split(&args).unwrap();
        assert_eq!(m, strings("-np 2 --mca btl tcp,self"));
        assert_eq!(c, strings("train -c ppo"));
        let args = strings("train --seeds 1-2");
        assert_eq!(split(&args).unwrap(), (&[][..], &args[..]));
        let e = split(&strings("-np 2 train")).unwrap_err().0;
        assert!(e.contains("put `--` between"), "{e}");
        let e = split(&strings("-np 2 --")).unwrap_err().0;
        assert!(e.contains("no walker command"), "{e}");
        let e = split(&strings("train -- x")).unwrap_err().0;
        assert!(e.contains("do not start with an option"), "{e}");
    }

    /// The first stop signal asks for a stop after the update; another within the window
    /// (and every one after that) for a stop now; one after the window asks again; the user
    /// signals pass as they are.
    #[test]
    fn a_second_stop_signal_soon_after_the_first_stops_now() {
        let child = std::process::Command::new("true").spawn().unwrap();
        let mut job = Job {
            child,
            ended: None,
            last_stop: None,
            hard: false,
        };
        let t0 = Instant::now();
        let at = |s: u64| t0 + Duration::from_secs(s);
        assert_eq!(relay(&mut job, Signal::SIGUSR2, at(0)), Signal::SIGUSR2);
        assert_eq!(relay(&mut job, Signal::SIGTERM, at(0)), Signal::SIGUSR1);
        assert_eq!(relay(&mut job, Signal::SIGINT, at(6)), Signal::SIGUSR1);
        assert!(!job.hard);
        assert_eq!(relay(&mut job, Signal::SIGHUP, at(10)), Signal::SIGTERM);
        assert!(job.hard);
        assert_eq!(relay(&mut job, Signal::SIGTERM, at(100)), Signal::SIGTERM);
        assert_eq!(relay(&mut job, Signal::SIGUSR1, at(100)), Signal::SIGUSR1);
        job.child.wait().unwrap();
    }

    /// mpirun's status passes through, but its 1 after a stop now is the job's 130; a signal
    /// that killed it is 128 + N.
    #[test]
    fn the_exit_code_is_mpiruns_or_130_for_a_stop() {
        let exited = |code: i32| ExitStatus::from_raw(code << 8);
        assert_eq!(exit_code(exited(0), false), 0);
        assert_eq!(exit_code(exited(130), false), 130);
        assert_eq!(exit_code(exited(1), false), 1);
        assert_eq!(exit_code(exited(1), true), 130);
        assert_eq!(exit_code(exited(2), true), 2);
        assert_eq!(exit_code(ExitStatus::from_raw(9), false), 137);
    }
}
