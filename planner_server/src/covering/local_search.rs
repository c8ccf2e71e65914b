//! Weighted local search for small feasible selections at one β.
//!
//! The greedy construction of the covering heuristic stops a few views above the optimum
//! (measured: 24 vs 22 views on the duck at α = 6, 31 vs 27 on the tray), and the final HiGHS
//! solve then has to find the optimum as well as prove it; with the optimum as incumbent the
//! proof alone is several times faster (duck: 150 ms instead of 240 ms; soccer ball: 130 ms
//! instead of 1.9 s). This search closes most of that gap: it keeps a conflict-free set of at
//! most `K` views and moves one view at a time (add the best view of a random short row,
//! displacing the members it conflicts with, and drop the member whose loss is smallest while
//! more than `K` are selected), guided by row weights that grow while a row stays short (the
//! configuration-weighting idea of NuMVC-style vertex-cover solvers), with a short tabu tenure.
//! When every row is met it records the selection and tries `K − 1`. Deterministic per seed.
//!
//! Each view's gain (weight of the short rows it is in) and each selected view's loss (weight
//! of the tight rows it is in) are kept up to date as rows change state and weights grow, so
//! choosing a move costs a lookup per candidate instead of a pass over row bitsets. Losses are
//! only ever read for selected views, so a row that turns tight or loose updates its selected
//! views only (found from the row's and the selection's bitsets), not all of its views.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::{bit, clear_bit, ones, set_bit, CoveringProblem};

/// Moves tried by [`LocalSearch::repair`]. Repairs that succeed are quick (at most 70 moves
/// over the six asset objects at α = 1, 6, 10); a failure is cheaper to settle by the LP
/// relaxation and HiGHS than by a long search.
const REPAIR_MOVES: usize = 500;

/// Moves a view stays out after being dropped (and in after being added).
const TABU_TENURE: usize = 4;

/// The search state at one β.
pub(super) struct LocalSearch<'a> {
    problem: &'a CoveringProblem,
    /// Rows containing each view, as a list and as a bitset over rows.
    view_rows: FlatLists,
    view_row_bits: Vec<Vec<u64>>,
    /// Views of each row, as a list and as a bitset over views (`problem.words` words per row,
    /// flat: see [`LocalSearch::row_bits`]). Flat arrays, so a row's views are one read away (a
    /// move touches rows all over the problem).
    row_views: FlatLists,
    row_bits: Vec<u64>,
    /// Per view: total weight of the short rows that contain it; per selected view: of the
    /// tight rows (unused for the others).
    gain: Vec<u64>,
    loss: Vec<u64>,
    /// Conflict neighbours of each view at β (bitset over views).
    conflicts: Vec<Vec<u64>>,
    /// Views that must stay selected (fixed, or forced on by propagation).
    locked: Vec<bool>,
    /// Views that may not be selected.
    banned: Vec<bool>,
    selected: Vec<bool>,
    selected_bits: Vec<u64>,
    members: Vec<usize>,
    /// Per row: selected views in it minus its need (short below 0, tight at 0 or below), kept
    /// in one array, so a row update that changes no state reads only this array.
    slack: Vec<i32>,
    weight: Vec<u64>,
    /// Rows with slack below 0 (bitset over rows) and as a list with each row's place in it.
    short_bits: Vec<u64>,
    short: Vec<usize>,
    short_at: Vec<usize>,
    /// Rows with slack 0 or below: dropping one of their views leaves them short.
    tight_bits: Vec<u64>,
    /// Move at which each view last changed state.
    changed_at: Vec<usize>,
    iteration: usize,
    rng: ChaCha8Rng,
}

