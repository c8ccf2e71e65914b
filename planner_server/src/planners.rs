//! The planner variants compared in the paper, all over the same view space and visibility:
//!
//! | name | multi-view | distance (β) | complexity |
//! |---|---|---|---|
//! | `setraw` | ⌈α⌉ per point | – | – |
//! | `setraw-uni` | ⌈α⌉ per point | ✓ | – |
//! | `setraw-uni-com` (default) | ⌈α C(p)⌉ | ✓ | ✓ |
//! | `uni-com` | soft: ≥ 95 % of points meet ⌈α C(p)⌉ | max Σ pairwise distance | ✓ |
//! | `uniform` | – | N evenly spread views | – |
//! | `random` | – | N seeded random views | – |
//!
//! `uni-com` follows the paper's appendix: for N = 1, 2, … pick N views maximising the sum of
//! pairwise distances on the full sphere (the candidates and their mirror images below the
//! equator; greedy plus best-swap local search, which for max-sum dispersion is within a factor
//! 2 of optimal), keep the chosen candidates of the real hemisphere, and stop at the first N whose
//! kept views meet ⌈α C(p)⌉ for at least 95 % of the constrained points.
//! `uniform` snaps the hemisphere solution for N views to the nearest distinct allowed
//! candidates. Every variant includes the start view and the fixed views. The covering
//! variants (all but `uniform` and `random`) also see every point some allowed candidate sees
//! (the coverage rule, [`CoverageRule`]): `uni-com` gets the fewest extra views for what its
//! spread leaves unseen.

use std::fmt;
use std::str::FromStr;

use nalgebra::Point3;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::complexity::requirement;
use crate::covering::{
    CoverageRule, CoveringError, CoveringParams, CoveringProblem, CoveringSolution,
};
use crate::view_space::{hemisphere_directions, ViewSpace, ViewSpaceError};
use crate::visibility::Visibility;

/// A planner variant (the same names on the command line, in TOML and in JSON; serde still reads
/// the older `set-raw…` spellings).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum PlannerKind {
    /// Multi-view constraints only.
    #[value(name = "setraw")]
    #[serde(rename = "setraw", alias = "set-raw")]
    SetRaw,
    /// Multi-view and distance constraints.
    #[value(name = "setraw-uni")]
    #[serde(rename = "setraw-uni", alias = "set-raw-uni")]
    SetRawUni,
    /// Multi-view (complexity-weighted) and distance constraints: DM-OSVP++.
    #[default]
    #[value(name = "setraw-uni-com")]
    #[serde(rename = "setraw-uni-com", alias = "set-raw-uni-com")]
    SetRawUniCom,
    /// Maximally spread N views, N grown until 95 % of points are covered enough.
    UniCom,
    /// N evenly spread views.
    Uniform,
    /// N random views.
    Random,
}

impl PlannerKind {
    /// All variants.
    pub const ALL: [PlannerKind; 6] = [
        Self::SetRaw,
        Self::SetRawUni,
        Self::SetRawUniCom,
        Self::UniCom,
        Self::Uniform,
        Self::Random,
    ];

    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Self::SetRaw => "setraw",
            Self::SetRawUni => "setraw-uni",
            Self::SetRawUniCom => "setraw-uni-com",
            Self::UniCom => "uni-com",
            Self::Uniform => "uniform",
            Self::Random => "random",
        }
    }

    /// Whether the planner uses point complexity.
    pub fn uses_complexity(self) -> bool {
        matches!(self, Self::SetRawUniCom | Self::UniCom)
    }

    /// Whether the planner needs a view count `N`.
    pub fn needs_view_count(self) -> bool {
        matches!(self, Self::Uniform | Self::Random)
    }
}

impl fmt::Display for PlannerKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for PlannerKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .iter()
            .copied()
            .find(|k| k.name().eq_ignore_ascii_case(s))
            .ok_or_else(|| format!("unknown planner '{s}' (expected one of setraw, setraw-uni, setraw-uni-com, uni-com, uniform, random)"))
    }
}

/// Everything a planner may look at.
pub struct SelectionInput<'a> {
    /// The candidate views.
    pub view_space: &'a ViewSpace,
    /// `I(p, v)`.
    pub visibility: &'a Visibility,
    /// `C(p)` per point (required by the complexity planners).
    pub complexity: Option<&'a [f64]>,
    /// Which candidates may be selected.
    pub allowed: &'a [bool],
    /// Views forced into the selection (start view first).
    pub fixed: &'a [usize],
    /// α.
    pub alpha: f64,
    /// Covering parameters.
    pub covering: CoveringParams,
    /// N for `uniform` / `random`.
    pub view_count: Option<usize>,
    /// Seed for `random`.
    pub seed: u64,
}

