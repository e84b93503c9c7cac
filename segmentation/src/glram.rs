//! Generalised PCA of image matrices (GLRAM; Ye, Janardan & Li 2004), seed 001 ref. \[7\].
//!
//! Given centred frames `D_1..D_n` (r x c), find orthonormal `L` (r x l1) and `R` (c x l2)
//! maximising `sum ||Lᵀ D_i R||_F²` by alternating eigen-decompositions: with R fixed, L is
//! the top-l1 eigenvectors of `sum D_i R Rᵀ D_iᵀ`; with L fixed, R is the top-l2 eigenvectors
//! of `sum D_iᵀ L Lᵀ D_i`. Both matrices are Gram matrices `B Bᵀ` of a thin `B` (r x n·l2 or
//! c x n·l1), so their top eigenvectors come from the small `Bᵀ B` instead of an r x r or
//! c x c eigenproblem: training a 640x480 model takes milliseconds, not seconds.

use nalgebra::{DMatrix, DMatrixView, DMatrixViewMut};

/// Relative eigenvalue below which a direction counts as absent (rank deficiency).
const RANK_EPS: f64 = 1e-10;

/// The fitted bases.
#[derive(Debug, Clone, PartialEq)]
pub struct Glram {
    /// Row basis `L` (r x l1), orthonormal columns.
    pub left: DMatrix<f32>,
    /// Column basis `R` (c x l2), orthonormal columns.
    pub right: DMatrix<f32>,
}

/// A row-major r x c frame seen as its column-major transpose (c x r), without copying.
fn transposed_view(frame: &[f32], rows: usize, cols: usize) -> DMatrixView<'_, f32> {
    DMatrixView::from_slice(frame, cols, rows)
}

/// Top-`k` left singular vectors of `b` (m x p) through the eigen-decomposition of `bᵀ b`.
fn top_left_singular_vectors(b: &DMatrix<f64>, k: usize) -> DMatrix<f64> {
    if b.ncols() == 0 || b.nrows() == 0 {
        // nalgebra's eigen-decomposition panics on an empty matrix.
        return DMatrix::zeros(b.nrows(), 0);
    }
    let gram = b.transpose() * b;
    let eig = gram.symmetric_eigen();
    let mut order: Vec<usize> = (0..eig.eigenvalues.len()).collect();
    order.sort_by(|&i, &j| eig.eigenvalues[j].total_cmp(&eig.eigenvalues[i]));
    let largest = order.first().map_or(0.0, |&i| eig.eigenvalues[i]).max(f64::MIN_POSITIVE);
    let kept: Vec<usize> =
        order.into_iter().filter(|&i| eig.eigenvalues[i] > RANK_EPS * largest).take(k.min(b.nrows())).collect();
    let mut u = DMatrix::zeros(b.nrows(), kept.len());
    for (out, &i) in kept.iter().enumerate() {
        let column = b * eig.eigenvectors.column(i) / eig.eigenvalues[i].sqrt();
        u.set_column(out, &column);
    }
    // Re-orthonormalise against round-off (QR keeps the span and the order).
    if u.ncols() > 0 { u.qr().q() } else { u }
}

/// The GLRAM objective `sum ||Lᵀ D_i R||_F²` (frames row-major, r x c).
pub fn objective(frames: &[&[f32]], rows: usize, cols: usize, model: &Glram) -> f64 {
    frames
        .iter()
        .map(|f| {
            let dt = transposed_view(f, rows, cols);
            let projected = model.right.transpose() * dt * &model.left; // (Lᵀ D R)ᵀ
            projected.iter().map(|&v| f64::from(v) * f64::from(v)).sum::<f64>()
        })
        .sum()
}

