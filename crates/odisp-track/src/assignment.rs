//! One-to-one assignment: rows (tracks, true objects) to columns (detections, predictions) by the
//! Kuhn-Munkres method of the `pathfinding` crate.

use pathfinding::kuhn_munkres::{kuhn_munkres, kuhn_munkres_min};
use pathfinding::matrix::Matrix;

/// Costs are kept to this resolution in the integer matrix the solver needs.
const SCALE: f64 = 1e6;
/// The cost of a forbidden pair (or a padding cell): larger than any sum of allowed costs.
const FORBIDDEN: i64 = 1_000_000_000_000;

/// The pairs `(row, column)` of least total cost among those with the most allowed pairs. A cost
/// that is not finite (or above 1e5) forbids its pair. Rows and columns may differ in number.
pub fn min_cost(cost: &[Vec<f64>]) -> Vec<(usize, usize)> {
    let rows = cost.len();
    let cols = cost.first().map_or(0, |r| r.len());
    if rows == 0 || cols == 0 {
        return Vec::new();
    }
    assert!(cost.iter().all(|r| r.len() == cols), "a ragged cost matrix");
    let allowed = |c: f64| c.is_finite() && c <= 1e5;
    let n = rows.max(cols);
    let m = Matrix::from_fn(n, n, |(i, j)| {
        if i < rows && j < cols && allowed(cost[i][j]) {
            (cost[i][j].max(0.0) * SCALE).round() as i64
        } else {
            FORBIDDEN
        }
    });
    let (_, col_of) = kuhn_munkres_min(&m);
    col_of
        .into_iter()
        .enumerate()
        .filter(|&(i, j)| i < rows && j < cols && allowed(cost[i][j]))
        .collect()
}

/// The pairs `(row, column)` of greatest total weight; pairs of weight 0 or less are left out.
pub fn max_weight(weight: &[Vec<i64>]) -> Vec<(usize, usize)> {
    let rows = weight.len();
    let cols = weight.first().map_or(0, |r| r.len());
    if rows == 0 || cols == 0 {
        return Vec::new();
    }
    assert!(
        weight.iter().all(|r| r.len() == cols),
        "a ragged weight matrix"
    );
    let n = rows.max(cols);
    let m = Matrix::from_fn(n, n, |(i, j)| {
        if i < rows && j < cols {
            weight[i][j].max(0)
        } else {
            0
        }
    });
    let (_, col_of) = kuhn_munkres(&m);
    col_of
        .into_iter()
        .enumerate()
        .filter(|&(i, j)| i < rows && j < cols && weight[i][j] > 0)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    const X: f64 = f64::INFINITY;

    #[test]
    fn the_cheapest_assignment_beats_the_greedy_one() {
        // greedy takes (0, 0) at 0.1 and then (1, 1) at 0.9 (total 1.0); optimal is 0.2 + 0.3
        let c = vec![vec![0.1, 0.2], vec![0.3, 0.9]];
        assert_eq!(min_cost(&c), vec![(0, 1), (1, 0)]);
    }

    #[test]
    fn forbidden_pairs_are_never_returned_and_shapes_may_differ() {
        let c = vec![vec![0.5, X, X], vec![X, X, 0.2]];
        assert_eq!(min_cost(&c), vec![(0, 0), (1, 2)]);
        let tall = vec![vec![X], vec![0.4], vec![0.1]];
        assert_eq!(min_cost(&tall), vec![(2, 0)]);
        assert!(min_cost(&[vec![X, X]]).is_empty());
        assert!(min_cost(&[]).is_empty());
    }

    #[test]
    fn more_pairs_come_before_a_lower_cost() {
        // (0, 0) alone costs 0.1; two pairs (0, 1) + (1, 0) cost 1.8 but match both rows
        let c = vec![vec![0.1, 0.9], vec![0.9, X]];
        assert_eq!(min_cost(&c), vec![(0, 1), (1, 0)]);
    }

    #[test]
    fn the_heaviest_matching_of_counts() {
        // rows: true tracks, columns: predicted tracks, weights: frames matched together
        let w = vec![vec![5, 4, 0], vec![4, 0, 0], vec![0, 0, 0]];
        // 5 + 0 would leave row 1 out; 4 + 4 = 8 is the best
        assert_eq!(max_weight(&w), vec![(0, 1), (1, 0)]);
    }
}
