//! A robot's position from its refined regions: the rays through the centroids of its image
//! regions, triangulated over the cameras that see it whole.
//!
//! **Why not the hull's centroid.** Four silhouettes carve a convex body into the body plus
//! phantom wedges at the corners no camera looks between; the wedges depend on where the
//! cameras stand relative to the robot, so the hull's centroid is pulled by some millimetres
//! in a direction that turns as the robot drives (the hull-only tracker's 6-10 mm). The image
//! of a centrally symmetric body (a box, a cylinder, a wheeled base seen from above) under an
//! affine camera is centrally symmetric about the image of its centre, so each region's
//! centroid lies on the ray through the body's centre up to the perspective term, about
//! `size² / (12 distance)` (2-3 mm at 4 m for a 40 cm robot, of opposite sign from opposite
//! cameras). Triangulating those rays needs no model of the robot's shape.
//!
//! A region cut by the image border or touching another robot's region (one of them occludes
//! the other) has a centroid off its body's; those cameras are left out, and with fewer than
//! two left the caller keeps the hull's position. From the fixtures' true masks the rays give
//! 2.3 mm XY on `single` where the hull of the same masks gives 5.1 mm; from the refined
//! regions, tracked, 3.9 mm against 5.3 for the hull-only tracker ([`crate::locate`]).
//!
//! The perspective term is taken out by measuring each centroid under the para-perspective
//! projection about the current estimate, whose image of a centrally symmetric body is
//! symmetric about the centre's image; the region's area is mapped there exactly, pixel
//! square by pixel square ([`RegionPixels::centroid`]).

use nalgebra::{Matrix3, Point3, Vector3};
use rayon::prelude::*;
use segmentation::constraint::CameraGeometry;
use segmentation::greedy::CameraState;
use visualhull::{BodyLayers, GridSpec};

/// A region this small is not measured (its centroid is a few pixels' noise).
const MIN_REGION_PIXELS: usize = 40;

/// The floor columns a robot's body occupies (its hull's voxels above the floor-shadow skirt
/// and below the phantom roof), up to the body's top: what tells a pixel of the robot from a
/// pixel of the dark floor at its foot, which no brightness or colour test can (a contact
/// shadow too dark for either) and which would pull the region's centroid down and towards
/// the camera.
///
/// A column belongs to the body when it is filled over at least half the body's layers. A
/// cast shadow that the silhouettes take in (on compressed video the codec flattens the
/// floor's texture in it, and the shadow test fails) carves phantom voxels above it up to
/// its reach times the cameras' elevation, 5-10 cm, above the skirt: counting any voxel,
/// those columns joined the footprint, the shadow's pixels passed the floor test, and JPEG
/// at quality 60 placed `single` 9.8 mm off (7.4 with the rule; PNG unchanged).
#[derive(Debug, Clone, PartialEq)]
pub struct BodyFootprint {
    origin_m: [f64; 2],
    cell_m: f64,
    size: [usize; 2],
    occupied: Vec<bool>,
    floor_m: f64,
    top_m: f64,
}

impl BodyFootprint {
    /// The footprint of a component's voxels, whose body layers are `body`.
    pub fn of(spec: &GridSpec, voxels: &[u32], body: &BodyLayers) -> Self {
        let dims = spec.dims();
        let mut height = vec![0u16; dims[0] * dims[1]];
        for &id in voxels {
            let c = spec.coords(id);
            if c[2] >= body.skirt_top && c[2] <= body.roof_layer {
                let h = &mut height[c[1] * dims[0] + c[0]];
                *h = h.saturating_add(1);
            }
        }
        let layers = body.roof_layer.saturating_sub(body.skirt_top) + 1;
        let occupied = height.iter().map(|&h| 2 * usize::from(h) >= layers).collect();
        Self {
            origin_m: [spec.origin_m.x, spec.origin_m.y],
            cell_m: spec.cell_m,
            size: [dims[0], dims[1]],
            occupied,
            floor_m: body.bottom_m,
            top_m: body.top_m,
        }
    }

