//! `render-run`: draws a run's figures, or the design map, from the command line.
//!
//! ```text
//! render-run OUT_DIR [--png] [--mcap]
//! render-run --design-map FILE [--kv START:END:COUNT] [--varsigma START:END:COUNT]
//! ```
//!
//! Exit codes: 0 success, 1 the figures could not be made, 2 bad arguments.

use plots::{design_map_plot, render_run, write_mcap, PlotOptions, Range};
use std::path::PathBuf;
use std::process::ExitCode;

const USAGE: &str = "usage: render-run OUT_DIR [--png] [--mcap]\n       \
render-run --design-map FILE [--kv START:END:COUNT] [--varsigma START:END:COUNT]";

fn parse_range(name: &str, s: &str) -> Result<Range, String> {
    let parts: Vec<&str> = s.split(':').collect();
    let bad = || format!("{name}: expected START:END:COUNT, got {s:?}");
    if parts.len() != 3 {
        return Err(bad());
    }
    Ok(Range {
        start: parts[0].parse().map_err(|_| bad())?,
        end: parts[1].parse().map_err(|_| bad())?,
        count: parts[2].parse().map_err(|_| bad())?,
    })
}

enum Command {
    Run {
        dir: PathBuf,
        png: bool,
        mcap: bool,
    },
    DesignMap {
        file: PathBuf,
        kv: Range,
        varsigma: Range,
    },
}

fn parse(args: &[String]) -> Result<Command, String> {
    let mut dir = None;
    let mut design = None;
    let (mut png, mut mcap) = (false, false);
    let mut kv = Range {
        start: 1.05,
        end: 2.5,
        count: 60,
    };
    let mut varsigma = Range {
        start: 1.05,
        end: 2.5,
        count: 60,
    };
    let mut it = args.iter();
    while let Some(a) = it.next() {
        let mut value = |flag: &str| {
            it.next()
                .cloned()
                .ok_or_else(|| format!("{flag} needs a value"))
        };
        match a.as_str() {
            "--png" => png = true,
            "--mcap" => mcap = true,
            "--design-map" => design = Some(PathBuf::from(value("--design-map")?)),
            "--kv" => kv = parse_range("--kv", &value("--kv")?)?,
            "--varsigma" => varsigma = parse_range("--varsigma", &value("--varsigma")?)?,
            "-h" | "--help" => return Err(String::new()),
            s if s.starts_with('-') => return Err(format!("unknown option {s}")),
            s if dir.is_none() => dir = Some(PathBuf::from(s)),
            s => return Err(format!("unexpected argument {s}")),
        }
    }
    match (design, dir) {
        (Some(file), None) => Ok(Command::DesignMap { file, kv, varsigma }),
        (None, Some(dir)) => Ok(Command::Run { dir, png, mcap }),
        (Some(_), Some(_)) => Err("give either OUT_DIR or --design-map, not both".into()),
        (None, None) => Err("missing OUT_DIR".into()),
    }
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        // Colour only on a terminal, as the coordinator's logs.
        .with_ansi(
            std::io::IsTerminal::is_terminal(&std::io::stderr())
                && std::env::var_os("NO_COLOR").is_none(),
        )
        .init();
    let args: Vec<String> = std::env::args().skip(1).collect();
    let cmd = match parse(&args) {
        Ok(c) => c,
        Err(e) => {
            if !e.is_empty() {
                eprintln!("render-run: {e}");
            }
            eprintln!("{USAGE}");
            return ExitCode::from(2);
        }
    };
    let result = match cmd {
        Command::Run { dir, png, mcap } => {
            render_run(&dir, &PlotOptions { png }).and_then(|files| {
                for f in &files {
                    println!("{}", f.display());
                }
                if mcap {
                    println!("{}", write_mcap(&dir)?.display());
                }
                Ok(())
            })
        }
        Command::DesignMap { file, kv, varsigma } => {
            design_map_plot(&file, kv, varsigma).map(|()| println!("{}", file.display()))
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(plots::PlotError::Invalid { name, message }) => {
            eprintln!("render-run: invalid {name}: {message}");
            ExitCode::from(2)
        }
        Err(e) => {
            eprintln!("render-run: {e}");
            ExitCode::from(1)
        }
    }
}