impl<'a> LocalSearch<'a> {
    /// A search at `beta` where `on` views must be selected and `off` views may not be.
    pub(super) fn new(
        problem: &'a CoveringProblem,
        beta: f64,
        on: &[u64],
        off: &[u64],
        seed: u64,
    ) -> Self {
        let n = problem.n_views;
        let n_rows = problem.rows.len();
        let row_words = n_rows.div_ceil(64).max(1);
        let mut row_views = FlatLists::new();
        for row in &problem.rows {
            row_views.push(ones(&row.views).map(|v| v as u32));
        }
        let words = problem.words;
        let row_bits: Vec<u64> = problem
            .rows
            .iter()
            .flat_map(|row| (0..words).map(|w| row.views.get(w).copied().unwrap_or(0)))
            .collect();
        let mut rows_of = vec![0usize; n];
        for &v in &row_views.list {
            rows_of[v as usize] += 1;
        }
        let mut view_rows = FlatLists::with_lengths(&rows_of);
        // Each view's rows in row order: the next free place of each view's list.
        let mut next = view_rows.start[..n].to_vec();
        let mut view_row_bits = vec![vec![0u64; row_words]; n];
        for r in 0..n_rows {
            for &v in row_views.of(r) {
                let v = v as usize;
                view_rows.list[next[v]] = r as u32;
                next[v] += 1;
                set_bit(&mut view_row_bits[v], r);
            }
        }
        let conflicts = problem.conflict_sets(beta);
        // Every row starts short and tight (nothing selected; rows need at least one view), in
        // the state that `set_short` and `set_tight` row by row would leave: the rows listed in
        // order, each view's gain the count of its rows (all of weight 1), and with nothing
        // selected no view has a loss.
        let mut all_rows = vec![0u64; row_words];
        for r in 0..n_rows {
            set_bit(&mut all_rows, r);
        }
        let mut search = Self {
            problem,
            view_rows,
            view_row_bits,
            row_views,
            row_bits,
            gain: rows_of.iter().map(|&k| k as u64).collect(),
            loss: vec![0; n],
            conflicts,
            locked: (0..n).map(|v| bit(on, v) || problem.fixed[v]).collect(),
            banned: (0..n).map(|v| bit(off, v) || !problem.allowed[v]).collect(),
            selected: vec![false; n],
            selected_bits: vec![0; problem.words],
            members: Vec::new(),
            // A row's need is at most its view count (the problem keeps no row it cannot meet),
            // so it fits.
            slack: problem
                .rows
                .iter()
                .map(|r| -i32::try_from(r.need).unwrap_or(i32::MAX))
                .collect(),
            weight: vec![1; n_rows],
            short_bits: all_rows.clone(),
            short: (0..n_rows).collect(),
            short_at: (0..n_rows).collect(),
            tight_bits: all_rows,
            changed_at: vec![0; n],
            iteration: 0,
            rng: ChaCha8Rng::seed_from_u64(seed),
        };
        search.iteration = TABU_TENURE + 1;
        debug_assert!(search.scores_consistent());
        search
    }

    /// Row `r`'s bitset over views.
    fn row_bits(bits: &[u64], words: usize, r: usize) -> &[u64] {
        &bits[r * words..(r + 1) * words]
    }

    /// Adds (`up`) or removes `w` (row `r`'s weight, or a change of it) to the gain of each of
    /// its views.
    fn spread_gain(&mut self, r: usize, w: u64, up: bool) {
        for &v in self.row_views.of(r) {
            let s = &mut self.gain[v as usize];
            *s = if up { *s + w } else { *s - w };
        }
    }

    /// Adds (`up`) or removes `w` (row `r`'s weight, or a change of it) to the loss of each of
    /// its selected views.
    fn spread_loss(&mut self, r: usize, w: u64, up: bool) {
        let views = Self::row_bits(&self.row_bits, self.problem.words, r);
        for (word, (&a, &b)) in views.iter().zip(&self.selected_bits).enumerate() {
            let mut bits = a & b;
            while bits != 0 {
                let s = &mut self.loss[word * 64 + bits.trailing_zeros() as usize];
                *s = if up { *s + w } else { *s - w };
                bits &= bits - 1;
            }
        }
    }

    fn set_tight(&mut self, r: usize, tight: bool) {
        if tight {
            set_bit(&mut self.tight_bits, r);
        } else {
            clear_bit(&mut self.tight_bits, r);
        }
        self.spread_loss(r, self.weight[r], tight);
    }

    /// Sets every row weight to `w` and recomputes the gains and losses.
    fn reset_weights(&mut self, w: u64) {
        self.weight.iter_mut().for_each(|x| *x = w);
        self.gain.iter_mut().for_each(|g| *g = 0);
        self.loss.iter_mut().for_each(|l| *l = 0);
        for r in 0..self.weight.len() {
            if bit(&self.short_bits, r) {
                self.spread_gain(r, w, true);
            }
            if bit(&self.tight_bits, r) {
                self.spread_loss(r, w, true);
            }
        }
    }

    fn set_short(&mut self, r: usize, short: bool) {
        self.spread_gain(r, self.weight[r], short);
        if short {
            set_bit(&mut self.short_bits, r);
            self.short_at[r] = self.short.len();
            self.short.push(r);
        } else {
            clear_bit(&mut self.short_bits, r);
            let at = self.short_at[r];
            let last = self.short.len() - 1;
            self.short.swap(at, last);
            self.short_at[self.short[at]] = at;
            self.short.pop();
            self.short_at[r] = usize::MAX;
        }
    }