    /// The footprint's long axis about world z, in `(-pi/2, pi/2]` (a box's footprint is
    /// symmetric: the axis says nothing of which end is the front), and its standard
    /// deviation: the principal axis of the occupied cells' second moments `C`, at
    /// `theta = atan2(2 c_xy, c_xx - c_yy) / 2`. Its error: each boundary cell may be in or
    /// out (the carving's error is about a cell), which moves the principal-frame `c_uv` by
    /// `u v h^2 / A` for the cell at `(u, v)`; independent, they move `theta` by
    /// `sqrt(sum (u v h^2)^2) / A` over the eigenvalue gap. A square has no axis (`None`
    /// when that exceeds a radian).
    pub fn long_axis(&self) -> Option<(f64, f64)> {
        let h = self.cell_m;
        let cells: Vec<(f64, f64, bool)> = (0..self.occupied.len())
            .filter(|&i| self.occupied[i])
            .map(|i| {
                let (ix, iy) = (i % self.size[0], i / self.size[0]);
                let filled = |dx: isize, dy: isize| {
                    let (x, y) = (ix.checked_add_signed(dx), iy.checked_add_signed(dy));
                    matches!((x, y), (Some(x), Some(y)) if x < self.size[0] && y < self.size[1] && self.occupied[y * self.size[0] + x])
                };
                let boundary = !(filled(-1, 0) && filled(1, 0) && filled(0, -1) && filled(0, 1));
                (ix as f64 * h, iy as f64 * h, boundary)
            })
            .collect();
        if cells.len() < 6 {
            return None;
        }
        let n = cells.len() as f64;
        let (mx, my) = cells.iter().fold((0.0, 0.0), |(a, b), c| (a + c.0 / n, b + c.1 / n));
        // A cell's own second moment (h^2 / 12) makes the cells' moments those of their area.
        let (mut cxx, mut cyy, mut cxy) = (h * h / 12.0, h * h / 12.0, 0.0);
        for &(x, y, _) in &cells {
            let (dx, dy) = (x - mx, y - my);
            cxx += dx * dx / n;
            cyy += dy * dy / n;
            cxy += dx * dy / n;
        }
        let gap = ((cxx - cyy).powi(2) + 4.0 * cxy * cxy).sqrt();
        let mut theta = 0.5 * (2.0 * cxy).atan2(cxx - cyy);
        if theta <= -std::f64::consts::FRAC_PI_2 {
            theta += std::f64::consts::PI;
        }
        let (s, c) = theta.sin_cos();
        let spread: f64 = cells
            .iter()
            .filter(|cell| cell.2)
            .map(|&(x, y, _)| {
                let (dx, dy) = (x - mx, y - my);
                ((c * dx + s * dy) * (-s * dx + c * dy) / n).powi(2)
            })
            .sum();
        let sigma = spread.sqrt() / gap.max(f64::MIN_POSITIVE);
        (sigma < 1.0).then_some((theta, sigma))
    }

    fn holds(&self, x: f64, y: f64) -> bool {
        let (fx, fy) = ((x - self.origin_m[0]) / self.cell_m, (y - self.origin_m[1]) / self.cell_m);
        if fx < 0.0 || fy < 0.0 {
            return false;
        }
        let (ix, iy) = (fx as usize, fy as usize);
        ix < self.size[0] && iy < self.size[1] && self.occupied[iy * self.size[0] + ix]
    }

    /// Whether the ray from `origin` along `direction` passes through the body's columns
    /// between its top and the floor (sampled every half cell).
    pub fn meets(&self, origin: &Point3<f64>, direction: &Vector3<f64>) -> bool {
        if direction.z >= -1e-9 {
            // A ray that does not go down never reaches the floor; nothing to tell.
            return true;
        }
        let t_top = ((self.top_m - origin.z) / direction.z).max(0.0);
        let t_floor = (self.floor_m - origin.z) / direction.z;
        if t_floor <= t_top {
            return true;
        }
        let horizontal = direction.xy().norm() * (t_floor - t_top);
        let steps = ((horizontal / (0.5 * self.cell_m)).ceil() as usize).clamp(1, 4096);
        (0..=steps).any(|k| {
            let t = t_top + (t_floor - t_top) * k as f64 / steps as f64;
            let p = origin + direction * t;
            self.holds(p.x, p.y)
        })
    }
}

