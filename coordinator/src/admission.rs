//! Report admission: the checks every report passes before its state
//! enters the next snapshot. Pure: no transport, no clock.
//!
//! A report is dropped silently when it is stale (another incarnation, an
//! earlier tick, not a step), and makes its robot quarantined when it lies:
//! another robot's id on this robot's channel, a tick or scenario other
//! than the run's, a non-finite state, or a step no robot could make in
//! one tick ([`Reach`]).

use formation::{AgentState, Model};
use ipc_types::{Report, ReportKind, PROTOCOL_VERSION};
use runtime::report_state;

/// Bounds on what a robot can physically do in one tick.
#[derive(Debug, Clone, Copy)]
pub struct Reach {
    dt: f64,
    /// Largest force from fields and repulsions (all sources at contact).
    force: f64,
    damping: f64,
    max_speed: Option<f64>,
    /// The safety filter is on.
    safety: bool,
}

impl Reach {
    /// The bounds of `model` with `capacity` robots.
    pub fn new(model: &Model, capacity: usize) -> Reach {
        let peak = |f: &dyn Fn(f64) -> f64, span: f64| {
            (0..=4000)
                .map(|k| f(span * k as f64 / 4000.0).abs())
                .fold(0.0, f64::max)
        };
        let fpf = peak(&|d| model.fpf.radial_force(d), 60.0 / model.fpf.s1);
        let rr = peak(
            &|d| model.robot_repulsion.magnitude(d),
            20.0 / model.robot_repulsion.s,
        );
        let ro = peak(
            &|d| model.obstacle_repulsion.magnitude(d),
            20.0 / model.obstacle_repulsion.s,
        );
        let force =
            fpf + rr * capacity.saturating_sub(1) as f64 + ro * model.obstacles.len() as f64;
        Reach {
            dt: model.dt,
            force,
            damping: model.damping,
            max_speed: model.robot_max_speed,
            safety: model.safety_radius.is_some(),
        }
    }

    /// Why a step from `old` to `new` is physically impossible, if it is.
    pub fn violation(&self, old: AgentState, va: AgentState, new: AgentState) -> Option<String> {
        // Semi-implicit Euler: the new position follows from the new velocity exactly.
        let expected = old.pos + new.vel * self.dt;
        if expected != new.pos {
            return Some(format!(
                "position jumped {:.3e} m off its own velocity",
                (expected - new.pos).norm()
            ));
        }
        if let Some(vmax) = self.max_speed {
            if new.vel.norm() > vmax * (1.0 + 1e-9) {
                return Some(format!(
                    "speed {:.4} m/s above the bound {vmax}",
                    new.vel.norm()
                ));
            }
        }
        let dv = (new.vel - old.vel).norm();
        let mut bound =
            (self.force + self.damping * (old.vel.norm() + va.vel.norm())) * self.dt * 1.01 + 1e-12;
        if self.safety {
            // The filter projects the step's velocity onto a convex set
            // that holds 0, so it moves it by at most that velocity's size.
            bound = 2.0 * bound + old.vel.norm();
        }
        (dv > bound).then(|| {
            format!(
                "velocity changed by {dv:.3e} m/s in one tick, beyond the reachable {bound:.3e}"
            )
        })
    }
}

/// What to do with one received report.
#[derive(Debug, Clone, PartialEq)]
pub enum Verdict {
    /// The member's state at the next tick.
    Accept(AgentState),
    /// Not for this tick or this incarnation (stale): drop silently.
    Ignore,
    /// A lie: quarantine the robot.
    Reject(String),
}

/// The admission rules of one run.
#[derive(Debug, Clone, Copy)]
pub struct Admission {
    hash: [u8; 32],
    reach: Reach,
}

/// Where a member stands when its report arrives.
#[derive(Debug, Clone, Copy)]
pub struct Expect {
    /// The robot id of the channel the report came on.
    pub id: usize,
    /// The tick being collected.
    pub tick: u64,
    /// The member's admitted incarnation.
    pub incarnation: u64,
    /// Its state in the snapshot of `tick` (`None`: none to compare with).
    pub old: Option<AgentState>,
    /// The virtual agent in that snapshot.
    pub va: AgentState,
}

impl Admission {
    /// The rules for a run of scenario `hash`, `model`, `capacity` robots.
    pub fn new(hash: [u8; 32], model: &Model, capacity: usize) -> Admission {
        Admission {
            hash,
            reach: Reach::new(model, capacity),
        }
    }

    /// Whether `r` is a valid hello of robot `id` in this run.
    pub fn is_hello(&self, r: &Report, id: usize) -> bool {
        r.report_kind() == Some(ReportKind::Hello)
            && r.protocol_version == PROTOCOL_VERSION
            && r.robot as usize == id
            && r.scenario_hash == self.hash
    }