/// A planner's choice.
#[derive(Clone, Debug)]
pub struct Selection {
    /// Selected candidate indices, ascending.
    pub selected: Vec<usize>,
    /// β of the distance constraints (0 where unused).
    pub beta: f64,
    /// Constrained surface points.
    pub constrained_points: usize,
    /// Points with a coverage-only row (seen by some allowed candidate, no covering row).
    pub coverage_points: usize,
    /// Selected views that are there only for coverage-only rows.
    pub coverage_views: Vec<usize>,
    /// Covering details for the ILP planners.
    pub covering: Option<CoveringSolution>,
}

/// Why selection failed.
#[derive(Debug, thiserror::Error)]
pub enum SelectionError {
    /// The covering stage failed.
    #[error(transparent)]
    Covering(#[from] CoveringError),
    /// A parameter is missing or out of range.
    #[error("{0}")]
    Parameter(String),
    /// The hemisphere for `uniform` could not be built.
    #[error(transparent)]
    ViewSpace(#[from] ViewSpaceError),
}

/// Per-point requirements for a planner.
pub fn requirements(
    kind: PlannerKind,
    alpha: f64,
    complexity: Option<&[f64]>,
    n_points: usize,
) -> Result<Vec<u32>, SelectionError> {
    if !(alpha.is_finite() && alpha > 0.0) {
        return Err(SelectionError::Parameter(format!(
            "alpha must be positive, got {alpha}"
        )));
    }
    if kind.uses_complexity() {
        let c = complexity.ok_or_else(|| {
            SelectionError::Parameter("this planner needs point complexity".into())
        })?;
        Ok(c.iter().map(|&c| requirement(alpha, c)).collect())
    } else {
        Ok(vec![requirement(alpha, 1.0); n_points])
    }
}

/// Runs a planner.
pub fn select(kind: PlannerKind, input: &SelectionInput<'_>) -> Result<Selection, SelectionError> {
    let n = input.view_space.len();
    let positions: Vec<Point3<f64>> = input.view_space.views.iter().map(|v| v.position).collect();
    let reqs = requirements(
        kind,
        input.alpha,
        input.complexity,
        input.visibility.n_points(),
    )?;
    let problem = CoveringProblem::new(
        input.visibility,
        &reqs,
        &positions,
        input.allowed,
        input.fixed,
        input.covering.min_views,
    )?;
    let constrained_points = problem.constrained_points.len();
    let coverage_points = problem.coverage_points.len();
    match kind {
        PlannerKind::SetRaw | PlannerKind::SetRawUni | PlannerKind::SetRawUniCom => {
            let params = CoveringParams {
                distance_constraints: kind != PlannerKind::SetRaw,
                ..input.covering
            };
            let sol = problem.solve(&params)?;
            Ok(Selection {
                selected: sol.selected.clone(),
                beta: sol.beta,
                constrained_points,
                coverage_points,
                coverage_views: sol.coverage_views.clone(),
                covering: Some(sol),
            })
        }
        PlannerKind::UniCom => {
            let mut selected = uni_com(input, &problem, &positions);
            let coverage_views = if input.covering.coverage == CoverageRule::Off {
                Vec::new()
            } else {
                problem.unseen_cover(&selected, input.covering.limit_s())?
            };
            selected.extend(coverage_views.iter().copied());
            selected.sort_unstable();
            Ok(Selection {
                selected,
                beta: 0.0,
                constrained_points,
                coverage_points,
                coverage_views,
                covering: None,
            })
        }
        PlannerKind::Uniform | PlannerKind::Random => {
            let count = input.view_count.ok_or_else(|| {
                SelectionError::Parameter(format!(
                    "planner {kind} needs a view count (--num-views)"
                ))
            })?;
            let allowed: Vec<usize> = (0..n).filter(|&v| input.allowed[v]).collect();
            if count == 0 || count > allowed.len() {
                return Err(SelectionError::Parameter(format!(
                    "view count {count} must be between 1 and the {} allowed candidates",
                    allowed.len()
                )));
            }
            let mut selected = if kind == PlannerKind::Uniform {
                let dirs = hemisphere_directions(count.max(2))?;
                let mut taken = vec![false; n];
                let mut out = Vec::new();
                for d in dirs.iter().take(count) {
                    let target = input.view_space.center + d * input.view_space.radius;
                    let best = allowed
                        .iter()
                        .copied()
                        .filter(|&v| !taken[v])
                        .min_by(|&a, &b| {
                            (positions[a] - target)
                                .norm()
                                .total_cmp(&(positions[b] - target).norm())
                        });
                    if let Some(v) = best {
                        taken[v] = true;
                        out.push(v);
                    }
                }
                out
            } else {
                let mut rng = ChaCha8Rng::seed_from_u64(input.seed);
                let mut pool = allowed.clone();
                pool.shuffle(&mut rng);
                pool.truncate(count);
                pool
            };
            include_fixed(&mut selected, input.fixed, &positions);
            selected.sort_unstable();
            // Baselines at a fixed N: no coverage views (they are what the planners are
            // compared against).
            Ok(Selection {
                selected,
                beta: 0.0,
                constrained_points,
                coverage_points,
                coverage_views: Vec::new(),
                covering: None,
            })
        }
    }
}

/// Puts every fixed view into `selected`, each replacing the nearest non-fixed selected view so
/// the count stays the same where possible.
fn include_fixed(selected: &mut Vec<usize>, fixed: &[usize], positions: &[Point3<f64>]) {
    for &f in fixed {
        if selected.contains(&f) {
            continue;
        }
        let replace = selected
            .iter()
            .enumerate()
            .filter(|(_, v)| !fixed.contains(v))
            .min_by(|a, b| {
                (positions[*a.1] - positions[f])
                    .norm()
                    .total_cmp(&(positions[*b.1] - positions[f]).norm())
            })
            .map(|(i, _)| i);
        match replace {
            Some(i) => selected[i] = f,
            None => selected.push(f),
        }
    }
}

fn uni_com(
    input: &SelectionInput<'_>,
    problem: &CoveringProblem,
    positions: &[Point3<f64>],
) -> Vec<usize> {
    let n = positions.len();
    let c = input.view_space.center;
    // Full sphere: candidates 0..n and their mirror images n..2n (reflected through the
    // horizontal plane of the centre).
    let mut sphere: Vec<Point3<f64>> = positions.to_vec();
    sphere.extend(
        positions
            .iter()
            .map(|p| Point3::new(p.x, p.y, 2.0 * c.z - p.z)),
    );
    let m = sphere.len();
    let d = |a: usize, b: usize| (sphere[a] - sphere[b]).norm();
    let mut chosen: Vec<usize> = Vec::new();
    let mut in_set = vec![false; m];
    let mut sum = vec![0.0f64; m];
    let total_rows = problem.constrained_points.len().max(1);
    let reqs = requirements(
        PlannerKind::UniCom,
        input.alpha,
        input.complexity,
        input.visibility.n_points(),
    )
    .unwrap_or_default();
    for _ in 0..m {
        // Grow by the point farthest (in sum) from the current set; the first is the start view.
        let next = if chosen.is_empty() {
            input.fixed.first().copied().unwrap_or(0)
        } else {
            (0..m)
                .filter(|&x| !in_set[x])
                .max_by(|&a, &b| sum[a].total_cmp(&sum[b]))
                .unwrap_or(0)
        };
        in_set[next] = true;
        chosen.push(next);
        for (x, s) in sum.iter_mut().enumerate() {
            *s += d(x, next);
        }
        // Best-swap local search.
        loop {
            let mut best = (1e-12, None);
            for (i, &s) in chosen.iter().enumerate() {
                if i == 0 {
                    continue; // keep the start view
                }
                for u in 0..m {
                    if in_set[u] {
                        continue;
                    }
                    let delta = sum[u] - d(u, s) - sum[s];
                    if delta > best.0 {
                        best = (delta, Some((i, u)));
                    }
                }
            }
            let Some((i, u)) = best.1 else { break };
            let s = chosen[i];
            in_set[s] = false;
            in_set[u] = true;
            chosen[i] = u;
            for (x, total) in sum.iter_mut().enumerate() {
                *total += d(x, u) - d(x, s);
            }
        }
        let mut kept: Vec<usize> = chosen
            .iter()
            .copied()
            .filter(|&v| v < n && input.allowed[v])
            .collect();
        include_fixed(&mut kept, input.fixed, positions);
        kept.sort_unstable();
        kept.dedup();
        let mut sel_bits = vec![0u64; problem.words];
        for &v in &kept {
            sel_bits[v / 64] |= 1 << (v % 64);
        }
        // Fraction of constrained points (before row merging) meeting their requirement.
        let met = problem
            .constrained_points
            .iter()
            .filter(|&&p| {
                let have: u32 = input
                    .visibility
                    .row(p)
                    .iter()
                    .zip(&sel_bits)
                    .map(|(a, b)| (a & b).count_ones())
                    .sum();
                have >= reqs.get(p).copied().unwrap_or(1)
            })
            .count();
        if met as f64 >= 0.95 * total_rows as f64
            || kept.len() >= (0..n).filter(|&v| input.allowed[v]).count()
        {
            return kept;
        }
    }
    (0..n).filter(|&v| input.allowed[v]).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn serde_and_the_command_line_use_one_name_per_planner() {
        for kind in PlannerKind::ALL {
            let json = serde_json::to_string(&kind).expect("json");
            assert_eq!(json, format!("\"{}\"", kind.name()));
            let value = <PlannerKind as clap::ValueEnum>::to_possible_value(&kind).expect("value");
            assert_eq!(value.get_name(), kind.name());
        }
        let old: PlannerKind = serde_json::from_str("\"set-raw-uni-com\"").expect("old name");
        assert_eq!(old, PlannerKind::SetRawUniCom);
    }
}