/// Fits `L` and `R` to centred row-major frames by `rounds` alternations, starting from
/// `R = [I; 0]` as Ye et al. do. Ranks are capped by what the data can support; `None` when
/// the frames do not vary at all (constant, black or identical frames: nothing to learn).
pub fn fit(
    frames: &[&[f32]],
    rows: usize,
    cols: usize,
    row_rank: usize,
    col_rank: usize,
    rounds: usize,
) -> Option<Glram> {
    if rows == 0 || cols == 0 || frames.is_empty() {
        return None;
    }
    let col_rank = col_rank.min(cols).max(1);
    let mut right = DMatrix::<f32>::identity(cols, col_rank);
    let mut left = DMatrix::<f32>::zeros(rows, 0);
    for _ in 0..rounds.max(1) {
        // B = [D_1 R, ..., D_n R]  (r x n·l2)
        let mut b = DMatrix::<f64>::zeros(rows, frames.len() * right.ncols());
        for (i, f) in frames.iter().enumerate() {
            let block = (right.transpose() * transposed_view(f, rows, cols)).transpose(); // D R
            b.columns_mut(i * right.ncols(), right.ncols()).copy_from(&block.cast::<f64>());
        }
        left = top_left_singular_vectors(&b, row_rank).cast::<f32>();
        if left.ncols() == 0 {
            return None;
        }
        // C = [D_1ᵀ L, ..., D_nᵀ L]  (c x n·l1)
        let mut c = DMatrix::<f64>::zeros(cols, frames.len() * left.ncols());
        for (i, f) in frames.iter().enumerate() {
            let block = transposed_view(f, rows, cols) * &left; // Dᵀ L
            c.columns_mut(i * left.ncols(), left.ncols()).copy_from(&block.cast::<f64>());
        }
        right = top_left_singular_vectors(&c, col_rank).cast::<f32>();
        if right.ncols() == 0 {
            return None;
        }
    }
    Some(Glram { left, right })
}

impl Glram {
    /// Projects a row-major frame onto the model: writes `L Lᵀ D R Rᵀ` (row-major) to `out`.
    pub fn project(&self, frame: &[f32], rows: usize, cols: usize, out: &mut [f32]) {
        let q = self.coefficients(frame, rows, cols);
        self.reconstruct_into(&q, rows, cols, 1.0, 0.0, out);
    }

    /// The model's coefficients of a row-major frame, `(Lᵀ D R)ᵀ` (l2 x l1). Linear in the
    /// frame, so those of `s A - B` are `s` times those of `A` minus those of `B`.
    pub fn coefficients(&self, frame: &[f32], rows: usize, cols: usize) -> DMatrix<f32> {
        self.right.transpose() * transposed_view(frame, rows, cols) * &self.left
    }

    /// `out := beta out + alpha L Qᵀ Rᵀ` (row-major r x c) for coefficients `Q` of
    /// [`Self::coefficients`]; with `beta = 0` `out` is only written.
    pub fn reconstruct_into(
        &self,
        coefficients: &DMatrix<f32>,
        rows: usize,
        cols: usize,
        alpha: f32,
        beta: f32,
        out: &mut [f32],
    ) {
        let w = &self.right * coefficients; // c x l1
        // Written straight into `out`: c x r column-major is r x c row-major.
        let mut reconstruction_t = DMatrixViewMut::from_slice(out, cols, rows);
        reconstruction_t.gemm(alpha, &w, &self.left.transpose(), beta);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn random_frames(n: usize, rows: usize, cols: usize, seed: u64) -> Vec<Vec<f32>> {
        let mut state = seed;
        let mut next = move || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((state >> 33) as f32 / (1u64 << 31) as f32) - 0.5
        };
        (0..n).map(|_| (0..rows * cols).map(|_| next()).collect()).collect()
    }

