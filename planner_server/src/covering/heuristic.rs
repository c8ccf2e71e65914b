//! The covering stage's heuristics at one β: randomised greedy constructions (plain and guided
//! by the LP relaxation), pruning, and the local-search repair.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::local_search::LocalSearch;
use super::{bit, ones, set_bit, CoveringError, CoveringProblem, ProbeMethod};

/// What the heuristic learned about one β.
pub(super) enum Guess {
    Found(Vec<usize>, ProbeMethod),
    Infeasible(ProbeMethod),
    Unknown,
}

impl CoveringProblem {
    /// Randomised greedy construction at the β whose conflict sets
    /// ([`CoveringProblem::conflict_sets`]) are `conflicts`, then redundant views pruned.
    pub(super) fn greedy(
        &self,
        forced: &(Vec<u64>, Vec<u64>),
        conflicts: &[Vec<u64>],
        rng: &mut ChaCha8Rng,
        guide: &[f64],
        noise: f64,
    ) -> Option<Vec<usize>> {
        let n = self.n_views;
        let (on, off) = forced;
        let mut chosen = on.clone();
        let mut blocked = off.clone();
        let block = |blocked: &mut [u64], v: usize| {
            for (b, c) in blocked.iter_mut().zip(&conflicts[v]) {
                *b |= c;
            }
        };
        for v in ones(on) {
            block(&mut blocked, v);
        }
        let mut score = vec![0.0f64; n];
        loop {
            score.iter_mut().for_each(|s| *s = 0.0);
            let mut open = false;
            let mut forced_pick = None;
            for r in &self.rows {
                let mut have = 0u32;
                let mut avail = 0u32;
                for w in 0..self.words {
                    have += (r.views[w] & chosen[w]).count_ones();
                    avail += (r.views[w] & !chosen[w] & !blocked[w]).count_ones();
                }
                if have >= r.need {
                    continue;
                }
                open = true;
                let deficit = r.need - have;
                if avail < deficit {
                    return None;
                }
                let slack = avail - deficit;
                let weight = f64::from(deficit) / f64::from(slack + 1);
                for w in 0..self.words {
                    let mut bits = r.views[w] & !chosen[w] & !blocked[w];
                    while bits != 0 {
                        let v = w * 64 + bits.trailing_zeros() as usize;
                        if slack == 0 && forced_pick.is_none() {
                            forced_pick = Some(v);
                        }
                        score[v] += weight;
                        bits &= bits - 1;
                    }
                }
            }
            if !open {
                break;
            }
            let pick = match forced_pick {
                Some(v) => v,
                None => {
                    // Penalise views whose pick would block useful neighbours.
                    let mut best = None;
                    let mut best_value = f64::NEG_INFINITY;
                    for v in 0..n {
                        if score[v] <= 0.0 {
                            continue;
                        }
                        // Over the conflict set in ascending order: the same sum as over
                        // every view, without testing each pair's distance.
                        let penalty: f64 = ones(&conflicts[v])
                            .filter(|&u| score[u] > 0.0)
                            .map(|u| score[u])
                            .sum();
                        // The LP relaxation's value of the view steers the choice.
                        let weight = guide.get(v).map_or(1.0, |x| x + 0.05);
                        let value = (score[v] - 0.25 * penalty)
                            * weight
                            * (1.0 + noise * rng.random::<f64>());
                        if value > best_value {
                            best_value = value;
                            best = Some(v);
                        }
                    }
                    best?
                }
            };
            set_bit(&mut chosen, pick);
            block(&mut blocked, pick);
        }
        let mut selection: Vec<usize> = ones(&chosen).collect();
        self.prune(&mut selection);
        Some(selection)
    }

    /// Removes selected (non-fixed) views that no row needs, least useful first.
    pub(super) fn prune(&self, selection: &mut Vec<usize>) {
        loop {
            let mut sel = vec![0u64; self.words];
            for &v in selection.iter() {
                set_bit(&mut sel, v);
            }
            let mut removable = Vec::new();
            for &v in selection.iter() {
                if self.fixed[v] {
                    continue;
                }
                let ok = self.rows.iter().all(|r| {
                    if !bit(&r.views, v) {
                        return true;
                    }
                    let have: u32 = r
                        .views
                        .iter()
                        .zip(&sel)
                        .map(|(a, b)| (a & b).count_ones())
                        .sum();
                    have > r.need
                });
                if ok {
                    let slack: u32 = self
                        .rows
                        .iter()
                        .filter(|r| bit(&r.views, v))
                        .map(|r| {
                            r.views
                                .iter()
                                .zip(&sel)
                                .map(|(a, b)| (a & b).count_ones())
                                .sum::<u32>()
                                - r.need
                        })
                        .sum();
                    removable.push((slack, v));
                }
            }
            let Some(&(_, v)) = removable.iter().max() else {
                return;
            };
            selection.retain(|&x| x != v);
        }
    }

    /// The heuristics at `beta`: the local search from `start` (a selection feasible at a
    /// smaller β); else the clique bound or an infeasible LP relaxation proves the β
    /// infeasible; else the LP-guided randomised greedy.
    pub(super) fn heuristic(
        &self,
        beta: f64,
        forced: &(Vec<u64>, Vec<u64>),
        start: Option<&[usize]>,
        restarts: usize,
        seed: u64,
    ) -> Result<Guess, CoveringError> {
        // A short repair first: when it succeeds, the LP is not needed.
        if let Some(s) = start.and_then(|start| self.local_search(beta, forced, start, seed)) {
            return Ok(Guess::Found(s, ProbeMethod::LocalSearch));
        }
        if self.clique_bound_infeasible(beta, forced) {
            return Ok(Guess::Infeasible(ProbeMethod::CliqueBound));
        }
        let Some(guide) = self.solve_lp(beta, forced)? else {
            return Ok(Guess::Infeasible(ProbeMethod::Relaxation));
        };
        let best = self.guided_greedy(beta, forced, &guide, restarts, seed);
        Ok(best.map_or(Guess::Unknown, |s| Guess::Found(s, ProbeMethod::Heuristic)))
    }

    /// The smallest of `restarts` greedy constructions steered by the LP values `guide`.
    pub(super) fn guided_greedy(
        &self,
        beta: f64,
        forced: &(Vec<u64>, Vec<u64>),
        guide: &[f64],
        restarts: usize,
        seed: u64,
    ) -> Option<Vec<usize>> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let conflicts = self.conflict_sets(beta);
        let mut best: Option<Vec<usize>> = None;
        for k in 0..restarts.max(1) {
            // The first run follows the LP exactly; later ones perturb it, then drop it.
            let (g, noise) = if k == 0 {
                (guide, 0.0)
            } else if k % 3 == 2 {
                (&[][..], 0.3)
            } else {
                (guide, 0.3)
            };
            if let Some(s) = self.greedy(forced, &conflicts, &mut rng, g, noise) {
                if best.as_ref().is_none_or(|b| s.len() < b.len()) {
                    best = Some(s);
                }
            }
        }
        best
    }

    /// Local search at `beta` from `start` (feasible at a smaller β): a feasible selection of at
    /// most `start.len() + 3` views, if the search finds one.
    pub(super) fn local_search(
        &self,
        beta: f64,
        forced: &(Vec<u64>, Vec<u64>),
        start: &[usize],
        seed: u64,
    ) -> Option<Vec<usize>> {
        let mut search = LocalSearch::new(self, beta, &forced.0, &forced.1, seed);
        let found = search.repair(start, start.len() + 3)?;
        // The search keeps its own counts; the model's check is cheap insurance.
        Some(found).filter(|s| self.is_feasible(s, beta))
    }
}
