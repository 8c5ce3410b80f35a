//! Sums split into a fixed number of parts ("shards") and added along a fixed tree, so that the
//! ranks of a job can share the work of one sum and still get one process's bits.
//!
//! A sum over a batch is cut into `shards` leaves by [`parts`]. The leaves are added pairwise,
//! level by level: node `(level, i)` covers leaves `i·2^level .. (i+1)·2^level` (cut at the
//! last leaf), and is its left child plus its right child, or its left child alone when the
//! right one would start past the last leaf. Every node's value therefore depends only on the
//! leaves it covers, never on who computed it.
//!
//! Rank `r` of `K` owns the contiguous leaves [`owned`]. It computes the largest nodes that lie
//! wholly inside them (one node when the shares line up with the tree, as for K dividing a
//! power-of-two `shards`; a few otherwise), the ranks all-gather those nodes, and every rank
//! adds the rest of the tree from them. One process computes every node itself. Either way
//! the root is the same, bit for bit, for every K; only `shards` changes the rounding.

use std::collections::HashMap;
use std::ops::Range;

/// The `count` contiguous parts of `0..len`: part `g` is `⌈g·len/count⌉ .. ⌈(g+1)·len/count⌉`
/// (so two parts split as `len.div_ceil(2)`).
pub(crate) fn parts(len: usize, count: usize) -> Vec<Range<usize>> {
    let count = count.max(1);
    let at = |g: usize| (g * len).div_ceil(count);
    (0..count).map(|g| at(g)..at(g + 1)).collect()
}

/// The leaves of `shards` that rank `rank` of `size` computes: `⌊r·S/K⌋ .. ⌊(r+1)·S/K⌋`
/// (empty for some ranks when there are more ranks than shards).
pub(crate) fn owned(rank: usize, size: usize, shards: usize) -> Range<usize> {
    rank * shards / size..(rank + 1) * shards / size
}

/// A node of the tree: `(level, index)`.
type Node = (u32, usize);

/// The leaves node `(level, i)` covers, among `shards`.
fn covers(shards: usize, (level, i): Node) -> Range<usize> {
    let start = i << level;
    start..((i + 1) << level).min(shards)
}

/// The tree's root: the level at which one node covers all `shards` leaves.
fn root(shards: usize) -> Node {
    (shards.max(1).next_power_of_two().trailing_zeros(), 0)
}

/// The largest nodes lying wholly inside `leaves`, left to right: together they cover it.
fn nodes_within(shards: usize, leaves: Range<usize>) -> Vec<Node> {
    let mut nodes = Vec::new();
    let mut at = leaves.start;
    while at < leaves.end {
        let mut level = 0;
        loop {
            let up = level + 1;
            let aligned = at.is_multiple_of(1usize << up);
            if !aligned || covers(shards, (up, at >> up)).end > leaves.end || up > root(shards).0 {
                break;
            }
            level = up;
        }
        nodes.push((level, at >> level));
        at = covers(shards, (level, at >> level)).end;
    }
    nodes
}

/// Node `node`'s value: from `known` when some rank sent it, else from its children, down to
/// the leaves that `leaf` computes.
fn value(
    shards: usize,
    node: Node,
    known: &HashMap<Node, &[f64]>,
    leaf: &mut dyn FnMut(usize) -> Vec<f64>,
) -> Vec<f64> {
    if let Some(v) = known.get(&node) {
        return v.to_vec();
    }
    let (level, i) = node;
    if level == 0 {
        return leaf(i);
    }
    let mut left = value(shards, (level - 1, 2 * i), known, leaf);
    let right = (level - 1, 2 * i + 1);
    if covers(shards, right).start < shards {
        // A known right child is added where it lies, without a copy.
        match known.get(&right) {
            Some(r) => add(&mut left, r),
            None => add(&mut left, &value(shards, right, known, leaf)),
        }
    }
    left
}

fn add(left: &mut [f64], right: &[f64]) {
    for (x, y) in left.iter_mut().zip(right) {
        *x += y;
    }
}

