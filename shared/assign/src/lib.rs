#![warn(missing_docs)]
//! # skywatch-assign
//!
//! Linear assignment by shortest augmenting paths (Jonker–Volgenant), for
//! rectangular cost matrices. Each row is augmented along a Dijkstra-like shortest
//! path with dual potentials (the JV core, as in LAPJV without its initialisation
//! heuristics); O(n²·m) worst case, much less on the sparse gated matrices of
//! tracking.
//!
//! ```
//! use skywatch_assign::Assignment;
//! let cost = [4.0, 1.0, 3.0,
//!             2.0, 0.0, 5.0,
//!             3.0, 2.0, 2.0];
//! let mut lap = Assignment::default();
//! let total = lap.solve(&cost, 3, 3).unwrap();
//! assert_eq!(lap.row_to_col(), &[Some(1), Some(0), Some(2)]);
//! assert_eq!(total, 5.0);
//! ```

/// Errors of the assignment solver.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum AssignError {
    /// The cost slice does not hold `rows * cols` entries.
    #[error("cost matrix has {len} entries, expected {rows}x{cols}")]
    BadShape {
        /// Entries given.
        len: usize,
        /// Rows asked for.
        rows: usize,
        /// Columns asked for.
        cols: usize,
    },
    /// A cost is NaN or infinite.
    #[error("cost matrix holds a NaN or infinite entry")]
    NonFinite,
}

/// Reusable solver: buffers are kept between calls.
#[derive(Debug, Default, Clone)]
pub struct Assignment {
    u: Vec<f64>,
    v: Vec<f64>,
    shortest: Vec<f64>,
    path: Vec<usize>,
    col4row: Vec<usize>,
    row4col: Vec<usize>,
    visited_rows: Vec<bool>,
    visited_cols: Vec<bool>,
    remaining: Vec<usize>,
    result: Vec<Option<usize>>,
    transposed: Vec<f64>,
}

const NONE: usize = usize::MAX;

impl Assignment {
    /// Solves min Σ cost[r][c] over a matching that covers min(rows, cols) rows or
    /// columns. `cost` is row-major `rows x cols`. Returns the total cost; the
    /// matching is in [`Assignment::row_to_col`].
    pub fn solve(&mut self, cost: &[f64], rows: usize, cols: usize) -> Result<f64, AssignError> {
        if cost.len() != rows * cols {
            return Err(AssignError::BadShape {
                len: cost.len(),
                rows,
                cols,
            });
        }
        if cost.iter().any(|c| !c.is_finite()) {
            return Err(AssignError::NonFinite);
        }
        self.result.clear();
        self.result.resize(rows, None);
        if rows == 0 || cols == 0 {
            return Ok(0.0);
        }
        if rows <= cols {
            self.core(cost, rows, cols, false);
        } else {
            let mut t = std::mem::take(&mut self.transposed);
            t.clear();
            t.resize(rows * cols, 0.0);
            for r in 0..rows {
                for c in 0..cols {
                    t[c * rows + r] = cost[r * cols + c];
                }
            }
            self.core(&t, cols, rows, true);
            self.transposed = t;
        }
        let mut total = 0.0;
        for (r, c) in self.result.iter().enumerate() {
            if let Some(c) = c {
                total += cost[r * cols + c];
            }
        }
        Ok(total)
    }

    /// For each row, the column assigned to it (None when rows > cols and the row
    /// was left out).
    pub fn row_to_col(&self) -> &[Option<usize>] {
        &self.result
    }

