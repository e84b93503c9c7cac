//! The paper's camera scale factor (seed 002, "Camera scale factor"): a test point at a fixed,
//! measured distance `L` from the camera, moved to known `x`, imaged at `h_x`; the regression
//! through the origin `h_x = x f / L` (equation (23)) gives `f`, with `R²` and `e_rms`
//! (equations (24), (25)).

use serde::{Deserialize, Serialize};

use super::ManipulatorError;

/// One test-point position.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ScalePoint {
    /// Position across the optical axis (m).
    pub x: f64,
    /// Its image coordinate from the principal point (px).
    pub h_x: f64,
}

/// The `ispace manipulator scale` input: `{"L": m, "points": [{"x": m, "h_x": px}]}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScaleInput {
    /// Distance from the camera to the plane of the test point (m).
    #[serde(rename = "L")]
    pub l: f64,
    /// The positions.
    pub points: Vec<ScalePoint>,
}

/// The regression's result.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ScaleFit {
    /// Scale factor (px).
    pub f_px: f64,
    /// Its standard error (px), from the residual variance.
    pub f_std_px: f64,
    /// Coefficient of determination, equation (24).
    pub r_squared: f64,
    /// RMS residual of `h_x` (px), equation (25).
    pub e_rms_px: f64,
    /// Points used.
    pub n: usize,
}

/// Least squares of `h_x = (f / L) x` through the origin.
pub fn fit_scale(input: &ScaleInput) -> Result<ScaleFit, ManipulatorError> {
    let l = input.l;
    if !(l.is_finite() && l > 0.0) {
        return Err(ManipulatorError::Scale(format!("L must be a positive distance in metres, got {l}")));
    }
    let n = input.points.len();
    if n < 2 {
        return Err(ManipulatorError::Scale(format!("need at least 2 points, got {n}")));
    }
    if let Some(p) = input.points.iter().find(|p| !(p.x.is_finite() && p.h_x.is_finite())) {
        return Err(ManipulatorError::Scale(format!("non-finite point {p:?}")));
    }
    let sxx: f64 = input.points.iter().map(|p| p.x * p.x).sum();
    if sxx <= 0.0 {
        return Err(ManipulatorError::Scale("every x is 0: the slope is undetermined".into()));
    }
    let slope = input.points.iter().map(|p| p.x * p.h_x).sum::<f64>() / sxx;
    let ssr: f64 = input.points.iter().map(|p| (p.h_x - slope * p.x).powi(2)).sum();
    let mean = input.points.iter().map(|p| p.h_x).sum::<f64>() / n as f64;
    let sst: f64 = input.points.iter().map(|p| (p.h_x - mean).powi(2)).sum();
    // One parameter: n - 1 residual degrees of freedom.
    let s2 = ssr / (n - 1) as f64;
    Ok(ScaleFit {
        f_px: slope * l,
        f_std_px: l * (s2 / sxx).sqrt(),
        r_squared: if sst > 0.0 { 1.0 - ssr / sst } else { f64::NAN },
        e_rms_px: (ssr / n as f64).sqrt(),
        n,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_computed_regression() {
        // h = 2 x exactly, plus residuals +1, -1 at x = 1, 2: slope = (1*3 + 2*3) / 5 = 1.8.
        let input =
            ScaleInput { l: 2.0, points: vec![ScalePoint { x: 1.0, h_x: 3.0 }, ScalePoint { x: 2.0, h_x: 3.0 }] };
        let fit = fit_scale(&input).unwrap();
        assert!((fit.f_px - 3.6).abs() < 1e-12);
        // Residuals 1.2, -0.6: e_rms = sqrt((1.44 + 0.36) / 2); SST = 0 -> R² undefined.
        assert!((fit.e_rms_px - (0.9f64).sqrt()).abs() < 1e-12);
        assert!(fit.r_squared.is_nan());
        let exact = ScaleInput {
            l: 1.5,
            points: (1..10).map(|i| ScalePoint { x: f64::from(i) * 0.1, h_x: f64::from(i) * 100.0 }).collect(),
        };
        let fit = fit_scale(&exact).unwrap();
        assert!((fit.f_px - 1500.0).abs() < 1e-9 && (fit.r_squared - 1.0).abs() < 1e-12 && fit.e_rms_px < 1e-9);
    }

    #[test]
    fn bad_inputs() {
        assert!(fit_scale(&ScaleInput { l: 0.0, points: vec![] }).is_err());
        assert!(fit_scale(&ScaleInput { l: 1.0, points: vec![ScalePoint { x: 1.0, h_x: 1.0 }] }).is_err());
        let zeros = ScaleInput { l: 1.0, points: vec![ScalePoint { x: 0.0, h_x: 1.0 }; 3] };
        assert!(fit_scale(&zeros).is_err());
        let nan = ScaleInput { l: 1.0, points: vec![ScalePoint { x: f64::NAN, h_x: 1.0 }; 3] };
        assert!(fit_scale(&nan).is_err());
    }
}