/// One camera's region of a robot: the pixels that measure its centroid, and whether the
/// region is whole.
#[derive(Debug, Clone, PartialEq)]
pub struct RegionPixels {
    /// The region's label.
    pub label: u8,
    /// Row-major indices of the region's pixels whose rays meet the body.
    pub kept: Vec<u32>,
    /// Pixels in the region.
    pub pixels: usize,
    /// Of them, pixels whose ray reaches the floor without meeting the body (left out).
    pub floor_pixels: usize,
    /// The region reaches the image border.
    pub touches_border: bool,
    /// The region borders another robot's region or another object (a person).
    pub touches_other: bool,
}

/// Where the body's centre was last estimated to be, seen from one camera: the point of the
/// para-perspective projection (along this ray onto the plane at this depth).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParaPerspective {
    /// Normalised ray `(x/z, y/z)` of the centre.
    pub ray: [f64; 2],
    /// The centre's camera-frame depth (m).
    pub depth_m: f64,
}

impl RegionPixels {
    /// Region `label` of one camera's final labels, with its occlusion flags and, given the
    /// body's footprint, without the floor at its foot. `None` when the region is empty or
    /// any of its pixels has no ray.
    pub fn gather(
        state: &CameraState,
        geometry: &CameraGeometry,
        label: u8,
        footprint: Option<&BodyFootprint>,
    ) -> Option<Self> {
        let labels = &state.labels;
        let (w, h) = labels.dimensions();
        let raw = labels.as_raw();
        let level = geometry.levels.first()?;
        let (rays, camera_centre) = (&level.rays, level.camera.centre_in_world());
        let crop = state.crop;
        let mut region =
            Self { label, kept: Vec::new(), pixels: 0, floor_pixels: 0, touches_border: false, touches_other: false };
        for y in crop.y0..crop.y1.min(h) {
            for x in crop.x0..crop.x1.min(w) {
                let i = (y * w + x) as usize;
                if raw[i] != label {
                    continue;
                }
                let ray = rays.get(i)?;
                if !ray[0].is_finite() || !ray[1].is_finite() {
                    return None;
                }
                region.pixels += 1;
                region.touches_border |= x == 0 || y == 0 || x + 1 == w || y + 1 == h;
                // Another robot's region, or another object's pixel (a person in front).
                let neighbour = |j: usize| (raw[j] != 0 && raw[j] != label) || state.is_occluder(j as u32);
                region.touches_other |= (x > 0 && neighbour(i - 1))
                    || (x + 1 < w && neighbour(i + 1))
                    || (y > 0 && neighbour(i - w as usize))
                    || (y + 1 < h && neighbour(i + w as usize));
                if let Some(footprint) = footprint {
                    let direction = geometry.rotation.tr_mul(&Vector3::new(f64::from(ray[0]), f64::from(ray[1]), 1.0));
                    if !footprint.meets(&camera_centre, &direction) {
                        region.floor_pixels += 1;
                        continue;
                    }
                }
                region.kept.push(i as u32);
            }
        }
        (region.pixels > 0).then_some(region)
    }

    /// Whether the centroid can be trusted to lie on the ray through the body's centre.
    pub fn whole(&self) -> bool {
        // Most of a region on the floor means the footprint is not this region's body.
        self.kept.len() >= MIN_REGION_PIXELS
            && 2 * self.floor_pixels < self.pixels
            && !self.touches_border
            && !self.touches_other
    }

