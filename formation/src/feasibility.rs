//! Warnings about a valid scenario that may still fail: what
//! `coordinator validate` prints and a sweep records per cell.

use crate::dynamics::Model;
use crate::route::Route;
use crate::scenario::Scenario;

/// Every warning of a valid scenario, each `path: message`.
pub fn warnings(_scenario: &Scenario, model: &Model, route: Option<&Route>) -> Vec<String> {
    route
        .and_then(|r| crate::agent::route_warning(&model.route, r))
        .map(|w| format!("virtual_agent.goal: {w}"))
        .into_iter()
        .collect()
}
