//! Where the robots start: the explicit list, or positions drawn from the
//! scenario's seed.

use super::{Scenario, REACH_FRACTION};
use crate::issue::Issue;
use crate::obstacle::min_clearance;
use nalgebra::Vector2;

/// SplitMix64: a tiny, portable, seedable generator, so random starts are
/// the same on every machine and in every version of this crate.
#[derive(Debug, Clone)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    /// A generator from a seed.
    pub fn new(seed: u64) -> Self {
        SplitMix64(seed)
    }
    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// A uniform number in `[0, 1)`.
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
}

impl Scenario {
    /// The robots' start positions (explicit, or drawn from the seed).
    pub fn start_positions(&self) -> Result<Vec<[f64; 2]>, Issue> {
        if let Some(s) = &self.robots.start {
            return Ok(s.clone());
        }
        let Some(rs) = &self.robots.random else {
            return Err(Issue::new("robots", "no start positions"));
        };
        let sep = rs
            .min_separation
            .unwrap_or(4.0 * self.robots.radius)
            .max(2.0 * self.robots.radius);
        let fpf = self.fpf_params().ok();
        let reach = fpf
            .map(|p| p.reach(REACH_FRACTION))
            .unwrap_or(f64::INFINITY);
        let va = Vector2::new(self.virtual_agent.start[0], self.virtual_agent.start[1]);
        let mut rng = SplitMix64::new(rs.seed);
        let mut out: Vec<[f64; 2]> = Vec::with_capacity(self.robots.count);
        let mut placed = crate::grid::SpacingGrid::new(sep);
        let budget = 2000 * self.robots.count.max(1);
        let mut tries = 0;
        while out.len() < self.robots.count {
            tries += 1;
            if tries > budget {
                return Err(Issue::new(
                    "robots.random",
                    format!(
                        "could not place {} robots {sep} m apart, clear of obstacles and within the FPF's reach, in the box after {budget} draws (placed {}); enlarge the box or lower min_separation",
                        self.robots.count,
                        out.len()
                    ),
                ));
            }
            let x = rs.min[0] + (rs.max[0] - rs.min[0]) * rng.next_f64();
            let y = rs.min[1] + (rs.max[1] - rs.min[1]) * rng.next_f64();
            let q = Vector2::new(x, y);
            if min_clearance(&self.obstacles, q) < self.robots.radius * 2.0
                || (q - va).norm() > reach
            {
                continue;
            }
            if placed.crowded(q) {
                continue;
            }
            placed.insert(q);
            out.push([x, y]);
        }
        Ok(out)
    }
}