/// The tree sum of `shards` leaves of `len` numbers each, as rank `rank` of `size` computes it:
/// `leaf(g)` for its own leaves only, `exchange` to trade its nodes (concatenated, in order)
/// for every rank's (concatenated in rank order). Separated from [`super::Exchange`] so that
/// tests can play every rank of a job in one process.
pub(crate) fn tree_sum_as(
    rank: usize,
    size: usize,
    shards: usize,
    len: usize,
    leaf: &mut dyn FnMut(usize) -> Vec<f64>,
    exchange: impl FnOnce(Vec<f64>, &[usize]) -> Vec<f64>,
) -> Vec<f64> {
    let shards = shards.max(1);
    if size == 1 {
        return value(shards, root(shards), &HashMap::new(), leaf);
    }
    let nodes_of = |r: usize| nodes_within(shards, owned(r, size, shards));
    let mut mine = Vec::new();
    for node in nodes_of(rank) {
        let v = value(shards, node, &HashMap::new(), leaf);
        assert_eq!(v.len(), len, "a leaf of the tree sum has the wrong length");
        if mine.is_empty() {
            mine = v;
        } else {
            mine.extend_from_slice(&v);
        }
    }
    let counts: Vec<usize> = (0..size).map(|r| nodes_of(r).len() * len).collect();
    let all = exchange(mine, &counts);
    let mut known = HashMap::new();
    let mut at = 0;
    for r in 0..size {
        for node in nodes_of(r) {
            known.insert(node, &all[at..at + len]);
            at += len;
        }
    }
    value(shards, root(shards), &known, leaf)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A leaf whose sums round differently in different orders.
    fn leaf_of(g: usize) -> Vec<f64> {
        (0..5)
            .map(|j| ((g * 7 + j * 3) as f64 * 0.731).sin() * 10f64.powi((g % 5) as i32 - 2))
            .collect()
    }

    /// Every rank of a `size`-rank job, played in turn, each with the exchange done by hand.
    fn job(size: usize, shards: usize) -> Vec<Vec<f64>> {
        let sent: Vec<Vec<f64>> = (0..size)
            .map(|r| {
                let mut mine = Vec::new();
                tree_sum_as(r, size, shards, 5, &mut leaf_of, |m, counts| {
                    mine = m;
                    vec![0.0; counts.iter().sum()]
                });
                mine
            })
            .collect();
        (0..size)
            .map(|r| {
                let mut computed = Vec::new();
                let sum = tree_sum_as(
                    r,
                    size,
                    shards,
                    5,
                    &mut |g| {
                        computed.push(g);
                        leaf_of(g)
                    },
                    |_, counts| {
                        let all = sent.concat();
                        assert_eq!(counts.iter().sum::<usize>(), all.len());
                        all
                    },
                );
                // A rank computes only its own leaves, however the tree lies.
                let own = owned(r, size, shards);
                assert!(computed.iter().all(|g| own.contains(g)), "rank {r}");
                sum
            })
            .collect()
    }

    #[test]
    fn every_number_of_ranks_gets_the_bits_of_one_process() {
        for shards in 1..=13 {
            let solo = tree_sum_as(0, 1, shards, 5, &mut leaf_of, |_, _| unreachable!());
            for size in 1..=shards + 2 {
                for (r, sum) in job(size, shards).iter().enumerate() {
                    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                    assert_eq!(bits(sum), bits(&solo), "S = {shards}, K = {size}, rank {r}");
                }
            }
        }
    }

    #[test]
    fn the_tree_adds_pairwise_by_hand() {
        let l = |g: usize| vec![g as f64 + 1.0, if g == 0 { 1e16 } else { 1.0 }];
        let solo = |s: usize| tree_sum_as(0, 1, s, 2, &mut |g| l(g), |_, _| unreachable!());
        assert_eq!(solo(1), l(0));
        let (a, b, c) = (l(0), l(1), l(2));
        assert_eq!(solo(2), vec![a[0] + b[0], a[1] + b[1]]);
        // Three leaves: (a + b) + c, the third passing up alone.
        assert_eq!(solo(3), vec![(a[0] + b[0]) + c[0], (a[1] + b[1]) + c[1]]);
        // (1e16 + 1) + 1 rounds otherwise than 1e16 + (1 + 1): the order is the tree's.
        assert_ne!((a[1] + b[1]) + c[1], a[1] + (b[1] + c[1]));
        let d = l(3);
        let four = vec![(a[0] + b[0]) + (c[0] + d[0]), (a[1] + b[1]) + (c[1] + d[1])];
        assert_eq!(solo(4), four);
    }

    #[test]
    fn nodes_cover_a_share_exactly() {
        assert_eq!(nodes_within(8, 0..8), vec![(3, 0)]);
        assert_eq!(nodes_within(8, 4..8), vec![(2, 1)]);
        assert_eq!(nodes_within(8, 2..7), vec![(1, 1), (1, 2), (0, 6)]);
        // The last node of a level may be cut short: leaves 4..5 of 5 are node (2, 1).
        assert_eq!(nodes_within(5, 4..5), vec![(2, 1)]);
        assert_eq!(nodes_within(5, 3..5), vec![(0, 3), (2, 1)]);
        assert_eq!(owned(0, 3, 8), 0..2);
        assert_eq!(owned(2, 3, 8), 5..8);
        assert_eq!(owned(3, 5, 2), 1..1);
        assert_eq!(parts(5, 2), vec![0..3, 3..5]);
        assert_eq!(parts(64, 4), vec![0..16, 16..32, 32..48, 48..64]);
    }
}
