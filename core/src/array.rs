//! The fixed cameras of the space, addressed by id.

use crate::Camera;
use thiserror::Error;

/// Why a set of cameras cannot form an array.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum ArrayError {
    /// No camera at all.
    #[error("a camera array needs at least one camera")]
    Empty,
    /// Two cameras share an id.
    #[error("camera id {0:?} appears twice")]
    DuplicateId(String),
    /// An id that cannot name a folder or an HTTP form part.
    #[error("camera id {0:?} is not a plain name (letters, digits, '_' and '-', at most 64)")]
    BadId(String),
}

/// The calibrated cameras of the space in a fixed order; the index of a camera is its slot in
/// every per-camera vector of the pipeline (frame-sets, silhouettes, voxel tables).
#[derive(Debug, Clone, PartialEq)]
pub struct CameraArray {
    ids: Vec<String>,
    cameras: Vec<Camera>,
}

impl CameraArray {
    /// Builds an array from `(id, camera)` pairs, keeping their order.
    pub fn new(cameras: impl IntoIterator<Item = (String, Camera)>) -> Result<Self, ArrayError> {
        let (ids, cameras): (Vec<String>, Vec<Camera>) = cameras.into_iter().unzip();
        if ids.is_empty() {
            return Err(ArrayError::Empty);
        }
        for (i, id) in ids.iter().enumerate() {
            let plain = !id.is_empty()
                && id.len() <= 64
                && id.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
            if !plain {
                return Err(ArrayError::BadId(id.clone()));
            }
            if ids[..i].contains(id) {
                return Err(ArrayError::DuplicateId(id.clone()));
            }
        }
        Ok(Self { ids, cameras })
    }

    /// Number of cameras.
    pub fn len(&self) -> usize {
        self.cameras.len()
    }

    /// Always false: an array has at least one camera.
    pub fn is_empty(&self) -> bool {
        self.cameras.is_empty()
    }

    /// The ids in array order.
    pub fn ids(&self) -> &[String] {
        &self.ids
    }

    /// The cameras in array order.
    pub fn cameras(&self) -> &[Camera] {
        &self.cameras
    }

    /// The index of the camera with this id.
    pub fn index_of(&self, id: &str) -> Option<usize> {
        self.ids.iter().position(|i| i == id)
    }

    /// The camera with this id.
    pub fn get(&self, id: &str) -> Option<&Camera> {
        self.index_of(id).map(|i| &self.cameras[i])
    }

    /// `(id, camera)` pairs in array order.
    pub fn iter(&self) -> impl ExactSizeIterator<Item = (&str, &Camera)> {
        self.ids.iter().map(String::as_str).zip(&self.cameras)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Distortion, Intrinsics, Resolution};
    use nalgebra::IsometryMatrix3;

    fn camera() -> Camera {
        Camera::new(
            Intrinsics { fu: 1.0, fv: 1.0, cu: 0.0, cv: 0.0 },
            Distortion::none(),
            Resolution { width: 4, height: 4 },
            IsometryMatrix3::identity(),
        )
        .unwrap()
    }

    #[test]
    fn ids_must_be_unique_and_plain() {
        assert_eq!(CameraArray::new(Vec::new()), Err(ArrayError::Empty));
        let twice = vec![("cam0".to_owned(), camera()), ("cam0".to_owned(), camera())];
        assert_eq!(CameraArray::new(twice), Err(ArrayError::DuplicateId("cam0".into())));
        let escaping = vec![("../cam0".to_owned(), camera())];
        assert!(matches!(CameraArray::new(escaping), Err(ArrayError::BadId(_))));
        let array = CameraArray::new(vec![("cam1".to_owned(), camera()), ("cam0".to_owned(), camera())]).unwrap();
        assert_eq!(array.index_of("cam0"), Some(1));
        assert!(array.get("cam7").is_none());
    }
}
