//! Sets as bit rows (of views, or of rows in the local search): one bit per member, 64 to a
//! word.

/// Whether view `i` is in `set`.
pub(super) fn bit(set: &[u64], i: usize) -> bool {
    set[i / 64] & (1 << (i % 64)) != 0
}

/// Puts view `i` into `set`.
pub(super) fn set_bit(set: &mut [u64], i: usize) {
    set[i / 64] |= 1 << (i % 64);
}

/// Takes view `i` out of `set`.
pub(super) fn clear_bit(set: &mut [u64], i: usize) {
    set[i / 64] &= !(1 << (i % 64));
}

/// The set of `words` words holding the views of `selection`.
pub(super) fn from_views(words: usize, selection: &[usize]) -> Vec<u64> {
    let mut bits = vec![0u64; words];
    for &v in selection {
        set_bit(&mut bits, v);
    }
    bits
}

/// The number of views in `set`.
pub(super) fn popcount(set: &[u64]) -> u32 {
    set.iter().map(|w| w.count_ones()).sum()
}

/// The views in `set`, ascending.
pub(super) fn ones(set: &[u64]) -> impl Iterator<Item = usize> + '_ {
    set.iter().enumerate().flat_map(|(w, &word)| {
        let mut bits = word;
        std::iter::from_fn(move || {
            if bits == 0 {
                return None;
            }
            let b = bits.trailing_zeros() as usize;
            bits &= bits - 1;
            Some(w * 64 + b)
        })
    })
}
