//! The paper's error metrics (seed 002, equations (29)-(31)): MAD, RMSE and MAPE of the
//! estimates against the commanded values, per variable.

use serde::Serialize;

/// MAD, RMSE and MAPE of one variable.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ErrorStats {
    /// Mean absolute deviation, equation (29).
    pub mad: f64,
    /// Root mean square error, equation (30).
    pub rmse: f64,
    /// Mean absolute percentage error (%), equation (31), over the samples whose command is
    /// not zero (it divides by the command); `None` when every command is zero.
    pub mape_percent: Option<f64>,
    /// Samples.
    pub n: usize,
    /// Samples that entered MAPE.
    pub mape_n: usize,
}

/// The metrics of `(command, estimate)` pairs; `None` for no pairs.
pub fn error_stats(pairs: &[(f64, f64)]) -> Option<ErrorStats> {
    if pairs.is_empty() {
        return None;
    }
    let n = pairs.len() as f64;
    let mad = pairs.iter().map(|(y, e)| (e - y).abs()).sum::<f64>() / n;
    let rmse = (pairs.iter().map(|(y, e)| (e - y).powi(2)).sum::<f64>() / n).sqrt();
    let relative: Vec<f64> = pairs.iter().filter(|(y, _)| y.abs() > 1e-12).map(|(y, e)| ((e - y) / y).abs()).collect();
    Some(ErrorStats {
        mad,
        rmse,
        mape_percent: (!relative.is_empty()).then(|| 100.0 * relative.iter().sum::<f64>() / relative.len() as f64),
        n: pairs.len(),
        mape_n: relative.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_computed_metrics() {
        // Errors +1, -2, +2 on commands 10, 20, 0.
        let s = error_stats(&[(10.0, 11.0), (20.0, 18.0), (0.0, 2.0)]).unwrap();
        assert!((s.mad - 5.0 / 3.0).abs() < 1e-12);
        assert!((s.rmse - 3.0f64.sqrt()).abs() < 1e-12);
        // MAPE over the two non-zero commands: (10 % + 10 %) / 2.
        assert!((s.mape_percent.unwrap() - 10.0).abs() < 1e-12);
        assert_eq!((s.n, s.mape_n), (3, 2));
        assert!(error_stats(&[(0.0, 1.0)]).unwrap().mape_percent.is_none());
        assert!(error_stats(&[]).is_none());
    }
}
