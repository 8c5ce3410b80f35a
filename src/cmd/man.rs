//! `walker man [COMMAND]`: a man page (roff) on stdout from clap's own command tree: walker(1),
//! or walker-COMMAND(1) for one command, as git splits its pages. For example
//! `walker man > ~/.local/share/man/man1/walker.1`.
//!
//! Besides clap's sections, every page says what the exit codes mean, and walker(1) lists the
//! environment variables walker reads and a few examples (issue 27 #17).

use crate::error::UsageError;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The command whose page to print (default: walker's own page, which lists them).
    pub command: Option<String>,
}

/// EXIT STATUS, on every page.
const EXIT_STATUS: &str = r#".SH "EXIT STATUS"
.TP
\fB0\fR
Success.
.TP
\fB1\fR
The command failed while running (a diverged run, a file that could not be written).
.TP
\fB2\fR
Bad input: an unknown flag, a bad config, a missing or corrupt checkpoint or model.
.TP
\fB130\fR
Stopped by Ctrl\-C after saving its work (training writes a checkpoint to resume from).
"#;

/// ENVIRONMENT and EXAMPLES, on walker(1).
const ENVIRONMENT_AND_EXAMPLES: &str = r#".SH ENVIRONMENT
.TP
\fBNO_COLOR\fR
When set and not empty, the progress bar is drawn without colour.
.TP
\fBMUJOCO_GL\fR
The headless OpenGL backend of \fBrender\fR, \fBwatch\fR and \fBeval \-\-video\fR: \fBegl\fR or \fBosmesa\fR (\fB\-\-gl\fR overrides it).
.TP
\fBDISPLAY\fR
The X display that \fBwatch\fR opens its window on (\fBxvfb\-run \-a walker watch ...\fR gives it a virtual one).
.TP
\fBWALKER_GL_LIBRARY\fR
The OpenGL library file to load instead of the backend's usual one (libEGL.so.1, libOSMesa.so.8).
.SH EXAMPLES
.TP
\fBwalker train \-\-steps 200000\fR
Train PPO, the built-in default config, into runs/walker\-ppo/.
.TP
\fBwalker train \-\-config nac \-\-set nac.gamma=0.99 \-\-set run.envs=16\fR
Train a built-in config with two keys changed; the run's config.toml records them.
.TP
\fBwalker train \-\-seeds 1\-5 \-\-config ars\fR
Train five seeds of Augmented Random Search into a group.
.TP
\fBwalker eval runs/walker\-ppo \-\-checkpoints \-\-plot boxes.png\fR
Evaluate every checkpoint of a run and draw a box plot.
.TP
\fBwalker gait runs/charaja \-\-checkpoints \-\-plot gait.svg\fR
Measure the gait at every checkpoint of a run (contact, weight share, strides, symmetry, class) and plot each leg's use over training.
.TP
\fBwalker plot runs/walker\-ppo runs/walker\-nac \-o curves.png\fR
Draw two runs' training curves in one plot.
.TP
\fBwalker render runs/walker\-ppo \-o walk.mp4\fR
Render the trained policy walking.
.TP
\fBwalker watch runs/walker\-ppo\fR
Watch the run's newest checkpoint walk in a window, following the run as it trains.
"#;

/// Prints the page of `a.command`, or walker's own, from the command line's definition `cli`.
pub(crate) fn run(a: Args, mut cli: clap::Command) -> anyhow::Result<()> {
    let version: &'static str = Box::leak(cli.get_version().unwrap_or_default().into());
    // Built, so that clap's own `help` command is there to be found (walker(1) lists it).
    cli.build();
    let top = a.command.is_none();
    let cmd = match &a.command {
        None => cli,
        Some(name) => {
            let sub = cli.find_subcommand(name).cloned().ok_or_else(|| {
                let names: Vec<&str> = cli.get_subcommands().map(|s| s.get_name()).collect();
                UsageError(format!(
                    "no command `{name}`; walker's commands are {}",
                    names.join(", ")
                ))
            })?;
            // clap names are `&'static str`; this process prints one page and exits.
            let page: &'static str = Box::leak(format!("walker-{name}").into_boxed_str());
            sub.name(page).version(version)
        }
    };
    let mut out = Vec::new();
    clap_mangen::Man::new(cmd).render(&mut out)?;
    let mut page = String::from_utf8(out).expect("roff is text");
    let mut ours = EXIT_STATUS.to_string();
    if top {
        ours += ENVIRONMENT_AND_EXAMPLES;
    }
    // Before the version section, which clap_mangen writes last.
    let at = page.find(".SH VERSION").unwrap_or(page.len());
    page.insert_str(at, &ours);
    std::io::Write::write_all(&mut std::io::stdout(), page.as_bytes())?;
    Ok(())
}
