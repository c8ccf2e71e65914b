//! The heuristic open path: iterated local search (2-opt and Or-opt moves over neighbour
//! lists with don't-look bits, restarted from small double-bridge kicks).
//!
//! The open path from `start` with a free end is a tour over the nodes plus a dummy joined to
//! every node at no cost, with the edge dummy–start kept: the tour is stored as an array whose
//! first two entries are the dummy and the start, and no move breaks the edge between them.
//! Seeded and bounded by a number of kicks, so the same costs give the same path everywhere.
//! [`from_lp`] builds a start from an LP point of the path's TSP instead (the branch and cut
//! rounds each node's LP point that way and polishes it by a descent without kicks).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Nearest neighbours per node that moves may join it to (the dummy comes on top).
const NEIGHBOURS: usize = 10;
/// Kicks per node of the path.
const KICKS_PER_NODE: usize = 10;
/// Longest segment a kick moves.
const KICK_SEGMENT: usize = 10;
const SEED: u64 = 0x0590_7a7e;
/// Improvements below this are rounding noise.
const EPS: f64 = 1e-10;

struct Tour<'a> {
    cost: &'a [f64],
    n: usize,
    /// n + 1 entries: the dummy (node n) at 0, the start at 1.
    order: Vec<usize>,
    pos: Vec<usize>,
    near: Vec<Vec<usize>>,
    queue: std::collections::VecDeque<usize>,
    queued: Vec<bool>,
}

impl<'a> Tour<'a> {
    fn new(cost: &'a [f64], n: usize, path: &[usize]) -> Self {
        let m = n + 1;
        let mut order = Vec::with_capacity(m);
        order.push(n);
        order.extend_from_slice(path);
        let near = (0..n)
            .map(|a| {
                let mut others: Vec<usize> = (0..n).filter(|&b| b != a).collect();
                others.sort_by(|&x, &y| cost[a * n + x].total_cmp(&cost[a * n + y]));
                others.truncate(NEIGHBOURS);
                // The dummy first: joining it costs nothing (it moves the path's end).
                std::iter::once(n).chain(others).collect()
            })
            .collect();
        let mut tour = Self {
            cost,
            n,
            pos: vec![0; m],
            order,
            near,
            queue: std::collections::VecDeque::new(),
            queued: vec![false; m],
        };
        tour.reindex();
        tour
    }

    fn m(&self) -> usize {
        self.n + 1
    }

    fn c(&self, a: usize, b: usize) -> f64 {
        if a == self.n || b == self.n {
            0.0
        } else {
            self.cost[a * self.n + b]
        }
    }

    fn reindex(&mut self) {
        for (i, &v) in self.order.iter().enumerate() {
            self.pos[v] = i;
        }
    }

    fn at(&self, i: usize) -> usize {
        self.order[i % self.m()]
    }

    fn succ(&self, v: usize) -> usize {
        self.at(self.pos[v] + 1)
    }

    fn pred(&self, v: usize) -> usize {
        self.at(self.pos[v] + self.m() - 1)
    }

    /// Length of the open path (the dummy's edges cost nothing).
    fn length(&self) -> f64 {
        (1..self.n)
            .map(|i| self.c(self.order[i], self.order[i + 1]))
            .sum()
    }

    fn push(&mut self, v: usize) {
        if v != self.n && !self.queued[v] {
            self.queued[v] = true;
            self.queue.push_back(v);
        }
    }

    /// Replaces the edges at positions `i` and `j` (edge `k` joins entries `k` and `k + 1`)
    /// by reversing the entries between them. Neither may be the kept edge at 0.
    fn two_opt(&mut self, i: usize, j: usize) {
        let (lo, hi) = (i.min(j), i.max(j));
        debug_assert!(lo >= 1);
        self.order[lo + 1..=hi].reverse();
        for k in lo + 1..=hi {
            self.pos[self.order[k]] = k;
        }
    }