    /// The region's centroid as a normalised ray.
    ///
    /// Without `centre`, the mean ray of the kept pixels. With it, the centroid under the
    /// para-perspective projection about `centre`: each point of the region, at its depth
    /// `z`, moved along the centre's ray onto the centre's depth plane, `p' = s p + (1 - s) c`
    /// with `s = z / z_c`, and the centroid taken of the area the region covers there.
    /// Pixels without a depth are taken at the centre's.
    ///
    /// That area is the union of the kept pixels' squares with their corners mapped, each
    /// corner with the mean ray and depth of the pixels around it (only the outline's corners
    /// are needed). The map's Jacobian is
    /// `s I + (p - c) grad(s)^T`, whose determinant `s^2 (1 + (p - c) . grad(z) / z)` varies
    /// across a face seen obliquely (the robot's top); a weight of `s^2` per pixel leaves that
    /// term out. On the true masks of `single` it left the centroids 0.1-0.3 px off the centre's
    /// image, and the triangulated centre 2.8 mm XY RMS and up to 2.9 mm in height off; the
    /// mapped squares give 2.3 mm and 0.9 mm. What remains comes from the faces seen edge-on,
    /// visible to the camera but not along the centre's ray. `None` without kept pixels.
    pub fn centroid(
        &self,
        state: &CameraState,
        geometry: &CameraGeometry,
        centre: Option<ParaPerspective>,
    ) -> Option<[f64; 2]> {
        let rays = &geometry.levels.first()?.rays;
        let Some(c) = centre else {
            let (mut sx, mut sy) = (0.0f64, 0.0f64);
            for &i in &self.kept {
                let ray = rays.get(i as usize)?;
                sx += f64::from(ray[0]);
                sy += f64::from(ray[1]);
            }
            let n = self.kept.len() as f64;
            return (n > 0.0).then(|| [sx / n, sy / n]);
        };
        let (w, h) = state.labels.dimensions();
        let (w, h) = (i64::from(w), i64::from(h));
        let labels = state.labels.as_raw();
        let depth = state.depth.as_raw();
        if rays.len() != labels.len() || depth.len() != labels.len() {
            return None;
        }
        // The corner between pixel (x, y) and pixel (x + dx, y + dy), mapped.
        let corner = |x: i64, y: i64, dx: i64, dy: i64| -> Option<[f64; 2]> {
            let (mut rx, mut ry, mut rays_in, mut z, mut depths_in) = (0.0, 0.0, 0.0, 0.0, 0.0);
            for (px, py) in [(x, y), (x + dx, y), (x, y + dy), (x + dx, y + dy)] {
                if px < 0 || py < 0 || px >= w || py >= h {
                    continue;
                }
                let i = (py * w + px) as usize;
                let ray = rays[i];
                if ray[0].is_finite() && ray[1].is_finite() {
                    rx += f64::from(ray[0]);
                    ry += f64::from(ray[1]);
                    rays_in += 1.0;
                }
                if labels[i] == self.label && depth[i] > 0.0 {
                    z += f64::from(depth[i]);
                    depths_in += 1.0;
                }
            }
            if rays_in == 0.0 {
                return None;
            }
            let s = if depths_in > 0.0 { z / depths_in / c.depth_m } else { 1.0 };
            Some([s * rx / rays_in + (1.0 - s) * c.ray[0], s * ry / rays_in + (1.0 - s) * c.ray[1]])
        };
        // Area and first moments of the union of the mapped squares (the shoelace formula).
        // Each square's edges run round it the same way, so an edge between two kept pixels
        // is walked both ways and cancels: only the outline's edges are summed.
        let crop = state.crop;
        let (x0, y0) = (i64::from(crop.x0), i64::from(crop.y0));
        let box_w = i64::from(crop.x1.saturating_sub(crop.x0));
        let box_h = i64::from(crop.y1.saturating_sub(crop.y0));
        let mut kept = vec![false; usize::try_from(box_w * box_h).ok()?];
        for &i in &self.kept {
            let (x, y) = (i64::from(i) % w - x0, i64::from(i) / w - y0);
            if x < 0 || y < 0 || x >= box_w || y >= box_h {
                return None;
            }
            kept[(y * box_w + x) as usize] = true;
        }
        let is_kept = |x: i64, y: i64| {
            let (bx, by) = (x - x0, y - y0);
            bx >= 0 && by >= 0 && bx < box_w && by < box_h && kept[(by * box_w + bx) as usize]
        };
        let (mut area, mut mx, mut my) = (0.0f64, 0.0f64, 0.0f64);
        for &i in &self.kept {
            let (x, y) = (i64::from(i) % w, i64::from(i) / w);
            // The square's corners in turn, and the pixel across the edge that leaves each.
            let corners = [(-1, -1), (1, -1), (1, 1), (-1, 1)];
            let across = [(x, y - 1), (x + 1, y), (x, y + 1), (x - 1, y)];
            for k in 0..4 {
                if is_kept(across[k].0, across[k].1) {
                    continue;
                }
                let (a, b) = (corners[k], corners[(k + 1) % 4]);
                let (p, q) = (corner(x, y, a.0, a.1)?, corner(x, y, b.0, b.1)?);
                let cross = p[0] * q[1] - q[0] * p[1];
                area += cross;
                mx += (p[0] + q[0]) * cross;
                my += (p[1] + q[1]) * cross;
            }
        }
        let centroid = [mx / (3.0 * area), my / (3.0 * area)];
        (area.abs() > 0.0 && centroid.iter().all(|v| v.is_finite())).then_some(centroid)
    }
}