    /// Changes row `r`'s cover by one, keeping the short and tight sets current; returns the
    /// slack before the change. Most changes leave both sets unchanged (a view is in many
    /// rows that are met several times over), so that test is inlined into the moves and the
    /// update is not.
    #[inline]
    fn cover_changed(&mut self, r: usize, up: bool) -> i32 {
        let before = self.slack[r];
        let after = if up { before + 1 } else { before - 1 };
        self.slack[r] = after;
        // Short is a slack below 0 and tight one of 0 or below, so a change of one changes a
        // state only between the slacks −1, 0 and 1.
        if (-1..=1).contains(&before) && (-1..=1).contains(&after) {
            self.state_changed(r, before, after);
        }
        before
    }

    #[inline(never)]
    fn state_changed(&mut self, r: usize, before: i32, after: i32) {
        if (before < 0) != (after < 0) {
            self.set_short(r, after < 0);
        }
        if (before <= 0) != (after <= 0) {
            self.set_tight(r, after <= 0);
        }
    }

    fn add(&mut self, v: usize) {
        debug_assert!(!self.selected[v]);
        let mut loss = 0;
        for i in self.view_rows.range(v) {
            let r = self.view_rows.list[i] as usize;
            // A row only turns loose when covered more: the members before `v` lose its weight.
            // It is tight after the change where its slack was below 0 before.
            if self.cover_changed(r, true) < 0 {
                loss += self.weight[r];
            }
        }
        self.selected[v] = true;
        set_bit(&mut self.selected_bits, v);
        self.members.push(v);
        self.loss[v] = loss;
        self.changed_at[v] = self.iteration;
    }

    fn remove(&mut self, v: usize) {
        debug_assert!(self.selected[v]);
        self.selected[v] = false;
        clear_bit(&mut self.selected_bits, v);
        self.members.retain(|&m| m != v);
        for i in self.view_rows.range(v) {
            // A row only turns tight when covered less: the members left gain its weight.
            self.cover_changed(self.view_rows.list[i] as usize, false);
        }
        self.loss[v] = 0;
        self.changed_at[v] = self.iteration;
    }

    fn recent(&self, v: usize) -> bool {
        self.iteration - self.changed_at[v] <= TABU_TENURE
    }

    /// Sum of the weights of the rows in `a ∧ b ∧ c`.
    fn weight_of(&self, a: &[u64], b: &[u64], c: &[u64]) -> u64 {
        let mut total = 0;
        for w in 0..a.len() {
            let mut bits = a[w] & b[w] & c[w];
            while bits != 0 {
                total += self.weight[w * 64 + bits.trailing_zeros() as usize];
                bits &= bits - 1;
            }
        }
        total
    }

    /// Whether the kept gains (every view) and losses (selected views) equal their
    /// definitions (a check for debug builds).
    fn scores_consistent(&self) -> bool {
        let all = vec![u64::MAX; self.short_bits.len()];
        (0..self.problem.n_views).all(|v| {
            let rows = &self.view_row_bits[v];
            self.gain[v] == self.weight_of(rows, &self.short_bits, &all)
                && (!self.selected[v]
                    || self.loss[v] == self.weight_of(rows, &self.tight_bits, &all))
        })
    }

    /// Weight of the short rows `v` would help if added.
    fn gain(&self, v: usize) -> u64 {
        self.gain[v]
    }

    /// Weight of the rows that dropping the selected `u` would leave short.
    fn loss(&self, u: usize) -> u64 {
        debug_assert!(self.selected[u]);
        self.loss[u]
    }

    /// The loss of dropping `u` while adding `v` (rows holding both keep their cover).
    fn swap_loss(&self, u: usize, v: usize) -> u64 {
        self.loss(u)
            - self.weight_of(
                &self.view_row_bits[u],
                &self.tight_bits,
                &self.view_row_bits[v],
            )
    }

    /// Selected views in conflict with `v` (written into `out`).
    fn conflicting_members(&self, v: usize, out: &mut Vec<usize>) {
        out.clear();
        for (w, (&a, &b)) in self.conflicts[v]
            .iter()
            .zip(&self.selected_bits)
            .enumerate()
        {
            let mut bits = a & b;
            while bits != 0 {
                out.push(w * 64 + bits.trailing_zeros() as usize);
                bits &= bits - 1;
            }
        }
    }