    /// A 2-opt move that joins `a` to one of its neighbours, if one improves the path.
    fn try_two_opt(&mut self, a: usize) -> bool {
        for forward in [true, false] {
            let b = if forward { self.succ(a) } else { self.pred(a) };
            let ab = self.c(a, b);
            for k in 0..self.near[a].len() {
                let c = self.near[a][k];
                let ac = self.c(a, c);
                if ac >= ab - EPS {
                    break;
                }
                let d = if forward { self.succ(c) } else { self.pred(c) };
                if c == b || d == a {
                    continue;
                }
                let gain = ab + self.c(c, d) - ac - self.c(b, d);
                if gain <= EPS {
                    continue;
                }
                // Edge positions: (a, b) and (c, d) forwards; (b, a) and (d, c) backwards.
                let (i, j) = if forward {
                    (self.pos[a], self.pos[c])
                } else {
                    (self.pos[b], self.pos[d])
                };
                if i == 0 || j == 0 {
                    continue;
                }
                self.two_opt(i, j);
                for v in [a, b, c, d] {
                    self.push(v);
                }
                return true;
            }
        }
        false
    }

    /// An Or-opt move of the segment of one to three entries starting at `a` to a place
    /// beside one of the neighbours of its ends, if one improves the path.
    fn try_or_opt(&mut self, a: usize) -> bool {
        let m = self.m();
        let p = self.pos[a];
        if p < 2 {
            return false;
        }
        for len in 1..=3usize {
            let e = p + len - 1;
            if e >= m {
                break;
            }
            let (s1, s2) = (self.order[p], self.order[e]);
            let (prev, next) = (self.order[p - 1], self.at(e + 1));
            let removed = self.c(prev, s1) + self.c(s2, next) - self.c(prev, next);
            if removed <= EPS {
                continue;
            }
            let mut best: Option<(f64, usize, bool)> = None;
            for &end in &[s1, s2] {
                for &w in &self.near[end] {
                    let wp = self.pos[w];
                    if (p..=e).contains(&wp) {
                        continue;
                    }
                    // The edges beside w: (w, succ w) at w's position, (pred w, w) before it.
                    for k in [wp, (wp + m - 1) % m] {
                        if k == 0 || (p - 1..=e).contains(&k) {
                            continue;
                        }
                        let (x, y) = (self.order[k], self.at(k + 1));
                        let xy = self.c(x, y);
                        for reversed in [false, true] {
                            let (first, last) = if reversed { (s2, s1) } else { (s1, s2) };
                            let gain = removed - (self.c(x, first) + self.c(last, y) - xy);
                            if gain > EPS && best.is_none_or(|(g, _, _)| gain > g) {
                                best = Some((gain, k, reversed));
                            }
                        }
                    }
                }
            }
            if let Some((_, k, reversed)) = best {
                let x = self.order[k];
                let y = self.at(k + 1);
                let mut segment: Vec<usize> = self.order[p..=e].to_vec();
                if reversed {
                    segment.reverse();
                }
                self.order.drain(p..=e);
                let at = self.order.iter().position(|&v| v == x).map_or(0, |i| i + 1);
                self.order.splice(at..at, segment);
                self.reindex();
                for v in [prev, next, s1, s2, x, y] {
                    self.push(v);
                }
                return true;
            }
        }
        false
    }

    /// Local search until no queued node has an improving move.
    fn descend(&mut self) {
        while let Some(a) = self.queue.pop_front() {
            self.queued[a] = false;
            if self.try_two_opt(a) || self.try_or_opt(a) {
                self.push(a);
            }
        }
    }

    /// Double bridge: swaps two short consecutive segments after the start.
    fn kick(&mut self, rng: &mut ChaCha8Rng) {
        let m = self.m();
        let max_len = KICK_SEGMENT.min((m - 2) / 2).max(1);
        let p1 = rng.random_range(1..m - 2);
        let p2 = (p1 + rng.random_range(1..=max_len)).min(m - 2);
        let p3 = (p2 + rng.random_range(1..=max_len)).min(m - 1);
        if !(p1 < p2 && p2 < p3) {
            return;
        }
        let ends = [
            self.order[p1],
            self.order[p1 + 1],
            self.order[p2],
            self.order[p2 + 1],
            self.order[p3],
            self.at(p3 + 1),
        ];
        // A C B D with A = ..=p1, B = p1+1..=p2, C = p2+1..=p3.
        self.order[p1 + 1..=p3].rotate_left(p2 - p1);
        self.reindex();
        for v in ends {
            self.push(v);
        }
    }
}

/// The shortest open path the search finds from `path` (a permutation starting at `start`).
pub(super) fn improve(cost: &[f64], n: usize, path: &[usize]) -> Vec<usize> {
    search(cost, n, path, KICKS_PER_NODE * n)
}

/// The local optimum that 2-opt and Or-opt moves reach from `path`, without kicks.
pub(super) fn polish(cost: &[f64], n: usize, path: &[usize]) -> Vec<usize> {
    search(cost, n, path, 0)
}