/// The point nearest, in the image, to every camera's centroid ray: least squares on
/// `(R X + T)_x - u (R X + T)_z = 0` and its `y` row, each camera's rows divided by the
/// point's depth in it so that the residuals are normalised image offsets (the weights
/// re-evaluated three times, from `near`). `None` with fewer than two cameras or a degenerate (parallel-ray) system.
pub fn triangulate(observations: &[(&CameraGeometry, [f64; 2])], near: Point3<f64>) -> Option<Point3<f64>> {
    if observations.len() < 2 {
        return None;
    }
    let mut estimate = near;
    for _ in 0..3 {
        let (mut ata, mut atb) = (Matrix3::zeros(), Vector3::zeros());
        for (geometry, [u, v]) in observations {
            let r = &geometry.rotation;
            let t = &geometry.translation;
            let depth = geometry.to_camera(&estimate).z;
            if depth <= 1e-3 {
                return None;
            }
            let weight = 1.0 / (depth * depth);
            for (row, m) in [(0usize, *u), (1usize, *v)] {
                let a =
                    Vector3::new(r[(row, 0)] - m * r[(2, 0)], r[(row, 1)] - m * r[(2, 1)], r[(row, 2)] - m * r[(2, 2)]);
                let b = m * t.z - t[row];
                ata += weight * a * a.transpose();
                atb += weight * a * b;
            }
        }
        let solved = ata.cholesky()?.solve(&atb);
        if !solved.iter().all(|v| v.is_finite()) {
            return None;
        }
        estimate = Point3::from(solved);
    }
    Some(estimate)
}

/// The robot's centre from the centroids of region `label` in every camera that sees it
/// whole; `None` when fewer than two do.
pub fn centroid_position(
    label: u8,
    states: &[Option<CameraState>],
    geometry: &[CameraGeometry],
    near: Point3<f64>,
    footprint: Option<&BodyFootprint>,
) -> Option<Point3<f64>> {
    // Per camera in parallel: the floor test marches every pixel's ray.
    let regions: Vec<(&CameraState, &CameraGeometry, RegionPixels)> = states
        .par_iter()
        .zip(geometry.par_iter())
        .filter_map(|(state, geometry)| {
            let state = state.as_ref()?;
            let region = RegionPixels::gather(state, geometry, label, footprint)?;
            region.whole().then_some((state, geometry, region))
        })
        .collect();
    let observe = |centre: Option<Point3<f64>>| -> Vec<(&CameraGeometry, [f64; 2])> {
        regions
            .iter()
            .filter_map(|(state, geometry, region)| {
                let para = centre.and_then(|p| {
                    let pc = geometry.to_camera(&p);
                    (pc.z > 1e-3).then(|| ParaPerspective { ray: [pc.x / pc.z, pc.y / pc.z], depth_m: pc.z })
                });
                Some((*geometry, region.centroid(state, geometry, para)?))
            })
            .collect()
    };
    let mut estimate = triangulate(&observe(None), near)?;
    // The perspective term: each centroid again under the para-perspective projection about
    // the current estimate, whose image of a centrally symmetric body is symmetric about the
    // centre's image (two passes: the correction is second order in size / distance).
    for _ in 0..2 {
        estimate = triangulate(&observe(Some(estimate)), estimate)?;
    }
    Some(estimate)
}

#[cfg(test)]
mod tests {
    use super::*;
    use fixtures::{Preset, Renderer, Scene, SceneConfig};
    use image::GrayImage;
    use ispace_core::DepthMap;

