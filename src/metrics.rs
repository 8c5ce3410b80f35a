//! Per-update metrics: the CSV row, the writer, and the reward-curve plot.

use std::io::Write;
use std::path::{Path, PathBuf};

/// The columns a learner writes after the shared ones: a struct of f64 fields, each a
/// `metrics.csv` column of the same name. Declare one with [`learner_columns!`].
pub(crate) trait Columns {
    /// Column names, in order.
    const NAMES: &'static [&'static str];
    /// The values, in the order of [`Columns::NAMES`].
    fn values(&self) -> Vec<f64>;
}

/// Declares a learner's metrics struct: every field an `f64` column named after it, NaN by
/// default (a value the update did not compute), with [`Columns`] implemented from the one
/// field list.
macro_rules! learner_columns {
    ($(#[$m:meta])* $vis:vis struct $name:ident { $($(#[$fm:meta])* $field:ident),* $(,)? }) => {
        $(#[$m])*
        #[derive(Clone, Copy, Debug, PartialEq)]
        $vis struct $name {
            $($(#[$fm])* pub(crate) $field: f64,)*
        }
        impl Default for $name {
            fn default() -> Self {
                $name { $($field: f64::NAN,)* }
            }
        }
        impl $crate::metrics::Columns for $name {
            const NAMES: &'static [&'static str] = &[$(stringify!($field)),*];
            fn values(&self) -> Vec<f64> {
                vec![$(self.$field),*]
            }
        }
    };
}
pub(crate) use learner_columns;

/// One row of `metrics.csv`, one per update: the columns every learner shares, with the
/// learner's own columns between the returns and the timings.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct MetricsRow {
    pub update: u64,
    pub env_steps: u64,
    pub wall_seconds: f64,
    /// Episodes finished so far.
    pub episodes: u64,
    /// Over the last `return_window` finished episodes (NaN before the first).
    pub return_mean: f64,
    pub return_min: f64,
    pub return_max: f64,
    pub length_mean: f64,
    /// The learner's columns, in the order of its [`Columns::NAMES`].
    pub learner: Vec<f64>,
    /// Episodes ended by a diverging simulation so far.
    pub diverged: u64,
    /// Env steps per second over this update (collection and learning).
    pub steps_per_s: f64,
    /// Seconds of this update spent collecting (simulation and acting).
    pub sim_seconds: f64,
    /// Seconds of this update spent learning (GAE and the update).
    pub learn_seconds: f64,
    /// Seconds of this update spent exchanging collected data between MPI ranks (0 alone).
    pub comm_seconds: f64,
    /// The evaluation after this update, if one ran (`[run] eval_every`).
    pub eval: Option<Evaluation>,
}

/// One evaluation during training (`[run] eval_every`): deterministic episodes of the policy
/// as an update left it, on envs of their own.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Evaluation {
    /// Mean and population standard deviation of the episodes' returns.
    pub return_mean: f64,
    pub return_std: f64,
    /// Mean episode length in env steps.
    pub length_mean: f64,
}

impl Evaluation {
    /// The columns [`Evaluation::values`] fills, after all the others when evaluation is on;
    /// a row without an evaluation leaves them empty.
    pub(crate) const COLUMNS: [&'static str; 3] =
        ["eval_return_mean", "eval_return_std", "eval_length_mean"];

    pub(crate) fn values(&self) -> [f64; 3] {
        [self.return_mean, self.return_std, self.length_mean]
    }
}

/// The shared columns before the learner's.
const LEADING: &str =
    "update,env_steps,wall_seconds,episodes,return_mean,return_min,return_max,length_mean";
/// The shared columns after the learner's.
const TRAILING: &str = "diverged,steps_per_s,sim_seconds,learn_seconds,comm_seconds";

/// The CSV header for a learner with the columns `learner`, ending with
/// [`Evaluation::COLUMNS`] when the run `evaluates`.
pub(crate) fn header(learner: &[&str], evaluates: bool) -> String {
    let mut h = LEADING.to_string();
    for c in learner {
        h.push(',');
        h.push_str(c);
    }
    h.push(',');
    h.push_str(TRAILING);
    if evaluates {
        for c in Evaluation::COLUMNS {
            h.push(',');
            h.push_str(c);
        }
    }
    h
}

impl MetricsRow {
    /// The row as a line of [`header`]'s columns (with the evaluation's when the run
    /// `evaluates`: empty in a row without one).
    pub(crate) fn to_csv(&self, evaluates: bool) -> String {
        use std::fmt::Write;
        let mut line = format!(
            "{},{},{:.3},{},{},{},{},{}",
            self.update,
            self.env_steps,
            self.wall_seconds,
            self.episodes,
            self.return_mean,
            self.return_min,
            self.return_max,
            self.length_mean,
        );
        for v in &self.learner {
            write!(line, ",{v}").expect("writing to a String");
        }
        write!(
            line,
            ",{},{:.1},{:.4},{:.4},{:.4}",
            self.diverged,
            self.steps_per_s,
            self.sim_seconds,
            self.learn_seconds,
            self.comm_seconds
        )
        .expect("writing to a String");
        if evaluates {
            match &self.eval {
                Some(e) => {
                    for v in e.values() {
                        write!(line, ",{v}").expect("writing to a String");
                    }
                }
                None => line.push_str(&",".repeat(Evaluation::COLUMNS.len())),
            }
        }
        line
    }
}

/// Appends rows to `metrics.csv` and keeps `curve.svg` up to date.
pub(crate) struct MetricsWriter {
    csv: PathBuf,
    svg: PathBuf,
    title: String,
    curve: Vec<(f64, f64)>,
    /// Whether rows carry the evaluation's columns.
    evaluates: bool,
}

impl MetricsWriter {
    /// Opens (or creates) the run's metrics. On resume, rows after `keep_through` are dropped:
    /// they were written after the checkpoint and will be produced again.
    /// `columns` are the learner's own, and the evaluation's follow when the run `evaluates`
    /// (see [`header`]).
    pub(crate) fn open(
        run_dir: &Path,
        title: &str,
        (columns, evaluates): (&[&str], bool),
        keep_through: Option<u64>,
    ) -> std::io::Result<Self> {
        let csv = run_dir.join("metrics.csv");
        let mut curve = Vec::new();
        let head = header(columns, evaluates);
        let names: Vec<&str> = head.split(',').collect();
        let mut lines = vec![head.clone()];
        if let (Some(keep), Ok(text)) = (keep_through, std::fs::read_to_string(&csv)) {
            let mut rows = text.lines();
            let old: Vec<&str> = rows.next().unwrap_or("").split(',').collect();
            // A file written by an older walker may name its columns otherwise: its rows are
            // kept by column name, NaN where it has no such column.
            let position: Vec<Option<usize>> = names
                .iter()
                .map(|n| old.iter().position(|o| o == n))
                .collect();
            for line in rows {
                let cols: Vec<&str> = line.split(',').collect();
                let update: u64 = match cols.first().and_then(|u| u.parse().ok()) {
                    Some(u) => u,
                    None => continue,
                };
                if update > keep {
                    break;
                }
                let row: Vec<&str> = position
                    .iter()
                    .map(|p| p.and_then(|i| cols.get(i).copied()).unwrap_or("NaN"))
                    .collect();
                if let (Ok(s), Ok(r)) = (row[1].parse::<f64>(), row[4].parse::<f64>()) {
                    if r.is_finite() {
                        curve.push((s, r));
                    }
                }
                lines.push(if old == names {
                    line.to_string()
                } else {
                    row.join(",")
                });
            }
        }
        let mut text = lines.join("\n");
        text.push('\n');
        crate::checkpoint::write_atomic(&csv, text.as_bytes())?;
        Ok(MetricsWriter {
            csv,
            svg: run_dir.join("curve.svg"),
            title: title.to_string(),
            curve,
            evaluates,
        })
    }

    /// Appends a row (flushed at once, so a crash loses nothing) and, every `plot_every` rows
    /// or when `force`, redraws the curve.
    pub(crate) fn push(&mut self, row: &MetricsRow, force_plot: bool) -> std::io::Result<()> {
        let mut f = std::fs::OpenOptions::new().append(true).open(&self.csv)?;
        // One write for the whole row, so a reader never sees a row without its line end
        // unless the write itself was cut short.
        let mut line = row.to_csv(self.evaluates);
        line.push('\n');
        f.write_all(line.as_bytes())?;
        if row.return_mean.is_finite() {
            self.curve.push((row.env_steps as f64, row.return_mean));
        }
        if force_plot || row.update.is_multiple_of(10) {
            self.plot()?;
        }
        Ok(())
    }

    /// Draws `curve.svg`: recent mean return against env steps.
    pub(crate) fn plot(&self) -> std::io::Result<()> {
        let series = [(self.title.as_str(), self.curve.as_slice())];
        let lines = crate::figure::Lines {
            series: &series,
            x: "env steps",
            y: "mean return (recent episodes)",
            caption: "training return",
            x_format: steps_label,
        };
        let svg = crate::figure::encode(&lines, crate::figure::Format::Svg)
            .map_err(std::io::Error::other)?;
        crate::checkpoint::write_atomic(&self.svg, &svg)
    }
}

/// A step count for an axis: 250000 → "250k", 1500000 → "1.5M".
pub(crate) fn steps_label(x: f64) -> String {
    if x.abs() >= 1e6 {
        format!("{}M", (x / 1e6 * 100.0).round() / 100.0)
    } else if x.abs() >= 1e3 {
        format!("{}k", (x / 1e3).round())
    } else {
        format!("{x:.0}")
    }
}

/// How a checkpoint is named in a figure, from its file stem and env steps: a periodic
/// `step-…` checkpoint by its steps alone (`102k`), any other by name and steps
/// (`final (1M)`). One rule for eval's box plots and render's tiles (issue 27 #19).
pub(crate) fn checkpoint_label(stem: &str, env_steps: u64) -> String {
    let steps = steps_label(env_steps as f64);
    if stem.starts_with("step-") {
        steps
    } else {
        format!("{stem} ({steps})")
    }
}

/// Reads two columns of a run's `metrics.csv` as (x, y) points, skipping rows whose y is not
/// finite (no episode finished yet).
pub(crate) fn read_xy(run_dir: &Path, x: &str, y: &str) -> anyhow::Result<Vec<(f64, f64)>> {
    Ok(read_columns(run_dir, &[x, y])?
        .into_iter()
        .filter(|r| r[1].is_finite())
        .map(|r| (r[0], r[1]))
        .collect())
}

/// The largest metrics.csv walker reads: a run of 10⁷ updates writes about 2 GB; 4 GiB is
/// past any real run and below what a machine can hold as text.
const MAX_METRICS_BYTES: u64 = 4 << 30;

/// Reads the named columns of a run's `metrics.csv`, one `Vec` (in the order of `names`) per
/// row. The whole file is checked ([`parse_columns`]), not only the columns asked for.
pub(crate) fn read_columns(run_dir: &Path, names: &[&str]) -> anyhow::Result<Vec<Vec<f64>>> {
    let path = run_dir.join("metrics.csv");
    let cannot = |e: &dyn std::fmt::Display| {
        anyhow::anyhow!(
            "cannot read {}: {e} (is it a walker run directory?)",
            path.display()
        )
    };
    let meta = std::fs::metadata(&path).map_err(|e| cannot(&e))?;
    if !meta.is_file() {
        return Err(crate::error::UsageError(format!(
            "{}: not a regular file; a run's metrics.csv is a file its training wrote",
            path.display()
        ))
        .into());
    }
    if meta.len() > MAX_METRICS_BYTES {
        return Err(crate::error::UsageError(format!(
            "{}: {} bytes is larger than any run's metrics ({MAX_METRICS_BYTES} at most)",
            path.display(),
            meta.len()
        ))
        .into());
    }
    let text = std::fs::read_to_string(&path).map_err(|e| cannot(&e))?;
    parse_columns(&text, &path, names)
}

/// The named columns of a metrics.csv's `text` (read from `path`, for messages), checked
/// whole as walker writes it: a header of distinct names holding `update` and `env_steps`,
/// then rows of exactly as many numbers (the evaluation's columns empty, read as NaN, in a row
/// without an evaluation), `update` counting up and `env_steps` never down, each
/// row ended by a newline. A row cut short (a truncated file, or a copy taken mid-write), a
/// stray field or an edited value is refused with its line, not plotted.
pub(crate) fn parse_columns(
    text: &str,
    path: &Path,
    names: &[&str],
) -> anyhow::Result<Vec<Vec<f64>>> {
    let bad = |line: usize, why: String| -> anyhow::Error {
        crate::error::UsageError(format!(
            "{}, line {line}: {why}; a run writes whole rows, so the file is truncated or was \
             edited (if its training is running, try again after its next update; else plot \
             another run)",
            path.display()
        ))
        .into()
    };
    let mut lines = text.split_inclusive('\n');
    let first = lines.next().unwrap_or("");
    let header: Vec<&str> = first.trim_end_matches(['\n', '\r']).split(',').collect();
    if !first.ends_with('\n') || header.iter().any(|h| h.is_empty()) {
        return Err(bad(1, "the header is empty or cut short".into()));
    }
    for (i, h) in header.iter().enumerate() {
        if header[..i].contains(h) {
            return Err(bad(1, format!("the header names `{h}` twice")));
        }
    }
    let position = |name: &str| header.iter().position(|h| *h == name);
    let (Some(update_col), Some(steps_col)) = (position("update"), position("env_steps")) else {
        return Err(bad(
            1,
            format!(
                "the header ({}) has no `update` and `env_steps` columns: not a walker metrics file",
                short(&header.join(","))
            ),
        ));
    };
    let cols = names
        .iter()
        .map(|name| {
            position(name).ok_or_else(|| {
                anyhow::anyhow!(
                    "{}: no `{name}` column (its columns: {})",
                    path.display(),
                    header.join(", ")
                )
            })
        })
        .collect::<anyhow::Result<Vec<usize>>>()?;
    let mut rows = Vec::new();
    let mut last: Option<(u64, u64)> = None;
    let mut values = Vec::with_capacity(header.len());
    for (i, raw) in lines.enumerate() {
        let n = i + 2;
        if !raw.ends_with('\n') {
            return Err(bad(
                n,
                format!(
                    "the last row ({}) is cut short: it has no line end",
                    short(raw)
                ),
            ));
        }
        let line = raw.trim_end_matches(['\n', '\r']);
        let fields: Vec<&str> = line.split(',').collect();
        if fields.len() != header.len() {
            return Err(bad(
                n,
                format!(
                    "{} fields where the header has {}",
                    fields.len(),
                    header.len()
                ),
            ));
        }
        values.clear();
        for (f, name) in fields.iter().zip(&header) {
            // A row without an evaluation leaves the evaluation's columns empty: not a number.
            if f.is_empty() && Evaluation::COLUMNS.contains(name) {
                values.push(f64::NAN);
                continue;
            }
            let v: f64 = f
                .parse()
                .map_err(|_| bad(n, format!("`{name}` = {:?} is not a number", short(f))))?;
            values.push(v);
        }
        let whole = |c: usize| fields[c].parse::<u64>().ok();
        let (Some(update), Some(steps)) = (whole(update_col), whole(steps_col)) else {
            return Err(bad(
                n,
                "`update` and `env_steps` must be whole numbers".into(),
            ));
        };
        if let Some((u, s)) = last {
            if update <= u || steps < s {
                return Err(bad(
                    n,
                    format!(
                        "update {update} at {steps} env steps follows update {u} at {s}: rows \
                         must count up"
                    ),
                ));
            }
        }
        last = Some((update, steps));
        rows.push(cols.iter().map(|&c| values[c]).collect());
    }
    Ok(rows)
}

/// `s`, cut to 40 characters for a message.
fn short(s: &str) -> String {
    let s = s.trim_end_matches(['\n', '\r']);
    match s.char_indices().nth(40) {
        Some((i, _)) => format!("{}…", &s[..i]),
        None => s.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = "update,env_steps,return_mean,approx_kl\n1,2048,3.5,0.01\n2,4096,NaN,0.02\n3,6144,-12.25,inf\n";

    fn path() -> &'static Path {
        Path::new("runs/r/metrics.csv")
    }

    /// Issue 28 (a regression from December): a file cut anywhere but at a line end is
    /// refused naming the file and the line; cut at a line end, it is the rows before the cut.
    #[test]
    fn issue_28_a_row_cut_mid_number_is_refused() {
        for cut in 0..GOOD.len() {
            let t = &GOOD[..cut];
            match parse_columns(t, path(), &["env_steps", "return_mean"]) {
                Ok(rows) => {
                    assert!(t.ends_with('\n'), "{cut}: {t:?} was read");
                    assert_eq!(rows.len(), t.lines().count() - 1);
                }
                Err(e) => {
                    let e = e.to_string();
                    assert!(
                        e.contains("runs/r/metrics.csv, line") && e.contains("truncated"),
                        "{e}"
                    );
                    let at_row_end = t.ends_with('\n') && t.lines().count() > 1;
                    assert!(!at_row_end, "{cut}: refused {t:?}: {e}");
                }
            }
        }
        let rows = parse_columns(GOOD, path(), &["return_mean"]).unwrap();
        assert_eq!(rows.len(), 3);
        assert!(rows[1][0].is_nan());
        for (text, words) in [
            ("update,env_steps\n1,2\n1,3\n", "count up"),
            ("update,env_steps\n2,20\n3,10\n", "count up"),
            ("update,env_steps\n1,2,3\n", "3 fields"),
            ("update,env_steps\n1\n", "1 fields"),
            ("update,env_steps\n1,2.5\n", "whole numbers"),
            ("update,env_steps\n1,x\n", "not a number"),
            ("update,env_steps\n\n", "1 fields"),
            ("update,update\n1,2\n", "twice"),
            ("a,b\n1,2\n", "not a walker metrics file"),
            ("", "header"),
        ] {
            let e = parse_columns(text, path(), &[]).unwrap_err().to_string();
            assert!(e.contains(words), "{text:?}: {e}");
            assert!(e.contains("metrics.csv"), "{e}");
        }
    }

    /// With evaluation on, the header ends with its columns and a row without one leaves
    /// them empty, which the reader takes as NaN; empty anywhere else is still refused, and
    /// without evaluation the header and rows are as before.
    #[test]
    fn evaluation_columns_are_empty_without_an_evaluation() {
        let mut row = MetricsRow {
            update: 1,
            env_steps: 64,
            wall_seconds: 0.5,
            episodes: 2,
            return_mean: 10.5,
            return_min: 9.0,
            return_max: 12.0,
            length_mean: 30.0,
            learner: vec![0.25],
            diverged: 0,
            steps_per_s: 128.0,
            sim_seconds: 0.25,
            learn_seconds: 0.25,
            comm_seconds: 0.0,
            eval: None,
        };
        let plain = header(&["kl"], false);
        assert!(plain.ends_with(",kl,diverged,steps_per_s,sim_seconds,learn_seconds,comm_seconds"));
        assert_eq!(
            row.to_csv(false).split(',').count(),
            plain.split(',').count()
        );
        let head = header(&["kl"], true);
        assert_eq!(
            head,
            format!("{plain},eval_return_mean,eval_return_std,eval_length_mean")
        );
        let without = row.to_csv(true);
        assert!(without.ends_with(",0.0000,,,"), "{without}");
        row.update = 2;
        row.env_steps = 128;
        row.eval = Some(Evaluation {
            return_mean: 250.5,
            return_std: 3.25,
            length_mean: 120.0,
        });
        let with = row.to_csv(true);
        assert!(with.ends_with(",250.5,3.25,120"), "{with}");
        let text = format!("{head}\n{without}\n{with}\n");
        let names = ["env_steps", "eval_return_mean", "eval_length_mean"];
        let rows = parse_columns(&text, path(), &names).unwrap();
        assert!(rows[0][1].is_nan() && rows[0][2].is_nan());
        assert_eq!(rows[1], [128.0, 250.5, 120.0]);
        let holed = text.replacen(",10.5,", ",,", 1);
        let e = parse_columns(&holed, path(), &names)
            .unwrap_err()
            .to_string();
        assert!(e.contains("`return_mean` = \"\" is not a number"), "{e}");
    }

    /// Property: random edits of a real file (bytes replaced by digits, separators, letters
    /// or line ends; bytes dropped or doubled) never panic; every file read has only
    /// complete rows of the header's width, and every refusal names the file.
    #[test]
    fn the_reader_reads_whole_rows_or_refuses() {
        use crate::rng::{Rng, Stream};
        let mut rng = Rng::new(28, Stream::Eval, 1);
        let alphabet = b"0123456789,.\n-eNa ";
        for _ in 0..3000 {
            let mut bytes = GOOD.as_bytes().to_vec();
            for _ in 0..=rng.below(3) {
                let i = rng.below(bytes.len() as u64) as usize;
                match rng.below(3) {
                    0 => bytes[i] = alphabet[rng.below(alphabet.len() as u64) as usize],
                    1 => {
                        bytes.remove(i);
                    }
                    _ => bytes.insert(i, bytes[i]),
                }
                if bytes.is_empty() {
                    break;
                }
            }
            let text = String::from_utf8_lossy(&bytes).into_owned();
            match parse_columns(&text, path(), &["env_steps", "return_mean"]) {
                Ok(rows) => {
                    assert!(text.ends_with('\n'), "{text:?}");
                    let width = text.lines().next().unwrap().split(',').count();
                    assert!(
                        text.lines().all(|l| l.split(',').count() == width),
                        "{text:?}"
                    );
                    assert_eq!(rows.len(), text.lines().count() - 1);
                }
                Err(e) => assert!(e.to_string().contains("runs/r/metrics.csv"), "{e}"),
            }
        }
    }
}