    /// Shortest augmenting path for `n <= m`; writes `self.result` (rows of the
    /// original problem).
    fn core(&mut self, cost: &[f64], n: usize, m: usize, transposed: bool) {
        self.u.clear();
        self.u.resize(n, 0.0);
        self.v.clear();
        self.v.resize(m, 0.0);
        self.col4row.clear();
        self.col4row.resize(n, NONE);
        self.row4col.clear();
        self.row4col.resize(m, NONE);
        self.path.clear();
        self.path.resize(m, NONE);
        self.shortest.clear();
        self.shortest.resize(m, f64::INFINITY);
        self.visited_rows.clear();
        self.visited_rows.resize(n, false);
        self.visited_cols.clear();
        self.visited_cols.resize(m, false);

        for cur_row in 0..n {
            self.shortest.fill(f64::INFINITY);
            self.visited_rows.fill(false);
            self.visited_cols.fill(false);
            self.remaining.clear();
            self.remaining.extend((0..m).rev());
            let mut min_val = 0.0;
            let mut i = cur_row;
            let mut sink = NONE;
            while sink == NONE {
                self.visited_rows[i] = true;
                let mut index = NONE;
                let mut lowest = f64::INFINITY;
                for (it, &j) in self.remaining.iter().enumerate() {
                    let r = min_val + cost[i * m + j] - self.u[i] - self.v[j];
                    if r < self.shortest[j] {
                        self.path[j] = i;
                        self.shortest[j] = r;
                    }
                    if self.shortest[j] < lowest
                        || (self.shortest[j] == lowest && self.row4col[j] == NONE)
                    {
                        lowest = self.shortest[j];
                        index = it;
                    }
                }
                min_val = lowest;
                let j = self.remaining.swap_remove(index);
                self.visited_cols[j] = true;
                if self.row4col[j] == NONE {
                    sink = j;
                } else {
                    i = self.row4col[j];
                }
            }
            self.u[cur_row] += min_val;
            for r in 0..n {
                if self.visited_rows[r] && r != cur_row {
                    let c = self.col4row[r];
                    self.u[r] += min_val - self.shortest[c];
                }
            }
            for c in 0..m {
                if self.visited_cols[c] {
                    self.v[c] -= min_val - self.shortest[c];
                }
            }
            let mut j = sink;
            loop {
                let r = self.path[j];
                self.row4col[j] = r;
                let prev = self.col4row[r];
                self.col4row[r] = j;
                if r == cur_row {
                    break;
                }
                j = prev;
            }
        }
        if transposed {
            // Problem rows are original columns.
            for (c, &r) in self.col4row.iter().enumerate() {
                if r != NONE {
                    self.result[r] = Some(c);
                }
            }
        } else {
            for (r, &c) in self.col4row.iter().enumerate() {
                self.result[r] = (c != NONE).then_some(c);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn brute_force(cost: &[f64], rows: usize, cols: usize) -> f64 {
        // Best total over all injective maps of the smaller side into the larger.
        fn rec(
            cost: &[f64],
            rows: usize,
            cols: usize,
            r: usize,
            used: &mut Vec<bool>,
            acc: f64,
            best: &mut f64,
        ) {
            if r == rows {
                *best = best.min(acc);
                return;
            }
            let skip_allowed = rows > cols;
            let assigned = used.iter().filter(|u| **u).count();
            for c in 0..cols {
                if !used[c] {
                    used[c] = true;
                    rec(
                        cost,
                        rows,
                        cols,
                        r + 1,
                        used,
                        acc + cost[r * cols + c],
                        best,
                    );
                    used[c] = false;
                }
            }
            // When rows > cols some rows stay unassigned: allowed only as many times
            // as needed so that every column gets used.
            if skip_allowed && rows - r > cols - assigned {
                rec(cost, rows, cols, r + 1, used, acc, best);
            }
        }
        let mut best = f64::INFINITY;
        rec(cost, rows, cols, 0, &mut vec![false; cols], 0.0, &mut best);
        best
    }

    #[test]
    fn assignment_equals_brute_force_on_small_random_matrices() {
        let mut s = 12345u64;
        let mut rnd = || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1);
            ((s >> 33) % 1000) as f64 / 10.0
        };
        let mut lap = Assignment::default();
        for rows in 1..=6 {
            for cols in 1..=6 {
                for _ in 0..8 {
                    let cost: Vec<f64> = (0..rows * cols).map(|_| rnd()).collect();
                    let total = lap.solve(&cost, rows, cols).unwrap();
                    let want = brute_force(&cost, rows, cols);
                    assert!(
                        (total - want).abs() < 1e-9,
                        "{rows}x{cols}: {total} vs {want}"
                    );
                    // The matching is a valid injective map of size min(rows, cols).
                    let a = lap.row_to_col();
                    let mut seen = vec![false; cols];
                    let mut n = 0;
                    for c in a.iter().flatten() {
                        assert!(!seen[*c]);
                        seen[*c] = true;
                        n += 1;
                    }
                    assert_eq!(n, rows.min(cols));
                }
            }
        }
    }

    #[test]
    fn assignment_with_ties_and_equal_rows_is_still_optimal() {
        let cost = vec![1.0; 16];
        let mut lap = Assignment::default();
        assert_eq!(lap.solve(&cost, 4, 4).unwrap(), 4.0);
    }

    #[test]
    fn non_finite_or_misshaped_matrix_is_refused() {
        let mut lap = Assignment::default();
        assert_eq!(
            lap.solve(&[1.0, f64::NAN], 1, 2).unwrap_err(),
            AssignError::NonFinite
        );
        assert!(matches!(
            lap.solve(&[1.0, 2.0, 3.0], 2, 2),
            Err(AssignError::BadShape { .. })
        ));
        assert_eq!(lap.solve(&[], 0, 3).unwrap(), 0.0);
    }
}