    /// The long axis of rasterised rectangles at known angles, within its stated sigma; a
    /// square has none.
    #[test]
    fn a_rectangles_long_axis_is_its_yaw_modulo_pi() {
        let footprint = |length: f64, width: f64, yaw: f64| {
            let (cell, size) = (0.02, 60usize);
            let (s, c) = yaw.sin_cos();
            let occupied = (0..size * size)
                .map(|i| {
                    let (x, y) = (((i % size) as f64 + 0.5) * cell - 0.6, ((i / size) as f64 + 0.5) * cell - 0.6);
                    let (along, across) = (c * x + s * y, -s * x + c * y);
                    along.abs() <= length / 2.0 && across.abs() <= width / 2.0
                })
                .collect();
            BodyFootprint {
                origin_m: [-0.6, -0.6],
                cell_m: cell,
                size: [size, size],
                occupied,
                floor_m: 0.0,
                top_m: 0.3,
            }
        };
        for k in 0..24 {
            let yaw = -3.0 + 0.25 * f64::from(k);
            let (theta, sigma) = footprint(0.45, 0.35, yaw).long_axis().unwrap();
            let mut error = (theta - yaw).rem_euclid(std::f64::consts::PI);
            if error > std::f64::consts::FRAC_PI_2 {
                error -= std::f64::consts::PI;
            }
            assert!(theta > -std::f64::consts::FRAC_PI_2 && theta <= std::f64::consts::FRAC_PI_2);
            assert!(error.abs() < sigma && sigma < 0.15, "yaw {yaw}: {theta} (sigma {sigma})");
            // A longer body is measured better.
            let (_, longer) = footprint(0.6, 0.3, yaw).long_axis().unwrap();
            assert!(longer < sigma / 2.0, "{longer} vs {sigma}");
        }
        assert_eq!(footprint(0.4, 0.4, 0.0).long_axis(), None);
    }

    /// A square lying flat (a robot's top), seen obliquely: its para-perspective image about
    /// its centre is a parallelogram centred on the centre's image, so the centroid of the
    /// mapped region must land there. Weighting each pixel by `s^2` instead of mapping its
    /// square misses the Jacobian's depth-gradient term, a visible offset here.
    #[test]
    fn the_mapped_centroid_of_an_oblique_square_is_its_centres_image() {
        use ispace_core::{Camera, Distortion, Intrinsics, Resolution, look_at};
        let pose = look_at(&Point3::new(0.4, -2.8, 2.4), &Point3::new(0.0, 0.0, 0.3), &Vector3::z()).unwrap();
        let intrinsics = Intrinsics { fu: 520.0, fv: 520.0, cu: 320.0, cv: 240.0 };
        let camera = Camera::new(intrinsics, Distortion::none(), Resolution { width: 640, height: 480 }, pose).unwrap();
        let geometry = CameraGeometry::new(&camera, 1);
        let (centre, half_m) = (Point3::new(0.05, 0.1, 0.3), 0.2);
        let origin = camera.centre_in_world();
        let (mut labels, mut depth) = (GrayImage::new(640, 480), DepthMap::new(640, 480));
        for (i, ray) in geometry.levels[0].rays.iter().enumerate() {
            // The camera-frame depth of a point at parameter t along (x_n, y_n, 1) is t.
            let direction = geometry.rotation.tr_mul(&Vector3::new(f64::from(ray[0]), f64::from(ray[1]), 1.0));
            let t = (centre.z - origin.z) / direction.z;
            let hit = origin + direction * t;
            if t > 0.0 && (hit.x - centre.x).abs() <= half_m && (hit.y - centre.y).abs() <= half_m {
                let (x, y) = ((i % 640) as u32, (i / 640) as u32);
                labels.put_pixel(x, y, image::Luma([1]));
                depth.put_pixel(x, y, image::Luma([t as f32]));
            }
        }
        let state = state_of(&labels, &depth);
        let region = RegionPixels::gather(&state, &geometry, 1, None).unwrap();
        assert!(region.whole() && region.kept.len() > 1500, "{} pixels", region.kept.len());
        let pc = geometry.to_camera(&centre);
        let para = ParaPerspective { ray: [pc.x / pc.z, pc.y / pc.z], depth_m: pc.z };
        let offset_px = |m: [f64; 2]| ((m[0] - para.ray[0]) * 520.0, (m[1] - para.ray[1]) * 520.0);
        let mapped = offset_px(region.centroid(&state, &geometry, Some(para)).unwrap());
        // The per-pixel weight s^2, for comparison.
        let (mut sx, mut sy, mut sw) = (0.0, 0.0, 0.0);
        for &i in &region.kept {
            let (ray, z) = (geometry.levels[0].rays[i as usize], f64::from(depth.as_raw()[i as usize]));
            let s = z / para.depth_m;
            sx += s * s * (s * f64::from(ray[0]) + (1.0 - s) * para.ray[0]);
            sy += s * s * (s * f64::from(ray[1]) + (1.0 - s) * para.ray[1]);
            sw += s * s;
        }
        let weighted = offset_px([sx / sw, sy / sw]);
        let plain = offset_px(region.centroid(&state, &geometry, None).unwrap());
        println!("offsets (px): mapped {mapped:?}, s^2-weighted {weighted:?}, plain {plain:?}");
        // Measured: mapped (-0.05, 0.04), s^2-weighted (-0.04, 0.27), plain (-0.03, 1.02);
        // the few hundredths are the outline's pixel steps.
        assert!(mapped.0.hypot(mapped.1) < 0.1, "{mapped:?}");
        assert!(weighted.1 > 0.2, "{weighted:?}");
    }