    /// Loads `start`: locked views are added, banned ones skipped, and conflicts resolved by
    /// dropping the view with the most conflicts (never a locked one). `None` when two locked
    /// views conflict.
    fn load(&mut self, start: &[usize]) -> Option<()> {
        for v in self.members.clone() {
            self.remove(v);
        }
        for v in 0..self.problem.n_views {
            if self.locked[v] {
                self.add(v);
            }
        }
        for &v in start {
            if !self.selected[v] && !self.banned[v] {
                self.add(v);
            }
        }
        loop {
            let count = |s: &Self, v: usize| {
                s.conflicts[v]
                    .iter()
                    .zip(&s.selected_bits)
                    .map(|(a, b)| (a & b).count_ones())
                    .sum::<u32>()
            };
            let worst = self
                .members
                .iter()
                .map(|&v| (count(self, v), v))
                .filter(|&(c, _)| c > 0)
                .max();
            let Some((_, v)) = worst else {
                return Some(());
            };
            if self.locked[v] {
                // Drop an unlocked partner instead; two locked views in conflict are hopeless.
                let partner =
                    ones(&self.conflicts[v]).find(|&u| self.selected[u] && !self.locked[u])?;
                self.remove(partner);
            } else {
                self.remove(v);
            }
        }
    }

    /// Runs up to `moves` moves keeping at most `size` views; `true` once every row is met.
    fn run(&mut self, size: usize, moves: usize) -> bool {
        self.run_observed(size, moves, |_| true)
    }

    /// [`Self::run`], showing `observe` the state after every move; it stops the search by
    /// returning `false`.
    fn run_observed(
        &mut self,
        size: usize,
        moves: usize,
        mut observe: impl FnMut(&Self) -> bool,
    ) -> bool {
        let mut displaced = Vec::new();
        for _ in 0..moves {
            if self.short.is_empty() {
                debug_assert!(self.scores_consistent());
                return true;
            }
            self.iteration += 1;
            let r = self.short[self.rng.random_range(0..self.short.len())];
            // The best view of the row: its gain minus what the views it displaces lose.
            // Views displacing two or more members are a last resort (measured: allowing
            // them freely makes the search much weaker on real objects), but without them a
            // search can be left with no move at all.
            let mut best: Option<(bool, i64, u64, usize)> = None;
            for v in ones(Self::row_bits(&self.row_bits, self.problem.words, r)) {
                if self.selected[v] || self.banned[v] || self.recent(v) {
                    continue;
                }
                self.conflicting_members(v, &mut displaced);
                if displaced.iter().any(|&u| self.locked[u]) {
                    continue;
                }
                let few = displaced.len() <= 1;
                let gain = self.gain(v) as i64;
                // The gain bounds the score from above (a swap loses nothing or more), so a
                // candidate whose (displaces at most one, gain) is below the best's (displaces
                // at most one, score) cannot win, and its losses are not summed. Its random draw
                // is still taken, so every later draw is the same.
                let beaten = best.is_some_and(|b| (few, gain) < (b.0, b.1));
                let draw = self.rng.random::<u64>();
                if beaten {
                    continue;
                }
                let lost: u64 = displaced.iter().map(|&u| self.swap_loss(u, v)).sum();
                let key = (few, gain - lost as i64, draw, v);
                if best.is_none_or(|b| key > b) {
                    best = Some(key);
                }
            }
            if let Some((_, _, _, v)) = best {
                self.conflicting_members(v, &mut displaced);
                for &u in &displaced {
                    self.remove(u);
                }
                self.add(v);
                if self.members.len() > size {
                    let mut drop = None;
                    for &u in &self.members {
                        if u == v || self.locked[u] || self.recent(u) {
                            continue;
                        }
                        let key = (self.loss(u), self.rng.random::<u64>(), u);
                        if drop.is_none_or(|d| key < d) {
                            drop = Some(key);
                        }
                    }
                    self.remove(drop.map_or(v, |(_, _, u)| u));
                }
            }
            if !observe(self) {
                break;
            }
            for i in 0..self.short.len() {
                let r = self.short[i];
                // A short row is tight too: its views gain and lose one each.
                debug_assert!(bit(&self.tight_bits, r));
                self.weight[r] += 1;
                self.spread_gain(r, 1, true);
                self.spread_loss(r, 1, true);
            }
        }
        debug_assert!(self.scores_consistent());
        self.short.is_empty()
    }

