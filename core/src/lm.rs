//! Levenberg-Marquardt for small dense problems, on nalgebra.
//!
//! Solves `min_x ½ ||r(x)||²` with the step `(JᵀJ + λ diag(JᵀJ)) δ = -Jᵀr` (Marquardt's
//! scaling, so the damping is invariant to the units of each parameter) and Nielsen's update
//! of λ from the gain ratio. The caller supplies residuals and their Jacobian together, and
//! may re-parameterise after each accepted step (for instance a rotation kept as a matrix
//! and updated by a rotation vector).

use nalgebra::{DMatrix, DVector};

/// Knobs of the solver.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LmParams {
    /// Most iterations (accepted or not).
    pub max_iterations: usize,
    /// Stop when the relative decrease of the cost falls below this.
    pub cost_tolerance: f64,
    /// Stop when the step is this small relative to the parameters.
    pub step_tolerance: f64,
    /// Initial damping λ: dimensionless, since the damping term is λ diag(JᵀJ).
    pub initial_damping: f64,
}

impl Default for LmParams {
    fn default() -> Self {
        Self { max_iterations: 100, cost_tolerance: 1e-12, step_tolerance: 1e-12, initial_damping: 1e-3 }
    }
}

/// What the solver did.
#[derive(Debug, Clone, PartialEq)]
pub struct LmReport {
    /// Iterations run.
    pub iterations: usize,
    /// ½||r||² at the start.
    pub initial_cost: f64,
    /// ½||r||² at the end.
    pub final_cost: f64,
    /// Whether a tolerance was met (rather than the iteration cap).
    pub converged: bool,
    /// JᵀJ at the solution (for a covariance: σ² (JᵀJ)⁻¹).
    pub information: DMatrix<f64>,
}

/// A least-squares problem over a state of type `S`.
pub trait LeastSquares<S> {
    /// Residuals and their Jacobian (rows: residuals, columns: parameters) at `state`.
    fn evaluate(&self, state: &S) -> (DVector<f64>, DMatrix<f64>);
    /// The state moved by `delta` (same length as the Jacobian has columns).
    fn step(&self, state: &S, delta: &DVector<f64>) -> S;
}

/// Minimises the problem from `start`.
pub fn minimise<S: Clone, P: LeastSquares<S>>(problem: &P, start: S, params: &LmParams) -> (S, LmReport) {
    let mut state = start;
    let (mut r, mut j) = problem.evaluate(&state);
    let initial_cost = 0.5 * r.norm_squared();
    let mut cost = initial_cost;
    let mut jtj = j.transpose() * &j;
    // Marquardt's scaling makes λ dimensionless: no factor of diag(JᵀJ) here (that rule is
    // for λI damping and would damp stiff problems to a standstill).
    let mut lambda = params.initial_damping;
    let mut nu = 2.0;
    let mut converged = false;
    let mut iterations = 0;
    while iterations < params.max_iterations {
        iterations += 1;
        let g = j.transpose() * &r;
        let mut a = jtj.clone();
        for i in 0..a.nrows() {
            a[(i, i)] += lambda * jtj[(i, i)].max(1e-12);
        }
        let Some(chol) = a.cholesky() else {
            lambda *= nu;
            nu *= 2.0;
            continue;
        };
        let delta = -chol.solve(&g);
        // Predicted decrease of the cost by this step (linear model).
        let predicted = -(delta.dot(&g) + 0.5 * delta.dot(&(&jtj * &delta)));
        if predicted <= params.cost_tolerance * cost || delta.norm() < params.step_tolerance {
            // Nothing left to gain beyond round-off: at the minimum.
            converged = true;
            break;
        }
        let candidate = problem.step(&state, &delta);
        let (r_new, j_new) = problem.evaluate(&candidate);
        let new_cost = 0.5 * r_new.norm_squared();
        // Gain ratio: actual over predicted decrease of the cost.
        let rho = if predicted > 0.0 { (cost - new_cost) / predicted } else { -1.0 };
        if rho > 0.0 && new_cost.is_finite() {
            let decrease = (cost - new_cost) / cost.max(f64::MIN_POSITIVE);
            state = candidate;
            (r, j) = (r_new, j_new);
            jtj = j.transpose() * &j;
            cost = new_cost;
            lambda *= (1.0 - (2.0 * rho - 1.0).powi(3)).max(1.0 / 3.0);
            nu = 2.0;
            if decrease < params.cost_tolerance || delta.norm() < params.step_tolerance || cost == 0.0 {
                converged = true;
                break;
            }
        } else {
            lambda *= nu;
            nu *= 2.0;
            if !lambda.is_finite() {
                break;
            }
        }
    }
    (state, LmReport { iterations, initial_cost, final_cost: cost, converged, information: jtj })
}

/// Central-difference Jacobian of `f` at `x`: the shared check of every analytic Jacobian.
pub fn numeric_jacobian(f: impl Fn(&DVector<f64>) -> DVector<f64>, x: &DVector<f64>, h: f64) -> DMatrix<f64> {
    let m = f(x).len();
    let mut j = DMatrix::zeros(m, x.len());
    for k in 0..x.len() {
        let (mut plus, mut minus) = (x.clone(), x.clone());
        plus[k] += h;
        minus[k] -= h;
        j.set_column(k, &((f(&plus) - f(&minus)) / (2.0 * h)));
    }
    j
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Rosenbrock as residuals: r = (10 (y - x²), 1 - x); minimum at (1, 1).
    struct Rosenbrock;

    impl LeastSquares<DVector<f64>> for Rosenbrock {
        fn evaluate(&self, s: &DVector<f64>) -> (DVector<f64>, DMatrix<f64>) {
            let (x, y) = (s[0], s[1]);
            (
                DVector::from_vec(vec![10.0 * (y - x * x), 1.0 - x]),
                DMatrix::from_row_slice(2, 2, &[-20.0 * x, 10.0, -1.0, 0.0]),
            )
        }
        fn step(&self, s: &DVector<f64>, d: &DVector<f64>) -> DVector<f64> {
            s + d
        }
    }

    #[test]
    fn finds_the_rosenbrock_minimum_from_afar() {
        let (x, report) = minimise(&Rosenbrock, DVector::from_vec(vec![-1.2, 1.0]), &LmParams::default());
        assert!(report.converged, "{report:?}");
        assert!((x[0] - 1.0).abs() < 1e-8 && (x[1] - 1.0).abs() < 1e-8, "{x}");
        let numeric = numeric_jacobian(|s| Rosenbrock.evaluate(s).0, &x, 1e-6);
        assert!((numeric - Rosenbrock.evaluate(&x).1).abs().max() < 1e-6);
    }
}
