//! Warnings about a valid scenario that may still fail: what
//! `coordinator validate` prints and a sweep records per cell.

use crate::dynamics::Model;
use crate::obstacle::Obstacle;
use crate::route::Route;
use crate::scenario::Scenario;

/// Every warning of a valid scenario, each `path: message`.
pub fn warnings(scenario: &Scenario, model: &Model, route: Option<&Route>) -> Vec<String> {
    let mut out: Vec<String> = gap_warnings(scenario, model);
    out.extend(pair_gap_warnings(scenario, model));
    out.extend(
        route
            .and_then(|r| crate::agent::route_warning(&model.route, r))
            .map(|w| format!("virtual_agent.goal: {w}")),
    );
    out
}

/// The width a passage's gap needs for the formation to squeeze through:
/// a robot's centre [`crate::route::RouteSettings::pull_clearance`] from
/// each side, where the wall pushes it harder than the FPF's strongest
/// pull can bring it on (and never less than a robot's diameter).
pub fn squeeze_width(model: &Model) -> f64 {
    (2.0 * model.route.pull_clearance).max(2.0 * model.robot_radius)
}

/// A warning for each passage whose gap is narrower than [`squeeze_width`].
fn gap_warnings(scenario: &Scenario, model: &Model) -> Vec<String> {
    let need = squeeze_width(model);
    scenario
        .obstacles
        .iter()
        .enumerate()
        .filter_map(|(k, o)| match o {
            Obstacle::Passage { gap, .. } if *gap < need => Some(format!(
                "obstacles[{k}].gap: {gap} m is narrower than the {need:.3} m the formation needs to squeeze through (each robot's centre {:.3} m from both sides, within which the wall pushes harder than the FPF pulls): the robots may stall at it, or the route goes round the wall",
                model.route.pull_clearance
            )),
            _ => None,
        })
        .collect()
}

/// How many narrow gaps between obstacles are named one by one.
const GAPS_NAMED: usize = 8;

/// A warning for each pair of obstacles that leave a gap between them
/// narrower than [`squeeze_width`] (the narrowest [`GAPS_NAMED`], then a
/// count). Not refused, unlike a passage's own gap: obstacles that nearly
/// touch may be meant as one wall, and the route planner goes round them.
fn pair_gap_warnings(scenario: &Scenario, model: &Model) -> Vec<String> {
    let need = squeeze_width(model);
    let gaps = crate::route::narrow_gaps(&scenario.obstacles, need);
    let diameter = 2.0 * model.robot_radius;
    let mut out: Vec<String> = gaps
        .iter()
        .take(GAPS_NAMED)
        .map(|&(i, j, w)| {
            let what = if w < diameter {
                format!("narrower than a robot ({diameter:.3} m): no robot passes between them")
            } else {
                format!("narrower than the {need:.3} m the formation needs to squeeze through: the robots may stall there, or the route goes round")
            };
            format!("obstacles[{i}], obstacles[{j}]: the gap between them is {w:.3} m, {what}")
        })
        .collect();
    if gaps.len() > GAPS_NAMED {
        out.push(format!(
            "obstacles: {} more pairs leave gaps narrower than {need:.3} m",
            gaps.len() - GAPS_NAMED
        ));
    }
    out
}