/// The descent from `path`, then `kicks` kicks each followed by a descent, keeping the best.
fn search(cost: &[f64], n: usize, path: &[usize], kicks: usize) -> Vec<usize> {
    if n < 4 {
        return path.to_vec();
    }
    let mut tour = Tour::new(cost, n, path);
    for v in 0..n {
        tour.push(v);
    }
    tour.descend();
    let mut best = tour.order.clone();
    let mut best_length = tour.length();
    let mut rng = ChaCha8Rng::seed_from_u64(SEED);
    for _ in 0..kicks {
        tour.kick(&mut rng);
        tour.descend();
        let length = tour.length();
        if length < best_length - EPS {
            best_length = length;
            best.clone_from(&tour.order);
        } else if length > best_length + EPS {
            tour.order.clone_from(&best);
            tour.reindex();
        }
    }
    best[1..].to_vec()
}

/// A path from `start` built from an LP point of the path's TSP: `x[k]` is the LP value of edge
/// `edges[k]` over the nodes plus the dummy `n`. Edges between views join greedily, the largest
/// LP value first (the shorter edge among equals, then the lower index), wherever both ends
/// still have a free degree (the start has one: its other edge is the dummy's) and no cycle
/// closes; the fragments are then chained from the start's, each time to the nearest free end.
/// The LP after its cuts is usually close to an optimal tour, so this start differs from the
/// nearest-neighbour one where the search from that one stalls.
pub(super) fn from_lp(
    cost: &[f64],
    n: usize,
    start: usize,
    edges: &[(usize, usize)],
    x: &[f64],
) -> Vec<usize> {
    let mut order: Vec<usize> = (0..edges.len().min(x.len()))
        .filter(|&k| edges[k].1 < n && x[k] > 1e-9)
        .collect();
    let length = |k: usize| cost[edges[k].0 * n + edges[k].1];
    order.sort_by(|&a, &b| {
        x[b].total_cmp(&x[a])
            .then(length(a).total_cmp(&length(b)))
            .then(a.cmp(&b))
    });
    let mut adjacent: Vec<Vec<usize>> = vec![Vec::with_capacity(2); n];
    let free =
        |adjacent: &[Vec<usize>], v: usize| adjacent[v].len() < if v == start { 1 } else { 2 };
    // Union–find over fragments, so no edge closes a cycle.
    let mut parent: Vec<usize> = (0..n).collect();
    fn root(parent: &mut [usize], mut v: usize) -> usize {
        while parent[v] != v {
            parent[v] = parent[parent[v]];
            v = parent[v];
        }
        v
    }
    for k in order {
        let (a, b) = edges[k];
        if !free(&adjacent, a) || !free(&adjacent, b) {
            continue;
        }
        let (ra, rb) = (root(&mut parent, a), root(&mut parent, b));
        if ra == rb {
            continue;
        }
        parent[ra] = rb;
        adjacent[a].push(b);
        adjacent[b].push(a);
    }
    // Walks a fragment from its end `from`, appending its nodes to `path`.
    let walk = |path: &mut Vec<usize>, used: &mut [bool], from: usize| {
        let (mut prev, mut v) = (usize::MAX, from);
        loop {
            path.push(v);
            used[v] = true;
            match adjacent[v].iter().find(|&&w| w != prev) {
                Some(&w) => (prev, v) = (v, w),
                None => break,
            }
        }
    };
    let mut path = Vec::with_capacity(n);
    let mut used = vec![false; n];
    walk(&mut path, &mut used, start);
    while path.len() < n {
        let last = path[path.len() - 1];
        // The nearest end of a fragment not used yet (a fragment's ends have degree < 2).
        let next = (0..n)
            .filter(|&v| !used[v] && adjacent[v].len() < 2)
            .min_by(|&a, &b| {
                cost[last * n + a]
                    .total_cmp(&cost[last * n + b])
                    .then(a.cmp(&b))
            });
        let Some(next) = next else { break };
        walk(&mut path, &mut used, next);
    }
    path
}

#[cfg(test)]
mod tests {
    use super::super::{held_karp, path_cost};
    use super::*;