    /// The verdict on step report `r` from the member `e` describes.
    pub fn check(&self, r: &Report, e: Expect) -> Verdict {
        if r.incarnation != e.incarnation
            || r.report_kind() != Some(ReportKind::Step)
            || r.tick <= e.tick
        {
            return Verdict::Ignore;
        }
        if r.robot as usize != e.id {
            return Verdict::Reject(format!(
                "report on robot {}'s channel claims to be robot {}",
                e.id, r.robot
            ));
        }
        if r.tick != e.tick + 1
            || r.protocol_version != PROTOCOL_VERSION
            || r.scenario_hash != self.hash
        {
            return Verdict::Reject(format!("report for tick {} during tick {}", r.tick, e.tick));
        }
        let st = report_state(r);
        if !st.pos.iter().chain(st.vel.iter()).all(|x| x.is_finite()) {
            return Verdict::Reject("non-finite position or velocity".into());
        }
        if let Some(why) = e.old.and_then(|old| self.reach.violation(old, e.va, st)) {
            return Verdict::Reject(why);
        }
        Verdict::Accept(st)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use formation::dynamics::{step_robot, SliceSnapshot};
    use nalgebra::Vector2;
    use runtime::Identity;

    const HASH: [u8; 32] = [7; 32];

    fn model() -> (Model, Vec<Option<AgentState>>, AgentState) {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../scenarios/narrow_passage.toml"
        );
        let sc =
            formation::Scenario::load(std::path::Path::new(path)).expect("the shipped scenario");
        let (m, init) = sc.compile().expect("compiles");
        (m, init.robots, init.va)
    }

    /// Robot 1's true step at tick 0, as a report, and what to expect.
    fn true_step() -> (Admission, Report, Expect) {
        let (m, robots, va) = model();
        let snap = SliceSnapshot {
            va,
            robots: &robots,
        };
        let next = step_robot(&m, &snap, 1).expect("a member");
        let me = Identity {
            id: 1,
            pid: 10,
            incarnation: 5,
            hash: HASH,
        };
        let e = Expect {
            id: 1,
            tick: 0,
            incarnation: 5,
            old: robots[1],
            va,
        };
        let adm = Admission::new(HASH, &m, robots.len());
        (adm, me.report(ReportKind::Step, 1, Some(next)), e)
    }

    fn rejected(v: Verdict, why: &str) -> bool {
        matches!(v, Verdict::Reject(w) if w.contains(why))
    }

    #[test]
    fn a_true_step_is_accepted_as_it_was_sent() {
        let (adm, r, e) = true_step();
        assert_eq!(adm.check(&r, e), Verdict::Accept(report_state(&r)));
    }

    #[test]
    fn stale_reports_are_ignored() {
        let (adm, r, e) = true_step();
        let other_incarnation = Expect {
            incarnation: 6,
            ..e
        };
        assert_eq!(adm.check(&r, other_incarnation), Verdict::Ignore);
        let later_tick = Expect { tick: 1, ..e };
        assert_eq!(adm.check(&r, later_tick), Verdict::Ignore);
        let mut hello = r;
        hello.kind = ReportKind::Hello.as_u32();
        assert_eq!(adm.check(&hello, e), Verdict::Ignore);
        assert!(adm.is_hello(&hello, 1) && !adm.is_hello(&hello, 2) && !adm.is_hello(&r, 1));
    }

    #[test]
    fn lies_are_rejected_with_their_reason() {
        let (adm, r, e) = true_step();
        let mut impostor = r;
        impostor.robot = 3;
        assert!(rejected(adm.check(&impostor, e), "claims to be robot 3"));
        let mut ahead = r;
        ahead.tick = 5;
        assert!(rejected(adm.check(&ahead, e), "for tick 5 during tick 0"));
        let mut other_scenario = r;
        other_scenario.scenario_hash = [8; 32];
        assert!(rejected(adm.check(&other_scenario, e), "during tick 0"));
        let mut nan = r;
        nan.vel[0] = f64::NAN;
        assert!(rejected(adm.check(&nan, e), "non-finite"));
        let mut teleport = r;
        teleport.pos[0] += 1.0;
        assert!(rejected(adm.check(&teleport, e), "position jumped"));
    }

    #[test]
    fn a_step_beyond_the_reachable_velocity_change_is_rejected() {
        let (adm, r, e) = true_step();
        let old = e.old.expect("a member");
        // A consistent step (position from velocity) with an absurd velocity.
        let vel = Vector2::new(1e6, 0.0);
        let dt = model().0.dt;
        let mut fast = r;
        fast.vel = [vel.x, vel.y];
        fast.pos = [old.pos.x + vel.x * dt, old.pos.y + vel.y * dt];
        let v = adm.check(&fast, e);
        assert!(
            rejected(v.clone(), "beyond the reachable") || rejected(v, "above the bound"),
            "{fast:?}"
        );
    }
}
