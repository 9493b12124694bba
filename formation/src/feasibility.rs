//! Warnings about a valid scenario that may still fail: what
//! `coordinator validate` prints and a sweep records per cell.

use crate::dynamics::Model;
use crate::obstacle::Obstacle;
use crate::route::Route;
use crate::scenario::Scenario;

/// Every warning of a valid scenario, each `path: message`.
pub fn warnings(scenario: &Scenario, model: &Model, route: Option<&Route>) -> Vec<String> {
    let mut out: Vec<String> = gap_warnings(scenario, model);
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