    fn plane_instance(n: usize, seed: u64) -> Vec<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let pts: Vec<[f64; 2]> = (0..n).map(|_| [rng.random(), rng.random()]).collect();
        (0..n * n)
            .map(|k| {
                let (a, b) = (pts[k / n], pts[k % n]);
                (a[0] - b[0]).hypot(a[1] - b[1])
            })
            .collect()
    }

    #[test]
    fn the_search_keeps_a_path_from_the_start_and_never_lengthens_it() {
        for n in [4usize, 5, 8, 17, 40, 90] {
            for seed in 0..3u64 {
                let cost = plane_instance(n, seed * 101 + n as u64);
                let start = (seed as usize * 7) % n;
                // A poor start: the nodes in index order after the start.
                let from: Vec<usize> = std::iter::once(start)
                    .chain((0..n).filter(|&v| v != start))
                    .collect();
                let found = improve(&cost, n, &from);
                assert_eq!(found[0], start, "n={n} seed={seed}");
                let mut sorted = found.clone();
                sorted.sort_unstable();
                assert_eq!(sorted, (0..n).collect::<Vec<_>>(), "n={n} seed={seed}");
                assert!(path_cost(&cost, n, &found) <= path_cost(&cost, n, &from) + 1e-12);
                // Seeded: the same costs give the same path.
                assert_eq!(found, improve(&cost, n, &from));
            }
        }
    }

    /// The TSP's edges over `n` nodes and the dummy `n`, as the path stage numbers them.
    fn tsp_edges(n: usize) -> Vec<(usize, usize)> {
        (0..=n)
            .flat_map(|i| (i + 1..=n).map(move |j| (i, j)))
            .collect()
    }

    fn is_path_from(path: &[usize], n: usize, start: usize) -> bool {
        let mut sorted = path.to_vec();
        sorted.sort_unstable();
        path.first() == Some(&start) && sorted == (0..n).collect::<Vec<_>>()
    }

    #[test]
    fn an_lp_point_of_a_path_rounds_to_that_path() {
        for n in [4usize, 9, 30] {
            for seed in 0..4u64 {
                let cost = plane_instance(n, seed + 7 * n as u64);
                let mut rng = ChaCha8Rng::seed_from_u64(seed);
                let start = rng.random_range(0..n);
                let mut path: Vec<usize> = (0..n).filter(|&v| v != start).collect();
                for i in (1..path.len()).rev() {
                    path.swap(i, rng.random_range(0..=i));
                }
                path.insert(0, start);
                let edges = tsp_edges(n);
                let mut x = vec![0.0; edges.len()];
                let ends = [(start, n), (path[n - 1], n)];
                for (k, &(i, j)) in edges.iter().enumerate() {
                    let on_path = path
                        .windows(2)
                        .any(|w| (w[0].min(w[1]), w[0].max(w[1])) == (i, j));
                    if on_path || ends.contains(&(i, j)) {
                        x[k] = 1.0;
                    }
                }
                assert_eq!(
                    from_lp(&cost, n, start, &edges, &x),
                    path,
                    "n={n} seed={seed}"
                );
            }
        }
    }

    #[test]
    fn any_lp_point_rounds_to_a_path_from_the_start() {
        for n in [4usize, 5, 12, 40] {
            for seed in 0..6u64 {
                let cost = plane_instance(n, seed * 3 + n as u64);
                let mut rng = ChaCha8Rng::seed_from_u64(seed + 100);
                let start = rng.random_range(0..n);
                let edges = tsp_edges(n);
                // Values on a random third of the edges, halves and ones among them: subtours,
                // nodes of degree above two and nodes with no edge at all.
                let x: Vec<f64> = edges
                    .iter()
                    .map(|_| match rng.random_range(0..6) {
                        0 => 0.5,
                        1 => 1.0,
                        _ => 0.0,
                    })
                    .collect();
                let path = from_lp(&cost, n, start, &edges, &x);
                assert!(is_path_from(&path, n, start), "n={n} seed={seed}: {path:?}");
                let polished = polish(&cost, n, &path);
                assert!(is_path_from(&polished, n, start));
                assert!(path_cost(&cost, n, &polished) <= path_cost(&cost, n, &path) + 1e-12);
            }
        }
    }

    #[test]
    fn the_search_finds_the_optimum_of_small_instances() {
        for seed in 0..20u64 {
            let n = 13;
            let cost = plane_instance(n, seed);
            let from: Vec<usize> = (0..n).collect();
            let found = improve(&cost, n, &from);
            let exact = held_karp(&cost, n, 0);
            assert!(
                (path_cost(&cost, n, &found) - exact.cost).abs() < 1e-9,
                "seed {seed}: {} vs {}",
                path_cost(&cost, n, &found),
                exact.cost
            );
        }
    }
}