    /// Brute force for l1 = l2 = 1 on 3 x 2 frames: search L over a fine grid of the sphere;
    /// for each L the best R is exact (top eigenvector of a 2 x 2 matrix).
    #[test]
    fn matches_brute_force_on_tiny_matrices() {
        for seed in 1..6 {
            let frames = random_frames(4, 3, 2, seed);
            let refs: Vec<&[f32]> = frames.iter().map(Vec::as_slice).collect();
            let model = fit(&refs, 3, 2, 1, 1, 20).unwrap();
            let fitted = objective(&refs, 3, 2, &model);
            let mut best: f64 = 0.0;
            let steps = 400;
            for i in 0..steps {
                let theta = std::f64::consts::PI * i as f64 / steps as f64;
                for j in 0..2 * steps {
                    let phi = std::f64::consts::PI * j as f64 / steps as f64;
                    let l = [theta.sin() * phi.cos(), theta.sin() * phi.sin(), theta.cos()];
                    let mut m = nalgebra::Matrix2::<f64>::zeros();
                    for f in &frames {
                        let v = nalgebra::Vector2::new(
                            (0..3).map(|r| l[r] * f64::from(f[r * 2])).sum::<f64>(),
                            (0..3).map(|r| l[r] * f64::from(f[r * 2 + 1])).sum::<f64>(),
                        );
                        m += v * v.transpose();
                    }
                    best = best.max(m.symmetric_eigenvalues().max());
                }
            }
            assert!(fitted >= best * (1.0 - 1e-4), "seed {seed}: GLRAM {fitted} < brute force {best}");
            assert!(fitted <= best * (1.0 + 1e-3), "seed {seed}: GLRAM {fitted} beats the optimum {best}?");
        }
    }

    #[test]
    fn bases_are_orthonormal_and_projection_is_idempotent() {
        let frames = random_frames(6, 12, 9, 7);
        let refs: Vec<&[f32]> = frames.iter().map(Vec::as_slice).collect();
        let model = fit(&refs, 12, 9, 4, 3, 5).unwrap();
        let ltl = model.left.transpose() * &model.left;
        let rtr = model.right.transpose() * &model.right;
        assert!((ltl - DMatrix::identity(4, 4)).abs().max() < 1e-5);
        assert!((rtr - DMatrix::identity(3, 3)).abs().max() < 1e-5);
        let mut once = vec![0.0; 108];
        let mut twice = vec![0.0; 108];
        model.project(&frames[0], 12, 9, &mut once);
        model.project(&once, 12, 9, &mut twice);
        assert!(once.iter().zip(&twice).all(|(a, b)| (a - b).abs() < 1e-5));
    }

    #[test]
    fn exact_low_rank_data_is_reconstructed_exactly() {
        // D_i = a_i u vᵀ + b_i w zᵀ: rank-2 structure in both rows and columns.
        let (rows, cols) = (10, 7);
        let u: Vec<f32> = (0..rows).map(|r| (r as f32 * 0.7).sin()).collect();
        let w: Vec<f32> = (0..rows).map(|r| (r as f32 * 1.3).cos()).collect();
        let v: Vec<f32> = (0..cols).map(|c| (c as f32 * 0.4).cos()).collect();
        let z: Vec<f32> = (0..cols).map(|c| c as f32 / cols as f32 - 0.5).collect();
        let frames: Vec<Vec<f32>> = (0..5)
            .map(|i| {
                let (a, b) = (1.0 + i as f32, 2.0 - 0.3 * i as f32);
                (0..rows * cols).map(|k| a * u[k / cols] * v[k % cols] + b * w[k / cols] * z[k % cols]).collect()
            })
            .collect();
        let refs: Vec<&[f32]> = frames.iter().map(Vec::as_slice).collect();
        let model = fit(&refs, rows, cols, 2, 2, 4).unwrap();
        let mut out = vec![0.0; rows * cols];
        model.project(&frames[3], rows, cols, &mut out);
        let err = out.iter().zip(&frames[3]).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
        assert!(err < 1e-4, "reconstruction error {err}");
    }

    #[test]
    fn frames_without_variation_have_no_basis() {
        // Centred constant frames are all zero: no direction to learn (nalgebra's
        // eigen-decomposition would panic on the empty Gram matrix of the second step).
        let zero = vec![0.0f32; 30];
        assert!(fit(&[&zero, &zero, &zero], 5, 6, 3, 3, 3).is_none());
        assert!(fit(&[], 5, 6, 3, 3, 3).is_none());
        assert!(fit(&[&zero[..0]], 0, 6, 3, 3, 3).is_none());
    }
}
