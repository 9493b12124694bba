//! Per-cell figures of a sweep's rows: `summary.csv`.

use super::{Row, Verdict};

/// One cell's runs, summarised.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct CellSummary {
    /// The cell's index.
    pub cell: usize,
    /// Its varied values, `[path, value]`.
    pub values: Vec<(String, serde_json::Value)>,
    /// Runs recorded.
    pub runs: usize,
    /// Runs per verdict, in [`VERDICTS`] order.
    pub verdicts: Vec<usize>,
    /// Share of runs that reached the goal without a collision.
    pub success_rate: f64,
    /// Median and largest time to goal over the runs that got there (s).
    pub time_to_goal_s: Spread,
    /// Median and largest robot-robot plus robot-obstacle collisions.
    pub collisions: Spread,
    /// Median and smallest closest robot-robot distance (m).
    pub min_robot_distance: Spread,
    /// Median and smallest closest robot-obstacle clearance (m).
    pub min_obstacle_clearance: Spread,
    /// Median and largest final side CV.
    pub final_side_cv: Spread,
    /// Every distinct warning of the cell's runs.
    pub warnings: Vec<String>,
}

/// The verdicts in the order of [`CellSummary::verdicts`].
pub const VERDICTS: [Verdict; 6] = [
    Verdict::Reached,
    Verdict::Collision,
    Verdict::Stalled,
    Verdict::MaxTicks,
    Verdict::Invalid,
    Verdict::Panicked,
];

/// A figure's median and worst value over a cell's runs (`None` if no run
/// has it).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Spread {
    /// The median (the mean of the middle two for an even count).
    pub median: Option<f64>,
    /// The worst: the largest, or the smallest for a distance.
    pub worst: Option<f64>,
}

impl Spread {
    /// The spread of `xs`; `low_is_worse` for distances.
    pub fn of(mut xs: Vec<f64>, low_is_worse: bool) -> Spread {
        xs.retain(|x| !x.is_nan());
        if xs.is_empty() {
            return Spread {
                median: None,
                worst: None,
            };
        }
        xs.sort_by(f64::total_cmp);
        let n = xs.len();
        let median = if n % 2 == 1 {
            xs[n / 2]
        } else {
            0.5 * (xs[n / 2 - 1] + xs[n / 2])
        };
        let worst = if low_is_worse { xs[0] } else { xs[n - 1] };
        Spread {
            median: Some(median),
            worst: Some(worst),
        }
    }
}

/// The cells of `rows` (any order), by cell index.
pub fn summarize(rows: &[Row]) -> Vec<CellSummary> {
    let mut by_cell: std::collections::BTreeMap<usize, Vec<&Row>> = Default::default();
    for r in rows {
        by_cell.entry(r.cell).or_default().push(r);
    }
    by_cell
        .into_iter()
        .map(|(cell, runs)| cell_summary(cell, &runs))
        .collect()
}

fn cell_summary(cell: usize, runs: &[&Row]) -> CellSummary {
    let figure = |f: &dyn Fn(&Row) -> Option<f64>, low: bool| {
        Spread::of(runs.iter().filter_map(|r| f(r)).collect(), low)
    };
    let verdicts: Vec<usize> = VERDICTS
        .iter()
        .map(|v| runs.iter().filter(|r| r.verdict == *v).count())
        .collect();
    let mut warnings: Vec<String> = runs.iter().flat_map(|r| r.warnings.clone()).collect();
    warnings.sort();
    warnings.dedup();
    CellSummary {
        cell,
        values: runs[0].values.clone(),
        runs: runs.len(),
        success_rate: verdicts[0] as f64 / runs.len() as f64,
        verdicts,
        time_to_goal_s: figure(&|r| r.time_to_goal_s, false),
        collisions: figure(
            &|r| Some((r.collisions_robot_robot? + r.collisions_robot_obstacle?) as f64),
            false,
        ),
        min_robot_distance: figure(&|r| r.min_robot_distance, true),
        min_obstacle_clearance: figure(&|r| r.min_obstacle_clearance, true),
        final_side_cv: figure(&|r| r.final_side_cv, false),
        warnings,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_and_worst() {
        let s = Spread::of(vec![3.0, 1.0, 2.0, 10.0], false);
        assert_eq!(s.median, Some(2.5));
        assert_eq!(s.worst, Some(10.0));
        let d = Spread::of(vec![0.3, 0.1, 0.2], true);
        assert_eq!((d.median, d.worst), (Some(0.2), Some(0.1)));
        assert_eq!(Spread::of(vec![], true).median, None);
    }
}