    /// Drops the unlocked view whose loss (with unit weights) is smallest.
    fn shrink(&mut self) -> bool {
        self.reset_weights(1);
        let drop = self
            .members
            .iter()
            .copied()
            .filter(|&u| !self.locked[u])
            .map(|u| (self.loss(u), u))
            .min();
        match drop {
            Some((_, u)) => {
                self.remove(u);
                true
            }
            None => false,
        }
    }

    /// A feasible selection of at most `size` views near `start`, if the search finds one.
    pub(super) fn repair(&mut self, start: &[usize], size: usize) -> Option<Vec<usize>> {
        self.load(start)?;
        while self.members.len() > size {
            if !self.shrink() {
                return None;
            }
        }
        self.run(size, REPAIR_MOVES).then(|| self.members.clone())
    }

    /// Moves from `start` holding at most `size` views, showing `visit` every state in which
    /// all rows below `first_soft` are met: its views and its unmet rows (all `first_soft` or
    /// above); `visit` returns whether to go on. `None` when `start` cannot be loaded or shrunk
    /// to `size`.
    pub(super) fn explore(
        &mut self,
        start: &[usize],
        size: usize,
        moves: usize,
        first_soft: usize,
        mut visit: impl FnMut(&[usize], &[usize]) -> bool,
    ) -> Option<()> {
        self.load(start)?;
        while self.members.len() > size {
            if !self.shrink() {
                return None;
            }
        }
        self.run_observed(size, moves, |s| {
            !s.short.iter().all(|&r| r >= first_soft) || visit(&s.members, &s.short)
        });
        Some(())
    }

    /// Starting from the feasible `start`, the smallest feasible selection the search finds
    /// with `moves` moves per size, stopping at `floor` views (a lower bound on the optimum).
    pub(super) fn minimise(&mut self, start: &[usize], floor: usize, moves: usize) -> Vec<usize> {
        let mut best = start.to_vec();
        if self.load(start).is_none() {
            return best;
        }
        while self.members.len() == best.len() && best.len() > floor && self.shrink() {
            let size = self.members.len();
            if !self.run(size, moves) {
                break;
            }
            best = self.members.clone();
        }
        best
    }
}

/// Lists of several items in one array: item `i`'s list is `list[start[i]..start[i + 1]]`.
struct FlatLists {
    list: Vec<u32>,
    start: Vec<usize>,
}

impl FlatLists {
    /// No lists yet.
    fn new() -> Self {
        Self {
            list: Vec::new(),
            start: vec![0],
        }
    }

    /// Lists of the given lengths, zero-filled, to be written in place.
    fn with_lengths(lengths: &[usize]) -> Self {
        let mut start = Vec::with_capacity(lengths.len() + 1);
        start.push(0);
        for &k in lengths {
            start.push(start[start.len() - 1] + k);
        }
        Self {
            list: vec![0; start[start.len() - 1]],
            start,
        }
    }

    /// Appends the next item's list.
    fn push(&mut self, items: impl Iterator<Item = u32>) {
        self.list.extend(items);
        self.start.push(self.list.len());
    }

    /// Where item `i`'s list lies in `list`.
    fn range(&self, i: usize) -> std::ops::Range<usize> {
        self.start[i]..self.start[i + 1]
    }