    /// A box's columns make the footprint; a shadow's low phantom beside it does not.
    #[test]
    fn a_low_phantom_beside_the_body_is_not_footprint() {
        let spec = GridSpec { origin_m: Point3::new(0.0, 0.0, 0.0), cell_m: 0.02, blocks: [6, 6, 6] };
        let mut voxels = Vec::new();
        for z in 0..15 {
            for y in 5..15 {
                for x in 5..15 {
                    voxels.push(spec.id([x, y, z]));
                }
            }
        }
        // The shadow's phantom: columns x 15..20 up to 8 cm (four layers).
        for z in 0..4 {
            for y in 5..15 {
                for x in 15..20 {
                    voxels.push(spec.id([x, y, z]));
                }
            }
        }
        let body = visualhull::body_layers(&spec, &voxels).unwrap();
        let footprint = BodyFootprint::of(&spec, &voxels, &body);
        assert!(footprint.holds(0.2, 0.2));
        assert!(!footprint.holds(0.35, 0.2), "the phantom's column");
        assert!(!footprint.holds(0.05, 0.2));
    }

    fn state_of(mask: &GrayImage, depth: &DepthMap) -> CameraState {
        CameraState::new(mask.clone(), depth.clone(), mask.clone())
    }

    /// The rays through the true regions' centroids meet within millimetres of the boxes'
    /// centres, as the perspective bound in the module's comment says, for every frame of a
    /// driving robot (the hull's centroid is off by 6-10 mm on the same frames).
    #[test]
    fn true_regions_triangulate_to_the_box_centre() {
        let scene = Scene::preset(Preset::Single, &SceneConfig { frames: 70, ..SceneConfig::default() }).unwrap();
        let renderer = Renderer::new(&scene);
        let geometry: Vec<CameraGeometry> = scene.cameras.cameras().iter().map(|c| CameraGeometry::new(c, 1)).collect();
        let (mut worst_xy, mut worst_z, mut sum_sq_xy, mut frames) = (0.0f64, 0.0f64, 0.0f64, 0);
        for frame in (10..70).step_by(6) {
            let Some(truth) = scene.robot_states(frame).first().copied() else { continue };
            let states: Vec<Option<CameraState>> = (0..geometry.len())
                .map(|c| {
                    let view = renderer.render(frame, c);
                    Some(state_of(&view.mask, &view.depth))
                })
                .collect();
            let near = truth.centre + Vector3::new(0.05, -0.05, 0.05);
            let p = centroid_position(truth.id, &states, &geometry, near, None).expect("four whole views");
            let e = p - truth.centre;
            worst_xy = worst_xy.max(e.xy().norm());
            worst_z = worst_z.max(e.z.abs());
            sum_sq_xy += e.xy().norm_squared();
            frames += 1;
        }
        let rms_xy = (sum_sq_xy / frames.max(1) as f64).sqrt();
        println!(
            "{frames} frames: XY RMS {:.1} mm, worst {:.1} mm; worst Z {:.1} mm",
            rms_xy * 1e3,
            worst_xy * 1e3,
            worst_z * 1e3
        );
        // Measured: XY RMS 2.3 mm, worst 4.1 mm, Z worst 0.9 mm (each pixel weighted by s^2
        // instead of its mapped square: 2.8, 5.1 and 2.9 mm; the plain centroids, without the
        // para-perspective pass: Z worst 7.2 mm).
        assert!(frames >= 9);
        assert!(rms_xy < 0.0027, "XY RMS {rms_xy}");
        assert!(worst_xy < 0.005, "XY {worst_xy}");
        assert!(worst_z < 0.0015, "Z {worst_z}");
    }
}
