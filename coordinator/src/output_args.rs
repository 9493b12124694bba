//! The output flags shared by `simulate` and `run` (`--force`,
//! `--trace-every`, `--max-output-gb`) and the exit codes of output errors;
//! their own module so that both commands use them without depending on
//! each other.

use crate::exit;
use crate::failure::Failure;
use formation::output::{OutputError, OutputOptions};

/// How a run writes its output directory (`simulate` and `run`).
#[derive(Debug, Clone, clap::Args)]
pub struct OutputArgs {
    /// Reuse a non-empty --out: remove the files an earlier run wrote there
    /// (metrics.json, trace.csv, ticks.csv, scenario.json, run.mcap,
    /// pids.json, run.rrd and the figures in plots/). A directory holding
    /// anything else is still refused, and those files are left alone.
    #[arg(long)]
    pub force: bool,
    /// Write the rows of trace.csv and ticks.csv only every K ticks (the
    /// trace digest still covers every tick).
    #[arg(long, value_name = "K", default_value_t = 1,
        value_parser = clap::value_parser!(u64).range(1..))]
    pub trace_every: u64,
    /// Refuse a run whose trace.csv and ticks.csv are estimated above this
    /// many gigabytes (10^9 bytes) before it starts (exit 2).
    #[arg(long, value_name = "GB", default_value_t = 10.0, value_parser = positive_gb)]
    pub max_output_gb: f64,
}

impl OutputArgs {
    /// The output options of a run, with or without `trace.csv`.
    pub fn options(&self, trace: bool) -> OutputOptions {
        OutputOptions {
            trace,
            ticks: true,
            trace_every: self.trace_every,
            force: self.force,
            max_output_bytes: Some((self.max_output_gb * 1e9).min(u64::MAX as f64) as u64),
        }
    }
}

/// Parses `--max-output-gb`: a positive number of gigabytes.
fn positive_gb(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v > 0.0 && !v.is_nan() => Ok(v),
        _ => Err(format!(
            "`{s}` is not a positive number of gigabytes (for example 50)"
        )),
    }
}

/// The exit code of an output error: 2 for the user's values (a run too
/// large, a bad `--trace-every`), 3 for the directory.
pub fn output_failure(e: OutputError) -> Failure {
    let code = if e.is_invalid_input() {
        exit::INVALID_INPUT
    } else {
        exit::OUTPUT
    };
    Failure::new(code, e)
}