    /// Item `i`'s list.
    fn of(&self, i: usize) -> &[u32] {
        &self.list[self.range(i)]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::covering::tests::{brute_force, instance, seeded_problem};

    #[test]
    fn minimise_reaches_the_brute_force_optimum_and_stays_feasible() {
        for seed in 0..10u64 {
            let (problem, fixed) = seeded_problem(seed, 2);
            let n = problem.n_views;
            let (on, off) = problem.propagate(0.0).expect("feasible at β = 0");
            // Everything allowed is feasible at β = 0.
            let all: Vec<usize> = (0..n).filter(|&v| !bit(&off, v)).collect();
            assert!(problem.is_feasible(&all, 0.0));
            let (_, optimum) = brute_force(&problem, &[0.0]);
            let found = LocalSearch::new(&problem, 0.0, &on, &off, seed).minimise(&all, 0, 10_000);
            assert!(problem.is_feasible(&found, 0.0), "seed {seed}: infeasible");
            assert_eq!(found.len(), optimum, "seed {seed}: not the optimum");
            for f in &fixed {
                assert!(found.contains(f), "seed {seed}: fixed view dropped");
            }
            // A floor stops the search there.
            let stopped = LocalSearch::new(&problem, 0.0, &on, &off, seed).minimise(
                &all,
                all.len() - 1,
                10_000,
            );
            assert_eq!(stopped.len(), all.len() - 1);
            assert!(problem.is_feasible(&stopped, 0.0));
        }
    }

    #[test]
    fn explore_shows_only_states_meeting_the_hard_rows_and_stops_when_asked() {
        let beta = 0.0;
        let mut shown = 0;
        for seed in 0..8u64 {
            let (problem, _) = seeded_problem(seed, 1);
            let words = problem.words;
            let (on, off) = (vec![0; words], vec![0; words]);
            // The second half of the rows is soft: states may leave it unmet.
            let first_soft = problem.rows.len() / 2;
            let hard = CoveringProblem {
                rows: problem.rows[..first_soft].to_vec(),
                ..problem.clone()
            };
            let all: Vec<usize> = (0..problem.n_views).collect();
            // A small selection meeting the hard rows, which leaves some soft row unmet.
            let start = LocalSearch::new(&hard, beta, &on, &off, seed).minimise(&all, 0, 2_000);
            if !hard.is_feasible(&start, beta) || problem.is_feasible(&start, beta) {
                continue;
            }
            let mut visits = 0;
            let mut search = LocalSearch::new(&problem, beta, &on, &off, seed);
            let loaded = search.explore(&start, start.len(), 500, first_soft, |members, unmet| {
                visits += 1;
                assert!(members.len() <= start.len(), "seed {seed}: too many views");
                assert!(
                    hard.is_feasible(members, beta),
                    "seed {seed}: a hard row unmet"
                );
                assert!(unmet.iter().all(|&r| r >= first_soft));
                for &r in unmet {
                    let seen = ones(&problem.rows[r].views)
                        .filter(|v| members.contains(v))
                        .count();
                    assert!(
                        seen < problem.rows[r].need as usize,
                        "seed {seed}: row {r} met"
                    );
                }
                true
            });
            assert!(loaded.is_some());
            shown += visits;
            // Stopped at the first state shown.
            let mut after_stop = 0;
            let mut search = LocalSearch::new(&problem, beta, &on, &off, seed);
            search.explore(&start, start.len(), 500, first_soft, |_, _| {
                after_stop += 1;
                false
            });
            assert!(after_stop <= 1, "seed {seed}: went on after being stopped");
        }
        assert!(shown > 0, "no state was shown");
    }

    #[test]
    fn kept_gains_and_losses_match_their_definitions_after_every_phase() {
        for seed in 0..6u64 {
            let (problem, _) = seeded_problem(seed, 1);
            let words = problem.words;
            let mut search =
                LocalSearch::new(&problem, 1.5, &vec![0; words], &vec![0; words], seed);
            assert!(search.scores_consistent(), "seed {seed}: fresh");
            let all: Vec<usize> = (0..problem.n_views).collect();
            search.load(&all).expect("no locked views");
            assert!(search.scores_consistent(), "seed {seed}: loaded");
            let size = search.members.len().saturating_sub(2);
            while search.members.len() > size && search.shrink() {}
            assert!(search.scores_consistent(), "seed {seed}: shrunk");
            search.run(size, 300);
            assert!(search.scores_consistent(), "seed {seed}: after moves");
            assert!(search.weight.iter().any(|&w| w > 1) || search.short.is_empty());
        }
    }

    #[test]
    fn repair_resolves_conflicts_of_a_start_from_a_smaller_beta() {
        let mut repaired_count = 0;
        for seed in 0..10u64 {
            let n = 12;
            let (vis, _, positions) = instance(n, 6, 100 + seed);
            // Single-view needs leave room for the distance rule.
            let reqs = vec![1; 6];
            let problem = CoveringProblem::new(&vis, &reqs, &positions, &vec![true; n], &[], 0)
                .expect("valid");
            let grid = crate::covering::beta_grid();
            let (beta, _) = brute_force(&problem, &grid);
            if beta == 0.0 {
                continue;
            }
            let (on, off) = problem.propagate(beta).expect("feasible");
            // All views: feasible at β = 0, full of conflicts at β.
            let all: Vec<usize> = (0..n).collect();
            let repaired = LocalSearch::new(&problem, beta, &on, &off, seed)
                .repair(&all, n)
                .expect("the search repairs a small feasible instance");
            assert!(problem.is_feasible(&repaired, beta), "seed {seed}");
            repaired_count += 1;
        }
        assert!(
            repaired_count >= 3,
            "only {repaired_count} instances had a β > 0"
        );
    }
}
