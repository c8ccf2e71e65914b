//! Cut separation for the path stage's TSP relaxation: the subtours of a support graph (its
//! components and its global minimum cut) and violated blossom inequalities.

/// Global minimum cut of a small dense weighted graph (Stoer–Wagner): `(weight, one side)`.
pub(super) fn min_cut(w: &[f64], n: usize) -> (f64, Vec<usize>) {
    let mut groups: Vec<Vec<usize>> = (0..n).map(|i| vec![i]).collect();
    let mut weights = w.to_vec();
    let mut active: Vec<usize> = (0..n).collect();
    let mut best = (f64::INFINITY, Vec::new());
    while active.len() > 1 {
        // Maximum-adjacency ordering of the active (merged) vertices.
        let mut in_a = vec![false; n];
        let mut key = vec![0.0f64; n];
        let mut order = Vec::with_capacity(active.len());
        for _ in 0..active.len() {
            let next = active
                .iter()
                .copied()
                .filter(|&v| !in_a[v])
                .max_by(|&a, &b| key[a].total_cmp(&key[b]));
            let Some(next) = next else { break };
            in_a[next] = true;
            order.push(next);
            for &v in &active {
                if !in_a[v] {
                    key[v] += weights[next * n + v];
                }
            }
        }
        let (s, t) = (order[order.len() - 2], order[order.len() - 1]);
        if key[t] < best.0 {
            best = (key[t], groups[t].clone());
        }
        let moved = std::mem::take(&mut groups[t]);
        groups[s].extend(moved);
        for &v in &active {
            if v != s {
                weights[s * n + v] += weights[t * n + v];
                weights[v * n + s] = weights[s * n + v];
            }
        }
        active.retain(|&v| v != t);
    }
    best
}

pub(super) fn components(adj: &[f64], n: usize, threshold: f64) -> Vec<Vec<usize>> {
    let mut seen = vec![false; n];
    let mut out = Vec::new();
    for s in 0..n {
        if seen[s] {
            continue;
        }
        let mut comp = vec![s];
        seen[s] = true;
        let mut k = 0;
        while k < comp.len() {
            let u = comp[k];
            for v in 0..n {
                if !seen[v] && adj[u * n + v] > threshold {
                    seen[v] = true;
                    comp.push(v);
                }
            }
            k += 1;
        }
        out.push(comp);
    }
    out
}

/// The right-hand side of a blossom with a handle of `handle` nodes and `teeth` (odd) teeth.
pub(super) fn blossom_bound(handle: usize, teeth: usize) -> f64 {
    handle as f64 + ((teeth - 1) / 2) as f64
}

/// Violated blossom (2-matching) inequalities of an LP point: a handle `H` (a component of the
/// fractional edges) and an odd set `T` of at least three disjoint edges at 1 leaving it give
/// `x(E(H)) + x(T) ≤ |H| + (|T| − 1) / 2`, valid for every tour (Padberg and Rao's fast
/// heuristic). Each as (handle, tooth edge indices).
pub(super) fn blossoms(
    x: &[f64],
    edges: &[(usize, usize)],
    m: usize,
) -> Vec<(Vec<usize>, Vec<usize>)> {
    let eps = 1e-6;
    let mut fractional = vec![0.0; m * m];
    for (k, &(i, j)) in edges.iter().enumerate() {
        if x[k] > eps && x[k] < 1.0 - eps {
            fractional[i * m + j] = 1.0;
            fractional[j * m + i] = 1.0;
        }
    }
    let mut out = Vec::new();
    for handle in components(&fractional, m, 0.5) {
        if handle.len() < 2 || handle.len() > m - 2 {
            continue;
        }
        let mut inside = vec![false; m];
        for &v in &handle {
            inside[v] = true;
        }
        let mut teeth = Vec::new();
        let mut outer_used = vec![false; m];
        let mut disjoint = true;
        let mut lhs = 0.0;
        for (k, &(i, j)) in edges.iter().enumerate() {
            if inside[i] && inside[j] {
                lhs += x[k];
            } else if inside[i] != inside[j] && x[k] >= 1.0 - eps {
                let outer = if inside[i] { j } else { i };
                if std::mem::replace(&mut outer_used[outer], true) {
                    disjoint = false;
                }
                teeth.push(k);
                lhs += x[k];
            }
        }
        let t = teeth.len();
        if !disjoint || t < 3 || t % 2 == 0 {
            continue;
        }
        let rhs = blossom_bound(handle.len(), t);
        if lhs > rhs + 1e-6 {
            out.push((handle, teeth));
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blossoms_cut_off_the_two_triangles_point_and_hold_for_every_tour() {
        // Two triangles at 1/2 joined by a perfect matching at 1: every degree is 2 and every
        // cut at least 2, but the blossom with handle {0, 1, 2} and the matching as teeth
        // is violated (4.5 > 4).
        let m = 6;
        let edges: Vec<(usize, usize)> = (0..m)
            .flat_map(|i| (i + 1..m).map(move |j| (i, j)))
            .collect();
        let value = |&(i, j): &(usize, usize)| match (i, j) {
            (0, 1) | (0, 2) | (1, 2) | (3, 4) | (3, 5) | (4, 5) => 0.5,
            (0, 3) | (1, 4) | (2, 5) => 1.0,
            _ => 0.0,
        };
        let x: Vec<f64> = edges.iter().map(value).collect();
        let found = blossoms(&x, &edges, m);
        assert!(!found.is_empty(), "the blossom is found");
        for (handle, teeth) in &found {
            assert!(
                handle.len() == 3 && teeth.len() == 3,
                "{handle:?} {teeth:?}"
            );
            let bound = blossom_bound(handle.len(), teeth.len());
            let lhs = |y: &[f64]| -> f64 {
                edges
                    .iter()
                    .enumerate()
                    .filter(|(k, e)| {
                        (handle.contains(&e.0) && handle.contains(&e.1)) || teeth.contains(k)
                    })
                    .map(|(k, _)| y[k])
                    .sum()
            };
            assert!(lhs(&x) > bound + 0.4);
            // Every Hamiltonian cycle on the six nodes meets it.
            let mut perm: Vec<usize> = (1..m).collect();
            let mut tours = 0;
            loop {
                let mut y = vec![0.0; edges.len()];
                let cycle: Vec<usize> = std::iter::once(0).chain(perm.iter().copied()).collect();
                for w in 0..m {
                    let (a, b) = (cycle[w], cycle[(w + 1) % m]);
                    let k = edges
                        .iter()
                        .position(|&e| e == (a.min(b), a.max(b)))
                        .expect("an edge");
                    y[k] = 1.0;
                }
                assert!(lhs(&y) <= bound + 1e-9, "tour {cycle:?} violates it");
                tours += 1;
                // Next permutation (lexicographic).
                let Some(i) = (0..perm.len() - 1).rev().find(|&i| perm[i] < perm[i + 1]) else {
                    break;
                };
                let j = (i + 1..perm.len())
                    .rev()
                    .find(|&j| perm[j] > perm[i])
                    .expect("a larger element");
                perm.swap(i, j);
                perm[i + 1..].reverse();
            }
            assert_eq!(tours, 120);
        }
        // An integral tour violates none.
        let tour: Vec<f64> = edges
            .iter()
            .map(|&(i, j)| f64::from(u8::from(j == i + 1 || (i == 0 && j == m - 1))))
            .collect();
        assert!(blossoms(&tour, &edges, m).is_empty());
    }
}
