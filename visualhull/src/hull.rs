//! Visual hull (Laurentini) on a voxel grid, robot candidates, and depth initialisation.
//!
//! The cameras are fixed, so each voxel's pixel in each camera is computed once
//! ([`VoxelTables`]). Voxels are stored block-major (blocks of 4x4x4), and every block's
//! image rectangle per camera is kept too: a frame first tests each block against the
//! silhouettes' integral images, and only blocks that can hold an occupied voxel are carved
//! voxel by voxel. A voxel is occupied when it falls inside the silhouette of every camera
//! that sees it, with one miss tolerated when 4 or more cameras see it; 26-connected
//! components above a minimum volume are the robot candidates.

use image::{GrayImage, Luma};
use ispace_core::DepthMap;
use ispace_core::{Camera, CameraArray};
use nalgebra::{Point2, Point3, Vector3};
use rayon::prelude::*;
use std::sync::OnceLock;

/// Voxels per block edge.
const BLOCK: usize = 4;
const BLOCK_VOXELS: usize = BLOCK * BLOCK * BLOCK;
/// Table entry of a voxel a camera does not see.
const NOT_SEEN: u32 = u32::MAX;
/// Spacing of the floor samples that find the covered floor area (m).
const COVERAGE_STEP_M: f64 = 0.05;

/// Knobs of the carving.
#[derive(Debug, Clone, PartialEq)]
pub struct HullParams {
    /// Voxel edge (m).
    pub cell_m: f64,
    /// Height of the carved space above the floor (m).
    pub height_m: f64,
    /// A voxel seen by fewer cameras is never occupied: two views carve only a wedge. Capped
    /// at the number of cameras present in the frame-set (but at least 2), so a small space
    /// or one with cameras left out still carves.
    pub min_views: usize,
    /// From this many views on, one camera may miss a voxel without carving it away...
    pub tolerate_miss_from: usize,
    /// ...provided the voxel falls within this many pixels of that camera's silhouette: the
    /// tolerance is for silhouette edge errors. A camera that clearly sees background there
    /// always carves (tolerating any miss makes the hull of 4 views as fat as that of 3, and
    /// doubles the depth-initialisation error on the fixtures).
    pub miss_band_px: u8,
    /// Smallest component kept as a robot candidate (m³).
    pub min_volume_m3: f64,
    /// A component whose top is higher than this (m) is no robot (a person, furniture): it
    /// is reported as another object. The hull's phantom roof rises about half a robot's
    /// height above it (0.40-0.46 m for the fixtures' 0.30 m robots), so the default keeps
    /// robots up to about 0.45 m (a Pioneer, a TurtleBot); a person's hull reaches higher even
    /// where cameras framed for robots see only their legs.
    pub max_robot_height_m: f64,
}

impl Default for HullParams {
    fn default() -> Self {
        Self {
            cell_m: 0.02,
            height_m: 1.0,
            min_views: 3,
            tolerate_miss_from: 4,
            miss_band_px: 1,
            min_volume_m3: 0.004,
            max_robot_height_m: 0.7,
        }
    }
}

impl HullParams {
    /// The views a floor point needs to be in the grid, with `cameras` cameras.
    fn coverage_views(&self, cameras: usize) -> usize {
        self.min_views.min(cameras).max(1)
    }

    fn allowed_misses(&self, views: usize) -> usize {
        usize::from(views >= self.tolerate_miss_from)
    }
}

/// The voxel grid: an axis-aligned box of whole blocks.
#[derive(Debug, Clone, PartialEq)]
pub struct GridSpec {
    /// Minimum corner (m).
    pub origin_m: Point3<f64>,
    /// Voxel edge (m).
    pub cell_m: f64,
    /// Number of blocks along x, y, z.
    pub blocks: [usize; 3],
}

impl GridSpec {
    /// The grid over the floor area that at least `min_views` cameras see and that two of
    /// them pin down horizontally ([`pair_observability`] at least
    /// [`MIN_PAIR_OBSERVABILITY`]), from the floor up to `height_m`. Where cameras look
    /// across a room, the floor beyond its far side is seen by several cameras, all from one
    /// side: their silhouettes intersect in long wedges there, a hull too elongated to place
    /// a robot, and that floor grows with every camera added (a ring of 16 cameras sees 440
    /// m² by 3 or more where its room has 36). A rig whose cameras pin down no floor point
    /// (cameras side by side) gets the floor that `min_views` see.
    pub fn covering(cameras: &CameraArray, params: &HullParams) -> Option<Self> {
        let centres: Vec<Point3<f64>> = cameras.cameras().iter().map(Camera::centre_in_world).collect();
        let (mut lo, mut hi) =
            (Point2::new(f64::INFINITY, f64::INFINITY), Point2::new(f64::NEG_INFINITY, f64::NEG_INFINITY));
        for c in &centres {
            lo = lo.inf(&c.xy());
            hi = hi.sup(&c.xy());
        }
        // Cameras on one side of the room look across it: search well beyond their span (and,
        // for a single camera, as far as a camera that high sees the floor at 10 degrees).
        let height = centres.iter().map(|c| c.z).fold(0.0f64, f64::max);
        let reach = (hi - lo).norm().max(height * 5.7).max(1.0);
        let (lo, hi) = (lo - Vector3::repeat(reach).xy(), hi + Vector3::repeat(reach).xy());
        let needed = params.coverage_views(cameras.len());
        let steps_x = ((hi.x - lo.x) / COVERAGE_STEP_M).ceil() as usize;
        let steps_y = ((hi.y - lo.y) / COVERAGE_STEP_M).ceil() as usize;
        // Per row: the bounds of the floor seen by enough cameras, and of the part of it
        // that a pair of them pins down.
        let (seen, pinned) = (0..=steps_y)
            .into_par_iter()
            .map(|j| {
                let (mut seen, mut pinned) = (FloorBounds::default(), FloorBounds::default());
                let mut views = Vec::with_capacity(centres.len());
                for i in 0..=steps_x {
                    let p = Point2::new(lo.x + i as f64 * COVERAGE_STEP_M, lo.y + j as f64 * COVERAGE_STEP_M);
                    match floor_coverage(cameras, &centres, p, needed, &mut views) {
                        FloorCoverage::Pinned => {
                            seen.add(p);
                            pinned.add(p);
                        }
                        FloorCoverage::Seen => seen.add(p),
                        FloorCoverage::Unseen => {}
                    }
                }
                (seen, pinned)
            })
            .reduce(|| (FloorBounds::default(), FloorBounds::default()), |(a, b), (c, d)| (a.union(c), b.union(d)));
        let (found_lo, found_hi) = pinned.0.or(seen.0)?;
        Some(Self::from_bounds(
            Point3::new(found_lo.x, found_lo.y, 0.0),
            Point3::new(found_hi.x, found_hi.y, params.height_m),
            params.cell_m,
        ))
    }

    /// The smallest grid of whole blocks containing the box `[min, max]`.
    pub fn from_bounds(min: Point3<f64>, max: Point3<f64>, cell_m: f64) -> Self {
        let block_m = cell_m * BLOCK as f64;
        let blocks = [0, 1, 2].map(|a| (((max[a] - min[a]) / block_m).ceil() as usize).max(1));
        Self { origin_m: min, cell_m, blocks }
    }

    /// Voxels along x, y, z.
    pub fn dims(&self) -> [usize; 3] {
        self.blocks.map(|b| b * BLOCK)
    }

    /// Total number of voxels.
    pub fn voxel_count(&self) -> usize {
        self.blocks.iter().product::<usize>() * BLOCK_VOXELS
    }

    /// The grid coordinates of a (block-major) voxel id.
    pub fn coords(&self, id: u32) -> [usize; 3] {
        let id = id as usize;
        let (block, local) = (id / BLOCK_VOXELS, id % BLOCK_VOXELS);
        let [bx, by, _] = self.blocks;
        let (bxi, byi, bzi) = (block % bx, (block / bx) % by, block / (bx * by));
        [bxi * BLOCK + local % BLOCK, byi * BLOCK + (local / BLOCK) % BLOCK, bzi * BLOCK + local / (BLOCK * BLOCK)]
    }

    /// The block-major id of grid coordinates.
    pub fn id(&self, [x, y, z]: [usize; 3]) -> u32 {
        let [bx, by, _] = self.blocks;
        let block = ((z / BLOCK) * by + y / BLOCK) * bx + x / BLOCK;
        let local = ((z % BLOCK) * BLOCK + y % BLOCK) * BLOCK + x % BLOCK;
        (block * BLOCK_VOXELS + local) as u32
    }

    /// Centre of a voxel (m).
    pub fn centre(&self, id: u32) -> Point3<f64> {
        let c = self.coords(id);
        self.origin_m + Vector3::new(c[0] as f64 + 0.5, c[1] as f64 + 0.5, c[2] as f64 + 0.5) * self.cell_m
    }
}

/// The smallest horizontal observability of a floor point from two of the cameras that
/// see it that still counts as pinned down: that of two level rays 60 degrees apart (1 -
/// cos 60°). Their silhouettes then intersect in a hull at most about 1/tan 30° = 1.7 times
/// as long as the robot is wide.
pub const MIN_PAIR_OBSERVABILITY: f64 = 0.5;

/// How well two cameras pin down a floor point horizontally: the smaller eigenvalue of
/// `P_u + P_v`, where `P = I - d_xy d_xy^T` for the unit ray `d` from the point to a camera
/// (`u`, `v`: point to camera centre, any length). A camera's silhouette leaves a point
/// free along its ray: horizontally, along the ray's floor direction, by its elevation's
/// cosine. Two cameras straight above give 2, two level rays alpha apart 1 - |cos alpha|,
/// cameras on one line through the point 0.
pub fn pair_observability(u: &Vector3<f64>, v: &Vector3<f64>) -> f64 {
    let free = |w: &Vector3<f64>| {
        let d = w.xy() / w.norm().max(f64::MIN_POSITIVE);
        nalgebra::Matrix2::identity() - d * d.transpose()
    };
    let m = free(u) + free(v);
    let (trace, det) = (m.trace(), m.determinant());
    0.5 * (trace - (trace * trace - 4.0 * det).max(0.0).sqrt())
}

/// How the cameras see one floor point.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum FloorCoverage {
    /// By fewer than the views needed.
    Unseen,
    /// By enough cameras, but no pair of them pins it down.
    Seen,
    /// By enough cameras, two of which pin it down (or by the one camera needed).
    Pinned,
}

/// The coverage of floor point `p` (z = 0) by `cameras` (centres `centres`), needing
/// `needed` views; `views` is scratch space.
fn floor_coverage(
    cameras: &CameraArray,
    centres: &[Point3<f64>],
    p: Point2<f64>,
    needed: usize,
    views: &mut Vec<Vector3<f64>>,
) -> FloorCoverage {
    let p = Point3::new(p.x, p.y, 0.0);
    views.clear();
    views.extend(
        cameras
            .cameras()
            .iter()
            .zip(centres)
            .filter(|(c, _)| c.project(&p).is_some_and(|px| c.contains(&px)))
            .map(|(_, centre)| centre - p),
    );
    if views.len() < needed {
        return FloorCoverage::Unseen;
    }
    let pins = views
        .iter()
        .enumerate()
        .any(|(a, u)| views[a + 1..].iter().any(|v| pair_observability(u, v) >= MIN_PAIR_OBSERVABILITY));
    if pins || views.len() < 2 { FloorCoverage::Pinned } else { FloorCoverage::Seen }
}

/// Per block column of `spec` (x fastest), whether it is carved: it touches the floor
/// that enough cameras see and a pair of them pins down (see [`GridSpec::covering`]; within
/// one column of it, so that a robot at its edge keeps its whole hull). Where no floor point
/// is pinned down, the floor enough cameras see; where none is, every column.
fn carved_columns(cameras: &CameraArray, spec: &GridSpec, params: &HullParams) -> Vec<bool> {
    let [bx, by, _] = spec.blocks;
    let block_m = spec.cell_m * BLOCK as f64;
    let centres: Vec<Point3<f64>> = cameras.cameras().iter().map(Camera::centre_in_world).collect();
    let needed = params.coverage_views(cameras.len());
    // Coverage of the columns' corners, (bx + 1) x (by + 1).
    let corners: Vec<FloorCoverage> = (0..(bx + 1) * (by + 1))
        .into_par_iter()
        .map_init(Vec::new, |views, k| {
            let p = spec.origin_m.xy() + Vector3::new((k % (bx + 1)) as f64, (k / (bx + 1)) as f64, 0.0).xy() * block_m;
            floor_coverage(cameras, &centres, p, needed, views)
        })
        .collect();
    let wanted = if corners.contains(&FloorCoverage::Pinned) {
        FloorCoverage::Pinned
    } else if corners.contains(&FloorCoverage::Seen) {
        FloorCoverage::Seen
    } else {
        return vec![true; bx * by];
    };
    let covered = |x: usize, y: usize| {
        [(0, 0), (1, 0), (0, 1), (1, 1)].iter().any(|(dx, dy)| corners[(y + dy) * (bx + 1) + x + dx] == wanted)
    };
    (0..bx * by)
        .map(|c| {
            let (x, y) = (c % bx, c / bx);
            (x.saturating_sub(1)..=(x + 1).min(bx - 1))
                .any(|nx| (y.saturating_sub(1)..=(y + 1).min(by - 1)).any(|ny| covered(nx, ny)))
        })
        .collect()
}

/// The bounding box of floor points, empty at first.
#[derive(Debug, Clone, Copy, Default)]
struct FloorBounds(Option<(Point2<f64>, Point2<f64>)>);

impl FloorBounds {
    fn add(&mut self, p: Point2<f64>) {
        self.0 = Some(self.0.map_or((p, p), |(lo, hi)| (lo.inf(&p), hi.sup(&p))));
    }

    fn union(self, other: Self) -> Self {
        match (self.0, other.0) {
            (Some((a, b)), Some((c, d))) => Self(Some((a.inf(&c), b.sup(&d)))),
            (a, b) => Self(a.or(b)),
        }
    }
}

/// Inclusive pixel rectangle covering a block's image in one camera, clipped to the image;
/// `x0 > x1` when the camera does not see the block at all. `whole` when the entire block
/// is inside the image.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct BlockRect {
    x0: u16,
    y0: u16,
    x1: u16,
    y1: u16,
    whole: bool,
}

const UNSEEN_RECT: BlockRect = BlockRect { x0: 1, y0: 0, x1: 0, y1: 0, whole: false };

/// Per camera, the pixel of every voxel and the rectangle of every block, computed once per
/// camera array.
#[derive(Debug, Clone)]
pub struct VoxelTables {
    spec: GridSpec,
    params: HullParams,
    cameras: CameraArray,
    /// Per camera and block, its voxels' pixels once projected.
    pixels: Vec<Vec<OnceLock<Box<[u32]>>>>,
    rects: Vec<Vec<BlockRect>>,
    /// Per camera, the union of the rectangles of every super-block (`SUPER`^3 blocks): one
    /// test clears a whole stretch of empty floor.
    super_rects: Vec<Vec<BlockRect>>,
    /// Per camera, the normalised ray `(x/z, y/z)` of every pixel in the camera frame (NaN
    /// where there is none): what the depth initialisation casts, and the first pyramid
    /// level of the brightness constraint's geometry (see [`Self::pixel_rays`]).
    rays: Vec<Vec<[f32; 2]>>,
}

impl VoxelTables {
    /// Precomputes every pixel's ray and the image rectangle of every block a camera can see
    /// (parallel); the voxels' pixels follow block by block on first use (4 bytes per voxel
    /// and camera). A camera's work is in proportion to the blocks in its field of view, and
    /// only blocks over the carved floor ([`GridSpec::covering`]) are considered.
    pub fn new(cameras: &CameraArray, spec: GridSpec, params: HullParams) -> Self {
        let blocks = spec.blocks.iter().product::<usize>();
        let columns = carved_columns(cameras, &spec, &params);
        let rays: Vec<Vec<[f32; 2]>> = cameras.cameras().iter().map(pixel_rays).collect();
        let rects: Vec<Vec<BlockRect>> = cameras
            .cameras()
            .iter()
            .zip(&rays)
            .map(|(camera, rays)| camera_block_rects(camera, rays, &spec, &columns))
            .collect();
        debug_assert!(rects.iter().all(|r| r.len() == blocks));
        // The voxels' pixels are projected block by block on first use: robots visit a small
        // part of the floor, and projecting all of it (17 million voxel-cameras for a 6 m room
        // at 2 cm) was a third of the set-up.
        let pixels = rects.iter().map(|r| (0..r.len()).map(|_| OnceLock::new()).collect()).collect();
        let super_rects = rects.iter().map(|r| super_block_rects(&spec, r)).collect();
        Self { spec, params, cameras: cameras.clone(), pixels, rects, super_rects, rays }
    }

    /// The normalised ray `(x/z, y/z)` of every pixel of camera `camera` (row-major, NaN where
    /// the lens model has none), as [`pixel_rays`] computes them: one undistortion per pixel
    /// and camera array, shared with the brightness constraint's tables. Empty for a camera
    /// index out of range.
    pub fn pixel_rays(&self, camera: usize) -> &[[f32; 2]] {
        self.rays.get(camera).map_or(&[], Vec::as_slice)
    }

    /// The grid.
    pub fn spec(&self) -> &GridSpec {
        &self.spec
    }

    /// The carving parameters.
    pub fn params(&self) -> &HullParams {
        &self.params
    }

    /// The cameras the tables were computed for.
    pub fn cameras(&self) -> &CameraArray {
        &self.cameras
    }

    /// The pixel index (`v * width + u`) where voxel `id`'s centre projects in camera
    /// `camera`, `None` when that camera does not see it.
    #[inline]
    pub fn voxel_pixel(&self, camera: usize, id: u32) -> Option<u32> {
        let (block, local) = (id as usize / BLOCK_VOXELS, id as usize % BLOCK_VOXELS);
        self.block_pixels(camera, block)?.get(local).copied().filter(|p| *p != NOT_SEEN)
    }

    /// The pixel of every voxel of block `block` in camera `camera` ([`NOT_SEEN`] where it
    /// does not see it), projected on first use.
    fn block_pixels(&self, camera: usize, block: usize) -> Option<&[u32]> {
        let cell = self.pixels.get(camera)?.get(block)?;
        let rect = self.rects.get(camera)?.get(block)?;
        let camera = self.cameras.cameras().get(camera)?;
        Some(cell.get_or_init(|| project_block(camera, &self.spec, block, rect)))
    }

    /// Table memory in bytes (voxel pixels of the blocks projected so far).
    pub fn memory_bytes(&self) -> usize {
        self.pixels.iter().flatten().filter_map(OnceLock::get).map(|p| p.len() * 4).sum::<usize>()
            + self.rects.iter().chain(&self.super_rects).map(|r| r.len() * 8).sum::<usize>()
            + self.rays.iter().map(|r| r.len() * 8).sum::<usize>()
    }

    /// Carves the occupancy grid from one frame-set's silhouettes (`None`: camera absent or
    /// left out). Silhouettes are 8-bit masks, non-zero for foreground, of each camera's size.
    pub fn carve(&self, silhouettes: &[Option<&GrayImage>]) -> OccupancyGrid {
        let silhouettes: Vec<Option<&GrayImage>> = silhouettes
            .iter()
            .zip(self.cameras.cameras())
            .map(|(s, c)| s.filter(|m| m.dimensions() == (c.resolution().width, c.resolution().height)))
            .collect();
        let integrals: Vec<Option<Integral>> = silhouettes.par_iter().map(|s| s.map(Integral::new)).collect();
        let silhouettes = &silhouettes;
        let band = i64::from(self.params.miss_band_px);
        let present = integrals.iter().filter(|i| i.is_some()).count();
        // With cameras left out, carve with those that remain (two at least: one view cannot
        // localise anything) rather than return an empty grid.
        let needed = self.params.min_views.min(present).max(2).min(self.cameras.len());
        let integrals = &integrals;
        // Conservative test of a block or super-block from its rectangles: enough cameras may
        // see foreground in it (a voxel's views, misses within the band included, all have
        // foreground in the grown rectangle), and none sees it whole without any (that camera
        // carves every voxel away). A super-block's rectangle holds its blocks', so a
        // super-block that fails holds no block that passes.
        let viable = |rects: &[Vec<BlockRect>], b: usize| {
            let mut possible = 0;
            for (c, integral) in integrals.iter().enumerate() {
                let Some(integral) = integral else { continue };
                let rect = rects[c][b];
                if rect.x0 > rect.x1 {
                    continue; // the camera does not see this block
                }
                if integral.sum(rect.grown(band as u16, integral)) > 0 {
                    possible += 1;
                } else if rect.whole {
                    return false; // this camera carves every voxel of it away
                }
                // A partly visible block without foreground in view: its visible voxels
                // miss this camera, the others are not seen by it; neither counts here.
            }
            possible >= needed
        };
        let [bx, by, bz] = self.spec.blocks;
        let supers = super_dims(self.spec.blocks);
        let mut occupied: Vec<u32> = (0..supers.iter().product::<usize>())
            .into_par_iter()
            .filter(|&sb| viable(&self.super_rects, sb))
            .flat_map_iter(|sb| {
                let (sx, sy, sz) = (sb % supers[0], (sb / supers[0]) % supers[1], sb / (supers[0] * supers[1]));
                let zs = sz * SUPER..(sz * SUPER + SUPER).min(bz);
                zs.flat_map(move |z| {
                    (sy * SUPER..(sy * SUPER + SUPER).min(by)).flat_map(move |y| {
                        (sx * SUPER..(sx * SUPER + SUPER).min(bx)).map(move |x| (z * by + y) * bx + x)
                    })
                })
            })
            .flat_map_iter(|b| {
                let block_viable = viable(&self.rects, b);
                let first = b * BLOCK_VOXELS;
                let pixels: Vec<Option<&[u32]>> = if block_viable {
                    (0..silhouettes.len()).map(|c| self.block_pixels(c, b)).collect()
                } else {
                    Vec::new()
                };
                (first..first + BLOCK_VOXELS).filter(move |_| block_viable).filter_map(move |v| {
                    let (mut views, mut misses) = (0usize, 0usize);
                    for (c, s) in silhouettes.iter().enumerate() {
                        let (Some(mask), Some(Some(block))) = (s, pixels.get(c)) else { continue };
                        let pixel = block[v - first];
                        if pixel == NOT_SEEN {
                            continue;
                        }
                        views += 1;
                        if mask.as_raw()[pixel as usize] == 0 {
                            if !near_foreground(mask, pixel, band) {
                                return None; // clearly background in this camera
                            }
                            misses += 1;
                        }
                    }
                    (views >= needed && misses <= self.params.allowed_misses(views)).then_some(v as u32)
                })
            })
            .collect();
        // Super-blocks visit the voxels out of id order; the grid keeps them sorted.
        occupied.par_sort_unstable();
        OccupancyGrid { spec: self.spec.clone(), occupied }
    }
}

/// Blocks per super-block along each axis.
const SUPER: usize = 4;

/// Super-blocks along x, y, z for a grid of `blocks`.
fn super_dims(blocks: [usize; 3]) -> [usize; 3] {
    blocks.map(|n| n.div_ceil(SUPER))
}

/// The normalised ray `(x/z, y/z)` of every pixel of `camera`, row-major (NaN where
/// [`Camera::unproject`] has none); parallel over pixels.
pub fn pixel_rays(camera: &Camera) -> Vec<[f32; 2]> {
    let width = camera.resolution().width as usize;
    (0..camera.resolution().pixel_count())
        .into_par_iter()
        .map(|i| {
            let pixel = Point2::new((i % width) as f64, (i / width) as f64);
            camera.unproject(&pixel).map_or([f32::NAN; 2], |d| [(d.x / d.z) as f32, (d.y / d.z) as f32])
        })
        .collect()
}

/// The normalised image-plane box `[x_min, x_max, y_min, y_max]` (of `x/z`, `y/z`) that
/// holds every pixel's ray, from the rays of the image's border (`rays` as [`pixel_rays`]),
/// widened by two pixels; `None` where a border pixel has no ray (a lens seeing 180 degrees
/// or more), when no box bounds the view.
fn field_of_view(camera: &Camera, rays: &[[f32; 2]]) -> Option<[f64; 4]> {
    let r = camera.resolution();
    let (w, h) = (r.width as usize, r.height as usize);
    let border = (0..w).flat_map(|x| [x, (h - 1) * w + x]).chain((0..h).flat_map(|y| [y * w, y * w + w - 1]));
    let mut fov = [f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY];
    for i in border {
        let [x, y] = rays.get(i)?.map(f64::from);
        if !(x.is_finite() && y.is_finite()) {
            return None;
        }
        fov = [fov[0].min(x), fov[1].max(x), fov[2].min(y), fov[3].max(y)];
    }
    let pad = 2.0 / camera.intrinsics().fu.min(camera.intrinsics().fv).max(1e-9);
    Some([fov[0] - pad, fov[1] + pad, fov[2] - pad, fov[3] + pad])
}

/// Whether the box `[lo, hi]` (world) lies wholly outside the camera's field of view
/// (`fov` as [`field_of_view`]): all eight corners beyond one of the four planes through
/// the camera centre and the box's edges, `x <= x_max z` and the like. The view is a cone
/// within those planes, so a box outside one of them holds no visible point (behind the
/// camera included).
fn outside_view(camera: &Camera, fov: &[f64; 4], lo: &Point3<f64>, hi: &Point3<f64>) -> bool {
    let corners = (0..8).map(|i| {
        camera.camera_from_world()
            * Point3::new(
                if i & 1 == 0 { lo.x } else { hi.x },
                if i & 2 == 0 { lo.y } else { hi.y },
                if i & 4 == 0 { lo.z } else { hi.z },
            )
    });
    let mut beyond = [true; 4];
    for q in corners {
        beyond[0] &= q.x < fov[0] * q.z;
        beyond[1] &= q.x > fov[1] * q.z;
        beyond[2] &= q.y < fov[2] * q.z;
        beyond[3] &= q.y > fov[3] * q.z;
    }
    beyond.iter().any(|b| *b)
}

/// Every block's image rectangle in one camera: unseen outside the carved `columns` and
/// outside the camera's view (tested per super-block), else from the block's corners, edge
/// and face midpoints (edges bow under distortion), clipped to the image. Neighbouring
/// blocks share those points: within a super-block they form a lattice at half-block steps,
/// projected once.
fn camera_block_rects(camera: &Camera, rays: &[[f32; 2]], spec: &GridSpec, columns: &[bool]) -> Vec<BlockRect> {
    let [bx, by, bz] = spec.blocks;
    let supers = super_dims(spec.blocks);
    let fov = field_of_view(camera, rays);
    let block_m = spec.cell_m * BLOCK as f64;
    let half_block = 0.5 * block_m;
    let r = camera.resolution();
    let (max_x, max_y) = (f64::from(r.width - 1), f64::from(r.height - 1));
    let seen: Vec<Vec<(usize, BlockRect)>> = (0..supers.iter().product::<usize>())
        .into_par_iter()
        .filter_map(|sb| {
            let (sx, sy, sz) = (sb % supers[0], (sb / supers[0]) % supers[1], sb / (supers[0] * supers[1]));
            let first = [sx * SUPER, sy * SUPER, sz * SUPER];
            let len = [SUPER.min(bx - first[0]), SUPER.min(by - first[1]), SUPER.min(bz - first[2])];
            let any_carved =
                (first[1]..first[1] + len[1]).any(|y| (first[0]..first[0] + len[0]).any(|x| columns[y * bx + x]));
            if !any_carved {
                return None;
            }
            let lo = spec.origin_m + Vector3::new(first[0] as f64, first[1] as f64, first[2] as f64) * block_m;
            let hi = lo + Vector3::new(len[0] as f64, len[1] as f64, len[2] as f64) * block_m;
            if fov.is_some_and(|fov| outside_view(camera, &fov, &lo, &hi)) {
                return None;
            }
            let lattice = len.map(|l| 2 * l + 1);
            let projected: Vec<Option<Point2<f64>>> = (0..lattice.iter().product::<usize>())
                .map(|l| {
                    let (lx, ly, lz) = (l % lattice[0], (l / lattice[0]) % lattice[1], l / (lattice[0] * lattice[1]));
                    camera.project(&(lo + Vector3::new(lx as f64, ly as f64, lz as f64) * half_block))
                })
                .collect();
            let rects = (0..len.iter().product::<usize>())
                .map(|k| {
                    let (x, y, z) = (k % len[0], (k / len[0]) % len[1], k / (len[0] * len[1]));
                    let block = ((first[2] + z) * by + first[1] + y) * bx + first[0] + x;
                    if !columns[(first[1] + y) * bx + first[0] + x] {
                        return (block, UNSEEN_RECT);
                    }
                    let (mut lo, mut hi) = ((f64::INFINITY, f64::INFINITY), (f64::NEG_INFINITY, f64::NEG_INFINITY));
                    let (mut whole, mut behind) = (true, false);
                    for i in 0..27 {
                        let (lx, ly, lz) = (2 * x + i % 3, 2 * y + (i / 3) % 3, 2 * z + i / 9);
                        match projected[(lz * lattice[1] + ly) * lattice[0] + lx] {
                            Some(px) => {
                                whole &= camera.contains(&px);
                                lo = (lo.0.min(px.x), lo.1.min(px.y));
                                hi = (hi.0.max(px.x), hi.1.max(px.y));
                            }
                            None => behind = true,
                        }
                    }
                    let off_image = hi.0 + 1.0 < 0.0 || hi.1 + 1.0 < 0.0 || lo.0 - 1.0 > max_x || lo.1 - 1.0 > max_y;
                    let rect = if behind {
                        // Part of the block is behind the camera: no safe rectangle; its
                        // voxels are decided one by one.
                        BlockRect { x0: 0, y0: 0, x1: max_x as u16, y1: max_y as u16, whole: false }
                    } else if off_image {
                        UNSEEN_RECT
                    } else {
                        let clamp = |v: f64, max: f64| v.clamp(0.0, max) as u16;
                        BlockRect {
                            x0: clamp((lo.0 - 1.0).floor(), max_x),
                            y0: clamp((lo.1 - 1.0).floor(), max_y),
                            x1: clamp((hi.0 + 1.0).ceil(), max_x),
                            y1: clamp((hi.1 + 1.0).ceil(), max_y),
                            whole,
                        }
                    };
                    (block, rect)
                })
                .collect();
            Some(rects)
        })
        .collect();
    let mut rects = vec![UNSEEN_RECT; bx * by * bz];
    for (block, rect) in seen.into_iter().flatten() {
        rects[block] = rect;
    }
    rects
}

/// Per super-block, the union of its blocks' rectangles in one camera: unseen when no block
/// is seen, whole only when every block is.
fn super_block_rects(spec: &GridSpec, rects: &[BlockRect]) -> Vec<BlockRect> {
    let [bx, by, bz] = spec.blocks;
    let supers = super_dims(spec.blocks);
    let mut out = vec![UNSEEN_RECT; supers.iter().product()];
    let mut all_whole = vec![true; out.len()];
    for z in 0..bz {
        for y in 0..by {
            for x in 0..bx {
                let sb = ((z / SUPER) * supers[1] + y / SUPER) * supers[0] + x / SUPER;
                let r = rects[(z * by + y) * bx + x];
                all_whole[sb] &= r.whole && r.x0 <= r.x1;
                if r.x0 > r.x1 {
                    continue;
                }
                let u = &mut out[sb];
                *u = if u.x0 > u.x1 {
                    r
                } else {
                    BlockRect {
                        x0: u.x0.min(r.x0),
                        y0: u.y0.min(r.y0),
                        x1: u.x1.max(r.x1),
                        y1: u.y1.max(r.y1),
                        whole: false,
                    }
                };
            }
        }
    }
    for (u, whole) in out.iter_mut().zip(all_whole) {
        u.whole = whole && u.x0 <= u.x1;
    }
    out
}

/// The pixel of every voxel of block `block` in `camera` ([`NOT_SEEN`] where it is off the
/// image or behind the camera): voxel centres stepped in the camera frame from the block's
/// first, three additions instead of a transform per voxel.
fn project_block(camera: &Camera, spec: &GridSpec, block: usize, rect: &BlockRect) -> Box<[u32]> {
    if rect.x0 > rect.x1 {
        // The block's image lies off the image: so do its voxels'.
        return vec![NOT_SEEN; BLOCK_VOXELS].into_boxed_slice();
    }
    let width = camera.resolution().width;
    let camera_from_world = camera.camera_from_world();
    let steps =
        [Vector3::x(), Vector3::y(), Vector3::z()].map(|axis| camera_from_world.rotation * (axis * spec.cell_m));
    let base = camera_from_world * spec.centre((block * BLOCK_VOXELS) as u32);
    (0..BLOCK_VOXELS)
        .map(|local| {
            let (x, y, z) = (local % BLOCK, (local / BLOCK) % BLOCK, local / (BLOCK * BLOCK));
            let p = base + steps[0] * x as f64 + steps[1] * y as f64 + steps[2] * z as f64;
            match camera.project_from_camera(&p).filter(|px| camera.contains(px)) {
                Some(px) => px.y.round() as u32 * width + px.x.round() as u32,
                None => NOT_SEEN,
            }
        })
        .collect()
}

/// Whether any pixel within `band` (L-infinity) of `pixel` is foreground.
fn near_foreground(mask: &GrayImage, pixel: u32, band: i64) -> bool {
    let (w, h) = (i64::from(mask.width()), i64::from(mask.height()));
    let (x, y) = (i64::from(pixel) % w, i64::from(pixel) / w);
    for yy in (y - band).max(0)..=(y + band).min(h - 1) {
        for xx in (x - band).max(0)..=(x + band).min(w - 1) {
            if mask.as_raw()[(yy * w + xx) as usize] != 0 {
                return true;
            }
        }
    }
    false
}

impl BlockRect {
    /// The rectangle grown by `by` pixels, clipped to the integral's image.
    fn grown(self, by: u16, integral: &Integral) -> Self {
        let (max_x, max_y) = ((integral.width - 2) as u16, (integral.sums.len() / integral.width - 2) as u16);
        Self {
            x0: self.x0.saturating_sub(by),
            y0: self.y0.saturating_sub(by),
            x1: (self.x1 + by).min(max_x),
            y1: (self.y1 + by).min(max_y),
            whole: self.whole,
        }
    }
}

/// Summed-area table of a mask (counts of foreground pixels).
struct Integral {
    width: usize,
    sums: Vec<u32>,
}

impl Integral {
    fn new(mask: &GrayImage) -> Self {
        let (w, h) = (mask.width() as usize, mask.height() as usize);
        let mut sums = vec![0u32; (w + 1) * (h + 1)];
        for y in 0..h {
            let mut row = 0u32;
            for x in 0..w {
                row += u32::from(mask.as_raw()[y * w + x] != 0);
                sums[(y + 1) * (w + 1) + x + 1] = sums[y * (w + 1) + x + 1] + row;
            }
        }
        Self { width: w + 1, sums }
    }

    fn sum(&self, r: BlockRect) -> u32 {
        let at = |x: u16, y: u16| self.sums[usize::from(y) * self.width + usize::from(x)];
        let (x0, y0, x1, y1) = (r.x0, r.y0, r.x1 + 1, r.y1 + 1);
        at(x1, y1) + at(x0, y0) - at(x0, y1) - at(x1, y0)
    }
}

/// The occupied voxels of one frame-set.
#[derive(Debug, Clone, PartialEq)]
pub struct OccupancyGrid {
    spec: GridSpec,
    occupied: Vec<u32>,
}

/// A connected component of the hull: a robot candidate.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotCandidate {
    /// Mean of the voxel centres (m).
    pub centroid_m: Point3<f64>,
    /// Minimum corner of the voxels' bounding box (m).
    pub bbox_min_m: Point3<f64>,
    /// Maximum corner (m).
    pub bbox_max_m: Point3<f64>,
    /// Occupied volume (m³).
    pub volume_m3: f64,
    /// Its voxels (block-major ids).
    pub voxels: Vec<u32>,
}

impl OccupancyGrid {
    /// The grid.
    pub fn spec(&self) -> &GridSpec {
        &self.spec
    }

    /// Occupied voxel ids.
    pub fn occupied(&self) -> &[u32] {
        &self.occupied
    }

    /// Occupied volume (m³).
    pub fn volume_m3(&self) -> f64 {
        self.occupied.len() as f64 * self.spec.cell_m.powi(3)
    }

    /// 26-connected components of at least `min_volume_m3`, largest first.
    pub fn components(&self, min_volume_m3: f64) -> Vec<RobotCandidate> {
        let n = self.spec.voxel_count();
        let mut pending = vec![0u64; n.div_ceil(64)];
        for &v in &self.occupied {
            pending[v as usize / 64] |= 1 << (v % 64);
        }
        let dims = self.spec.dims();
        let cell_volume = self.spec.cell_m.powi(3);
        let mut out = Vec::new();
        let mut stack = Vec::new();
        for &seed in &self.occupied {
            if pending[seed as usize / 64] & (1 << (seed % 64)) == 0 {
                continue;
            }
            pending[seed as usize / 64] &= !(1 << (seed % 64));
            stack.push(seed);
            let mut voxels = Vec::new();
            while let Some(v) = stack.pop() {
                voxels.push(v);
                let [x, y, z] = self.spec.coords(v);
                for dz in -1i64..=1 {
                    for dy in -1i64..=1 {
                        for dx in -1i64..=1 {
                            let (nx, ny, nz) = (x as i64 + dx, y as i64 + dy, z as i64 + dz);
                            if nx < 0
                                || ny < 0
                                || nz < 0
                                || nx >= dims[0] as i64
                                || ny >= dims[1] as i64
                                || nz >= dims[2] as i64
                            {
                                continue;
                            }
                            let id = self.spec.id([nx as usize, ny as usize, nz as usize]);
                            let (word, bit) = (id as usize / 64, 1u64 << (id % 64));
                            if pending[word] & bit != 0 {
                                pending[word] &= !bit;
                                stack.push(id);
                            }
                        }
                    }
                }
            }
            if (voxels.len() as f64) * cell_volume < min_volume_m3 {
                continue;
            }
            for part in split_by_height(&self.spec, voxels, min_volume_m3) {
                out.push(self.candidate(part));
            }
        }
        out.sort_by(|a, b| b.volume_m3.total_cmp(&a.volume_m3));
        out
    }

    fn candidate(&self, voxels: Vec<u32>) -> RobotCandidate {
        {
            let volume_m3 = voxels.len() as f64 * self.spec.cell_m.powi(3);
            let half = Vector3::repeat(0.5 * self.spec.cell_m);
            let (mut lo, mut hi, mut sum) = (
                Point3::new(f64::INFINITY, f64::INFINITY, f64::INFINITY),
                Point3::new(f64::NEG_INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY),
                Vector3::zeros(),
            );
            for &v in &voxels {
                let c = self.spec.centre(v);
                lo = lo.inf(&(c - half));
                hi = hi.sup(&(c + half));
                sum += c.coords;
            }
            RobotCandidate {
                centroid_m: Point3::from(sum / voxels.len() as f64),
                bbox_min_m: lo,
                bbox_max_m: hi,
                volume_m3,
                voxels,
            }
        }
    }
}

/// Height above the hull's bottom of the layers a floor shadow can carve (m).
const SKIRT_HEIGHT_M: f64 = 0.04;

/// A layer whose area is under this fraction of the body's cross-section is roof phantom.
const ROOF_AREA_FRACTION: f64 = 0.6;

/// The centre of the body a set of hull voxels holds, with the hull's *roof* left out.
///
/// The visual hull of a robot seen from cameras looking down is the robot plus a phantom
/// roof over its top (points above the top face whose rays all hit the top face), which
/// lifts the centroid and tilts it towards the side the cameras see least. Layer by layer
/// the hull's area stays at the robot's cross-section up to its top and shrinks above it,
/// so the top is where a layer's area falls under 60 % of the median area
/// of the lower half (interpolated within that layer by its area). Returns the XY centroid
/// of the voxels below the top and the middle of floor-to-top height (the bounding-box centre
/// that ground truth uses for z); the XY centroid leaves out the bottom 4 cm, where floor
/// shadows carve a skirt. `None` for no voxels.
pub fn body_centre(spec: &GridSpec, voxels: &[u32]) -> Option<Point3<f64>> {
    Some(body_centre_in(spec, voxels, &body_layers(spec, voxels)?))
}

/// [`body_centre`] with the voxels' [`BodyLayers`] already found.
pub fn body_centre_in(spec: &GridSpec, voxels: &[u32], body: &BodyLayers) -> Point3<f64> {
    let (mut sum, mut n) = (Vector3::zeros(), 0usize);
    for &id in voxels {
        let z = spec.coords(id)[2];
        if z >= body.skirt_top && z <= body.roof_layer {
            sum += spec.centre(id).coords;
            n += 1;
        }
    }
    let c = sum / n.max(1) as f64;
    Point3::new(c.x, c.y, 0.5 * (body.bottom_m + body.top_m))
}

/// Where, in a component's layers, the robot's body is: above the floor-shadow skirt, up to
/// the last layer below the phantom roof (see [`body_centre`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyLayers {
    /// First grid layer above the skirt.
    pub skirt_top: usize,
    /// Last grid layer of the body.
    pub roof_layer: usize,
    /// Bottom of the lowest voxel (m).
    pub bottom_m: f64,
    /// The top, interpolated within the last layer by its area (m).
    pub top_m: f64,
}

/// The body's layers of a set of hull voxels; `None` for no voxels.
pub fn body_layers(spec: &GridSpec, voxels: &[u32]) -> Option<BodyLayers> {
    let (mut z_lo, mut z_hi) = (usize::MAX, 0usize);
    for &id in voxels {
        let z = spec.coords(id)[2];
        z_lo = z_lo.min(z);
        z_hi = z_hi.max(z);
    }
    if z_lo > z_hi {
        return None;
    }
    let mut area = vec![0usize; z_hi - z_lo + 1];
    for &id in voxels {
        area[spec.coords(id)[2] - z_lo] += 1;
    }
    let mut lower: Vec<usize> = area[..area.len().div_ceil(2)].to_vec();
    lower.sort_unstable();
    let reference = lower[lower.len() / 2].max(1) as f64;
    // The first layer above the lower half that is thinner than the body.
    let start = area.len().div_ceil(2);
    let top_layer =
        (start..area.len()).find(|&k| (area[k] as f64) < ROOF_AREA_FRACTION * reference).unwrap_or(area.len());
    // The top lies in the last full layer; how far up is its area's share of the body's.
    let last = top_layer.saturating_sub(1);
    let fill = (area[last] as f64 / reference).min(1.0);
    let bottom_m = spec.origin_m.z + z_lo as f64 * spec.cell_m;
    let top_m = spec.origin_m.z + (z_lo + last) as f64 * spec.cell_m + fill * spec.cell_m;
    // Shadows on the floor are foreground in every camera and carve into a skirt one or two
    // voxels high around the robot's foot.
    let skirt = ((SKIRT_HEIGHT_M / spec.cell_m).ceil() as usize).min(last);
    Some(BodyLayers { skirt_top: z_lo + skirt, roof_layer: z_lo + last, bottom_m, top_m })
}

/// Fraction of a component's height that its cores must reach: robots standing side by side
/// are joined, if at all, by a low bridge (cameras 30-40 degrees up cannot see down into a
/// narrow gap, so every silhouette merges there near the floor).
const CORE_HEIGHT_FRACTION: f64 = 0.7;

/// Splits a component whose height map has two or more separate tall cores, each with at
/// least `min_volume_m3` of voxels under it; every voxel goes to the nearest core (XY,
/// 8-connected growth over the component's columns). A single robot has one core and is
/// returned whole.
fn split_by_height(spec: &GridSpec, voxels: Vec<u32>, min_volume_m3: f64) -> Vec<Vec<u32>> {
    let coords: Vec<[usize; 3]> = voxels.iter().map(|&v| spec.coords(v)).collect();
    let (x0, y0) = (coords.iter().map(|c| c[0]).min().unwrap_or(0), coords.iter().map(|c| c[1]).min().unwrap_or(0));
    let (x1, y1) = (coords.iter().map(|c| c[0]).max().unwrap_or(0), coords.iter().map(|c| c[1]).max().unwrap_or(0));
    let (w, h) = (x1 - x0 + 1, y1 - y0 + 1);
    let (z0, z1) = (coords.iter().map(|c| c[2]).min().unwrap_or(0), coords.iter().map(|c| c[2]).max().unwrap_or(0));
    let mut top = vec![None::<usize>; w * h];
    let mut count = vec![0usize; w * h];
    for c in &coords {
        let i = (c[1] - y0) * w + (c[0] - x0);
        top[i] = Some(top[i].map_or(c[2], |t: usize| t.max(c[2])));
        count[i] += 1;
    }
    let threshold = z0 as f64 + CORE_HEIGHT_FRACTION * (z1 - z0) as f64;
    // 8-connected cores of tall columns.
    let mut core = vec![0usize; w * h]; // 0: none, k: core k
    let mut cores = 0;
    let neighbours = |i: usize| {
        let (x, y) = ((i % w) as i64, (i / w) as i64);
        [(-1i64, -1i64), (0, -1), (1, -1), (-1, 0), (1, 0), (-1, 1), (0, 1), (1, 1)].into_iter().filter_map(
            move |(dx, dy)| {
                let (nx, ny) = (x + dx, y + dy);
                (nx >= 0 && ny >= 0 && nx < w as i64 && ny < h as i64).then(|| ny as usize * w + nx as usize)
            },
        )
    };
    for start in 0..w * h {
        if core[start] != 0 || top[start].is_none_or(|t| (t as f64) < threshold) {
            continue;
        }
        cores += 1;
        core[start] = cores;
        let mut stack = vec![start];
        while let Some(i) = stack.pop() {
            for j in neighbours(i) {
                if core[j] == 0 && top[j].is_some_and(|t| t as f64 >= threshold) {
                    core[j] = cores;
                    stack.push(j);
                }
            }
        }
    }
    if cores < 2 {
        return vec![voxels];
    }
    // Grow the cores over all columns, breadth first, so each column joins its nearest core.
    let mut owner = core.clone();
    let mut frontier: std::collections::VecDeque<usize> = (0..w * h).filter(|&i| owner[i] != 0).collect();
    while let Some(i) = frontier.pop_front() {
        for j in neighbours(i) {
            if owner[j] == 0 && top[j].is_some() {
                owner[j] = owner[i];
                frontier.push_back(j);
            }
        }
    }
    let cell_volume = spec.cell_m.powi(3);
    let mut parts = vec![Vec::new(); cores];
    for (v, c) in voxels.iter().zip(&coords) {
        let k = owner[(c[1] - y0) * w + (c[0] - x0)];
        if k > 0 {
            parts[k - 1].push(*v);
        }
    }
    // Cores too small to be a robot (a bump on one robot) do not split it.
    if parts.iter().filter(|p| p.len() as f64 * cell_volume >= min_volume_m3).count() < 2 {
        return vec![voxels];
    }
    let (mut kept, small): (Vec<Vec<u32>>, Vec<Vec<u32>>) =
        parts.into_iter().partition(|p| p.len() as f64 * cell_volume >= min_volume_m3);
    // Give the voxels of small parts back to the largest part.
    if let Some(largest) = kept.iter_mut().max_by_key(|p| p.len()) {
        for p in small {
            largest.extend(p);
        }
    }
    kept
}

/// One camera's view of the candidates: which candidate each pixel shows (index + 1, 0 for
/// none) and its initial depth.
#[derive(Debug, Clone, PartialEq)]
pub struct CandidateProjection {
    /// Per pixel, 1 + the index of the nearest candidate covering it inside the silhouette.
    pub labels: GrayImage,
    /// Camera-frame depth (m) of that candidate's first voxel along the ray (its centre); 0 elsewhere.
    pub depth: DepthMap,
}

impl CandidateProjection {
    /// The initial mask of candidate `index` (255 inside).
    pub fn mask(&self, index: usize) -> GrayImage {
        let label = (index + 1).min(255) as u8;
        GrayImage::from_fn(self.labels.width(), self.labels.height(), |x, y| {
            Luma([if self.labels.get_pixel(x, y).0[0] == label { 255 } else { 0 }])
        })
    }
}

impl VoxelTables {
    /// Depth initialisation (seed 001): for every silhouette pixel of camera `camera`, the
    /// depth of the first candidate voxel along its ray (a z-buffer over the candidates'
    /// voxels, evaluated exactly per pixel by marching the ray through the labelled grid in
    /// quarter-voxel steps). The nearest candidate owns the pixel, so a robot in front owns
    /// the pixels it hides. Pixels of the silhouette that no candidate explains stay 0.
    pub fn project_candidates(
        &self,
        camera: usize,
        candidates: &[RobotCandidate],
        silhouette: &GrayImage,
    ) -> CandidateProjection {
        self.project_labelled(camera, candidates, &CandidateVolume::new(&self.spec, candidates), silhouette)
    }

    /// [`Self::project_candidates`] with the candidates' label volume built once for all
    /// cameras.
    pub fn project_labelled(
        &self,
        camera: usize,
        candidates: &[RobotCandidate],
        volume: &CandidateVolume,
        silhouette: &GrayImage,
    ) -> CandidateProjection {
        let cam = &self.cameras.cameras()[camera];
        let r = cam.resolution();
        let mut labels = GrayImage::new(r.width, r.height);
        let mut depth = DepthMap::new(r.width, r.height);
        if silhouette.dimensions() != (r.width, r.height) || candidates.is_empty() {
            return CandidateProjection { labels, depth };
        }
        let spec = &self.spec;
        let volume = &volume.labels;
        let origin = cam.centre_in_world();
        let world_from_camera = cam.world_from_camera().rotation;
        let rays = &self.rays[camera];
        for (k, c) in candidates.iter().enumerate().take(254) {
            // Pixels whose rays can meet the candidate: the image rectangle of its box.
            let corners: Vec<Point2<f64>> = (0..8)
                .filter_map(|i| {
                    let p = Point3::new(
                        if i & 1 == 0 { c.bbox_min_m.x } else { c.bbox_max_m.x },
                        if i & 2 == 0 { c.bbox_min_m.y } else { c.bbox_max_m.y },
                        if i & 4 == 0 { c.bbox_min_m.z } else { c.bbox_max_m.z },
                    );
                    cam.project(&p)
                })
                .collect();
            let (x0, x1, y0, y1) = if corners.len() == 8 {
                let clamp = |v: f64, max: u32| v.clamp(0.0, f64::from(max - 1)) as u32;
                (
                    clamp(corners.iter().map(|p| p.x).fold(f64::INFINITY, f64::min).floor() - 2.0, r.width),
                    clamp(corners.iter().map(|p| p.x).fold(f64::NEG_INFINITY, f64::max).ceil() + 2.0, r.width),
                    clamp(corners.iter().map(|p| p.y).fold(f64::INFINITY, f64::min).floor() - 2.0, r.height),
                    clamp(corners.iter().map(|p| p.y).fold(f64::NEG_INFINITY, f64::max).ceil() + 2.0, r.height),
                )
            } else {
                (0, r.width - 1, 0, r.height - 1)
            };
            let label = (k + 1) as u8;
            for y in y0..=y1 {
                for x in x0..=x1 {
                    let i = (y * r.width + x) as usize;
                    if silhouette.as_raw()[i] == 0 || !rays[i][0].is_finite() {
                        continue;
                    }
                    let d =
                        world_from_camera * Vector3::new(f64::from(rays[i][0]), f64::from(rays[i][1]), 1.0).normalize();
                    let Some((t0, t1)) = slab(&origin, &d, &c.bbox_min_m, &c.bbox_max_m) else { continue };
                    if let Some(id) = first_voxel(spec, volume, label, &origin, &d, t0, t1) {
                        // The z-buffer value is the hit voxel's centre depth, as the seed's
                        // "nearest depth of the component's voxels".
                        let z = (cam.camera_from_world() * spec.centre(id)).z as f32;
                        let current = depth.as_raw()[i];
                        if current == 0.0 || z < current {
                            depth.as_mut()[i] = z;
                            labels.as_mut()[i] = label;
                        }
                    }
                }
            }
        }
        CandidateProjection { labels, depth }
    }
}

/// The first voxel labelled `label` along the ray between `t0` and `t1`, by exact grid
/// traversal (Amanatides & Woo 1987): every voxel the ray passes through is visited once, in
/// order, so a ray that only clips a voxel's corner still finds it.
fn first_voxel(
    spec: &GridSpec,
    volume: &[u8],
    label: u8,
    origin: &Point3<f64>,
    d: &Vector3<f64>,
    t0: f64,
    t1: f64,
) -> Option<u32> {
    let dims = spec.dims();
    let start = origin + d * (t0 + 1e-9);
    let q = (start - spec.origin_m) / spec.cell_m;
    let mut cell = [0i64; 3];
    let (mut t_max, mut t_delta, mut step) = ([f64::INFINITY; 3], [f64::INFINITY; 3], [0i64; 3]);
    for a in 0..3 {
        cell[a] = (q[a].floor() as i64).clamp(0, dims[a] as i64 - 1);
        if d[a] > 0.0 {
            step[a] = 1;
            t_delta[a] = spec.cell_m / d[a];
            t_max[a] = t0 + ((cell[a] + 1) as f64 - q[a]) * t_delta[a];
        } else if d[a] < 0.0 {
            step[a] = -1;
            t_delta[a] = -spec.cell_m / d[a];
            t_max[a] = t0 + (q[a] - cell[a] as f64) * t_delta[a];
        }
    }
    loop {
        let id = spec.id(cell.map(|c| c as usize));
        if volume[id as usize] == label {
            return Some(id);
        }
        let a = if t_max[0] < t_max[1] {
            if t_max[0] < t_max[2] { 0 } else { 2 }
        } else if t_max[1] < t_max[2] {
            1
        } else {
            2
        };
        if t_max[a] > t1 {
            return None;
        }
        cell[a] += step[a];
        if cell[a] < 0 || cell[a] >= dims[a] as i64 {
            return None;
        }
        t_max[a] += t_delta[a];
    }
}

/// Dense labels (1 + candidate index, 0 for none) of every voxel of the grid: what the depth
/// initialisation's rays walk through.
#[derive(Debug, Clone, Default)]
pub struct CandidateVolume {
    labels: Vec<u8>,
    /// The voxels labelled now, so that relabelling clears them and not the whole grid.
    labelled: Vec<u32>,
}

impl CandidateVolume {
    /// Labels the voxels of up to 254 candidates.
    pub fn new(spec: &GridSpec, candidates: &[RobotCandidate]) -> Self {
        let mut volume = Self::default();
        volume.relabel(spec, candidates);
        volume
    }

    /// Labels the voxels of new candidates, reusing the grid-sized buffer: clearing the
    /// previous candidates' voxels costs what they hold, not a 4 MB fill per frame-set.
    pub fn relabel(&mut self, spec: &GridSpec, candidates: &[RobotCandidate]) {
        if self.labels.len() == spec.voxel_count() {
            for &v in &self.labelled {
                self.labels[v as usize] = 0;
            }
        } else {
            self.labels = vec![0u8; spec.voxel_count()];
        }
        self.labelled.clear();
        for (k, c) in candidates.iter().enumerate().take(254) {
            for &v in &c.voxels {
                if let Some(label) = self.labels.get_mut(v as usize) {
                    *label = (k + 1) as u8;
                    self.labelled.push(v);
                }
            }
        }
    }
}

/// Entry and exit distances of a ray through an axis-aligned box.
fn slab(origin: &Point3<f64>, d: &Vector3<f64>, lo: &Point3<f64>, hi: &Point3<f64>) -> Option<(f64, f64)> {
    let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
    for a in 0..3 {
        if d[a].abs() < 1e-12 {
            if origin[a] < lo[a] || origin[a] > hi[a] {
                return None;
            }
            continue;
        }
        let (u, v) = ((lo[a] - origin[a]) / d[a], (hi[a] - origin[a]) / d[a]);
        t0 = t0.max(u.min(v));
        t1 = t1.min(u.max(v));
    }
    (t0 <= t1).then_some((t0, t1))
}

#[cfg(test)]
mod tests {
    use super::*;
    use ispace_core::{Distortion, Intrinsics, Resolution, look_at};

    fn ring(n: usize) -> CameraArray {
        CameraArray::new((0..n).map(|i| {
            let a = std::f64::consts::FRAC_PI_4 + std::f64::consts::TAU * i as f64 / n as f64;
            let eye =
                Point3::new(2.9 * a.cos() * std::f64::consts::SQRT_2, 2.9 * a.sin() * std::f64::consts::SQRT_2, 2.8);
            let pose = look_at(&eye, &Point3::new(0.0, 0.0, 0.2), &Vector3::z()).unwrap();
            let camera = Camera::new(
                Intrinsics { fu: 220.0, fv: 220.0, cu: 159.5, cv: 119.5 },
                Distortion { k1: -0.05, ..Distortion::none() },
                Resolution { width: 320, height: 240 },
                pose,
            )
            .unwrap();
            (format!("cam{i}"), camera)
        }))
        .unwrap()
    }

    fn inside(p: &Point3<f64>, lo: &Point3<f64>, hi: &Point3<f64>) -> bool {
        (0..3).all(|a| p[a] >= lo[a] && p[a] <= hi[a])
    }

    /// Silhouettes of an analytic box, drawn by testing each pixel's ray against it.
    fn box_silhouettes(cameras: &CameraArray, lo: Point3<f64>, hi: Point3<f64>) -> Vec<GrayImage> {
        cameras
            .cameras()
            .iter()
            .map(|c| {
                let r = c.resolution();
                GrayImage::from_fn(r.width, r.height, |x, y| {
                    let (o, d) = c.ray_in_world(&Point2::new(f64::from(x), f64::from(y))).unwrap();
                    // Slab test.
                    let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
                    for a in 0..3 {
                        let (u, v) = ((lo[a] - o[a]) / d[a], (hi[a] - o[a]) / d[a]);
                        t0 = t0.max(u.min(v));
                        t1 = t1.min(u.max(v));
                    }
                    Luma([if t0 <= t1 { 255 } else { 0 }])
                })
            })
            .collect()
    }

    /// Four ring cameras and their tables over a 2 x 2 x 0.6 m grid.
    fn ring_tables(params: HullParams) -> (CameraArray, GridSpec, VoxelTables) {
        let cameras = ring(4);
        let spec = GridSpec::from_bounds(Point3::new(-1.0, -1.0, 0.0), Point3::new(1.0, 1.0, 0.6), params.cell_m);
        let tables = VoxelTables::new(&cameras, spec.clone(), params);
        (cameras, spec, tables)
    }

    /// Silhouettes of two analytic boxes (each given by its low and high corners).
    fn two_box_silhouettes(cameras: &CameraArray, a: [Point3<f64>; 2], b: [Point3<f64>; 2]) -> Vec<GrayImage> {
        let mut masks = box_silhouettes(cameras, a[0], a[1]);
        for (m, other) in masks.iter_mut().zip(box_silhouettes(cameras, b[0], b[1])) {
            for (x, y) in m.as_mut().iter_mut().zip(other.as_raw()) {
                *x = (*x).max(*y);
            }
        }
        masks
    }

    #[test]
    fn block_major_ids_round_trip() {
        let spec = GridSpec::from_bounds(Point3::new(-1.0, -1.0, 0.0), Point3::new(1.0, 0.5, 0.3), 0.05);
        assert_eq!(spec.dims(), [40, 32, 8]);
        for id in (0..spec.voxel_count() as u32).step_by(97) {
            assert_eq!(spec.id(spec.coords(id)), id);
        }
    }

    #[test]
    fn voxel_pixels_projected_on_first_use_are_the_voxel_centres_images() {
        // Blocks are projected lazily (stepping voxel centres in the camera frame), and only
        // those in a camera's view: every voxel's pixel equals the direct projection of its
        // centre, rounded, or none where the centre falls off the image; asking twice
        // (cached) gives the same answer. Besides the ring: a strongly distorted lens, a
        // fisheye, and a camera inside the grid with half of it behind.
        let params = HullParams::default();
        let spec = GridSpec::from_bounds(Point3::new(-2.5, -2.5, 0.0), Point3::new(2.5, 2.5, 1.0), params.cell_m);
        let resolution = Resolution { width: 320, height: 240 };
        let mut mixed: Vec<(String, Camera)> =
            ring(4).ids().iter().cloned().zip(ring(4).cameras().iter().cloned()).collect();
        let intrinsics = Intrinsics { fu: 200.0, fv: 200.0, cu: 159.5, cv: 119.5 };
        for (i, (eye, target, distortion)) in [
            (Point3::new(0.0, -3.5, 2.5), Point3::new(0.3, 0.0, 0.0), Distortion { k1: -0.3, ..Distortion::none() }),
            (Point3::new(3.0, 3.0, 2.0), Point3::new(0.0, 0.0, 0.0), Distortion::equidistant(0.01, 0.0, 0.0, 0.0)),
            (Point3::new(0.0, 0.0, 0.5), Point3::new(2.0, 0.5, 0.3), Distortion::none()),
        ]
        .into_iter()
        .enumerate()
        {
            let pose = look_at(&eye, &target, &Vector3::z()).unwrap();
            mixed.push((format!("extra{i}"), Camera::new(intrinsics, distortion, resolution, pose).unwrap()));
        }
        for cameras in [ring(4), CameraArray::new(mixed).unwrap()] {
            let tables = VoxelTables::new(&cameras, spec.clone(), params.clone());
            assert_eq!(
                tables.memory_bytes(),
                tables.rays.iter().map(|r| r.len() * 8).sum::<usize>()
                    + tables.rects.iter().chain(&tables.super_rects).map(|r| r.len() * 8).sum::<usize>(),
                "nothing projected yet"
            );
            let columns = carved_columns(&cameras, &spec, &params);
            let (mut seen, mut unseen, mut left_out) = (0, 0, 0);
            let width = resolution.width;
            for id in (0..spec.voxel_count() as u32).step_by(37) {
                let [x, y, _] = spec.coords(id);
                let carved = columns[(y / BLOCK) * spec.blocks[0] + x / BLOCK];
                for (c, camera) in cameras.cameras().iter().enumerate() {
                    let direct = camera.project(&spec.centre(id)).filter(|px| camera.contains(px));
                    let cached = tables.voxel_pixel(c, id);
                    assert_eq!(tables.voxel_pixel(c, id), cached);
                    match (direct, cached) {
                        (_, None) if !carved => left_out += 1,
                        (Some(px), Some(pixel)) => {
                            let (u, v) = (f64::from(pixel % width), f64::from(pixel / width));
                            // Rounding may differ only where the centre's image lies on a
                            // pixel boundary (the stepped centre is off by rounding error).
                            let on_boundary = |t: f64| (t.fract() - 0.5).abs() < 1e-6;
                            let du = (u - px.x.round()).abs();
                            let dv = (v - px.y.round()).abs();
                            assert!(
                                (du == 0.0 || (du == 1.0 && on_boundary(px.x)))
                                    && (dv == 0.0 || (dv == 1.0 && on_boundary(px.y))),
                                "voxel {id}, camera {c}: ({u}, {v}) for {px}"
                            );
                            seen += 1;
                        }
                        (None, None) => unseen += 1,
                        _ => panic!("voxel {id}, camera {c}: {direct:?} directly, {cached:?} from the table"),
                    }
                }
            }
            assert!(seen > 1000 && unseen > 100, "{seen} seen, {unseen} unseen, {left_out} left out");
        }
    }

    #[test]
    fn block_and_super_block_culling_changes_no_voxel() {
        // The carving tests super-blocks, then blocks, then voxels; the culling must only
        // save work. Reference: every voxel of the grid through the per-voxel rule alone,
        // with the tolerated miss and its band, on two boxes and with one camera absent.
        let params = HullParams { cell_m: 0.02, ..HullParams::default() };
        let (cameras, spec, tables) = ring_tables(params.clone());
        let masks = two_box_silhouettes(
            &cameras,
            [Point3::new(-0.7, -0.6, 0.0), Point3::new(-0.3, -0.3, 0.3)],
            [Point3::new(0.2, 0.3, 0.0), Point3::new(0.6, 0.6, 0.25)],
        );
        for absent in [None, Some(2)] {
            let given: Vec<Option<&GrayImage>> =
                masks.iter().enumerate().map(|(c, m)| (Some(c) != absent).then_some(m)).collect();
            let present = given.iter().filter(|m| m.is_some()).count();
            let needed = params.min_views.min(present).max(2);
            let band = i64::from(params.miss_band_px);
            let reference: Vec<u32> = (0..spec.voxel_count() as u32)
                .filter(|&v| {
                    let (mut views, mut misses) = (0, 0);
                    for (c, mask) in given.iter().enumerate() {
                        let (Some(mask), Some(pixel)) = (mask, tables.voxel_pixel(c, v)) else { continue };
                        views += 1;
                        if mask.as_raw()[pixel as usize] == 0 {
                            if !near_foreground(mask, pixel, band) {
                                return false;
                            }
                            misses += 1;
                        }
                    }
                    views >= needed && misses <= params.allowed_misses(views)
                })
                .collect();
            let carved = tables.carve(&given);
            assert!(reference.len() > 1000, "{} voxels", reference.len());
            assert!(
                carved.occupied() == &reference[..],
                "camera {absent:?} absent: {} voxels carved, {} by the per-voxel rule",
                carved.occupied().len(),
                reference.len()
            );
        }
    }

    #[test]
    fn relabelling_a_candidate_volume_equals_labelling_afresh() {
        let (cameras, spec, tables) =
            ring_tables(HullParams { cell_m: 0.02, miss_band_px: 0, ..HullParams::default() });
        let masks = two_box_silhouettes(
            &cameras,
            [Point3::new(-0.7, -0.7, 0.0), Point3::new(-0.4, -0.4, 0.3)],
            [Point3::new(0.3, 0.3, 0.0), Point3::new(0.6, 0.6, 0.3)],
        );
        let candidates = tables.carve(&masks.iter().map(Some).collect::<Vec<_>>()).components(0.004);
        assert_eq!(candidates.len(), 2);
        let mut volume = CandidateVolume::new(&spec, &candidates);
        assert_eq!(
            volume.labels.iter().filter(|l| **l != 0).count(),
            candidates.iter().map(|c| c.voxels.len()).sum::<usize>()
        );
        volume.relabel(&spec, &candidates[1..]);
        assert_eq!(volume.labels, CandidateVolume::new(&spec, &candidates[1..]).labels);
        volume.relabel(&spec, &[]);
        assert!(volume.labels.iter().all(|l| *l == 0));
    }

    #[test]
    fn carving_an_analytic_box_contains_it_and_stays_close() {
        // The strict hull (no tolerated miss): this checks the geometry, not the tolerance.
        let (cameras, spec, tables) =
            ring_tables(HullParams { cell_m: 0.02, miss_band_px: 0, ..HullParams::default() });
        let (lo, hi) = (Point3::new(0.1, -0.3, 0.0), Point3::new(0.55, 0.05, 0.3));
        let masks = box_silhouettes(&cameras, lo, hi);
        let grid = tables.carve(&masks.iter().map(Some).collect::<Vec<_>>());
        let components = grid.components(0.004);
        assert_eq!(components.len(), 1);
        let c = &components[0];
        // Every voxel whose centre is inside the box survives (the hull contains the object);
        // centres within a pixel footprint (here one cell) of a face may round to a pixel
        // just outside the sampled silhouette.
        let dims = spec.dims();
        let margin = Vector3::repeat(0.02);
        let mut inside_count = 0;
        for id in 0..spec.voxel_count() as u32 {
            let p = spec.centre(id);
            if inside(&p, &(lo + margin), &(hi - margin)) {
                inside_count += 1;
                assert!(grid.occupied().contains(&id), "voxel {:?} of the box carved away", spec.coords(id));
            }
        }
        assert!(inside_count > 0 && dims[2] > 0);
        let true_volume = (hi - lo).iter().product::<f64>();
        assert!(
            c.volume_m3 >= 0.9 * true_volume && c.volume_m3 < 2.0 * true_volume,
            "volume {} vs {true_volume}",
            c.volume_m3
        );
        let centre = nalgebra::center(&lo, &hi);
        assert!((c.centroid_m.xy() - centre.xy()).norm() < 0.015, "centroid {} vs {centre}", c.centroid_m);
        // Depth initialisation: inside the box's silhouette, near its true surface.
        let projection = tables.project_candidates(0, &components, &masks[0]);
        let covered = projection.labels.as_raw().iter().filter(|l| **l == 1).count();
        let silhouette = masks[0].as_raw().iter().filter(|m| **m != 0).count();
        assert!(covered as f64 >= 0.95 * silhouette as f64, "{covered} of {silhouette} pixels labelled");
        // Each depth is that of the first hull voxel along the pixel's ray, found here
        // independently with a 0.2 mm step; and the hull contains the box, so no depth lies
        // behind the box's surface by more than a voxel. (Four diagonal views of an
        // axis-aligned box carve a diamond of twice its footprint, so the depth may well lie
        // in front of the box by several centimetres.)
        let camera = &cameras.cameras()[0];
        let axis = camera.world_from_camera().rotation * Vector3::z();
        let occupied: std::collections::HashSet<u32> = c.voxels.iter().copied().collect();
        let (mut agree, mut total) = (0, 0);
        for (i, d) in projection.depth.as_raw().iter().enumerate().filter(|(_, d)| **d > 0.0) {
            let pixel = Point2::new((i % 320) as f64, (i / 320) as f64);
            let (o, dir) = camera.ray_in_world(&pixel).unwrap();
            let first = (0..40_000).map(|k| o + dir.into_inner() * (2.0 + 0.0002 * k as f64)).find_map(|p| {
                let q = (p - spec.origin_m) / spec.cell_m;
                let g = [q.x.floor(), q.y.floor(), q.z.floor()];
                let inside = g.iter().zip(dims).all(|(v, n)| *v >= 0.0 && (*v as usize) < n);
                inside.then(|| spec.id(g.map(|v| v as usize))).filter(|id| occupied.contains(id))
            });
            total += 1;
            if let Some(id) = first {
                let expected = (camera.camera_from_world() * spec.centre(id)).z;
                agree += usize::from((f64::from(*d) - expected).abs() < 1e-4);
            }
            if let Some((t0, _)) = slab(&o, &dir, &lo, &hi) {
                assert!(f64::from(*d) - t0 * dir.dot(&axis) < 0.02 * 3f64.sqrt(), "a depth behind the box surface");
            }
        }
        assert!(agree as f64 >= 0.99 * total as f64, "{agree} of {total} depths are the first voxel on the ray");
    }

    #[test]
    fn empty_space_and_a_missing_camera() {
        let (cameras, _, tables) = ring_tables(HullParams::default());
        let empty: Vec<GrayImage> = (0..4).map(|_| GrayImage::new(320, 240)).collect();
        assert!(tables.carve(&empty.iter().map(Some).collect::<Vec<_>>()).occupied().is_empty());
        // With three cameras present no miss is tolerated, and the box is still found.
        let masks = box_silhouettes(&cameras, Point3::new(-0.2, -0.2, 0.0), Point3::new(0.2, 0.2, 0.3));
        let three: Vec<Option<&GrayImage>> = vec![Some(&masks[0]), None, Some(&masks[2]), Some(&masks[3])];
        assert_eq!(tables.carve(&three).components(0.004).len(), 1);
    }

    #[test]
    fn pair_observability_is_the_weakest_horizontal_constraint() {
        // Brute force: the smallest, over horizontal unit displacements, of the squared
        // components perpendicular to the two rays (what their silhouettes see move).
        let brute = |u: &Vector3<f64>, v: &Vector3<f64>| {
            (0..3600)
                .map(|k| {
                    let a = k as f64 * std::f64::consts::PI / 3600.0;
                    let delta = Vector3::new(a.cos(), a.sin(), 0.0);
                    [u, v].iter().map(|w| (delta - w.normalize() * delta.dot(&w.normalize())).norm_squared()).sum()
                })
                .fold(f64::INFINITY, f64::min)
        };
        let directions = [
            Vector3::new(3.0, 0.0, 2.8),
            Vector3::new(-1.0, 2.5, 2.8),
            Vector3::new(0.0, 0.0, 3.0),
            Vector3::new(6.0, 1.0, 0.5),
            Vector3::new(-6.0, -1.0, 1.0),
            Vector3::new(0.2, -4.0, 2.0),
        ];
        for u in &directions {
            for v in &directions {
                let (closed, brute) = (pair_observability(u, v), brute(u, v));
                assert!((closed - brute).abs() < 1e-5, "{u:?} {v:?}: {closed} against {brute}");
            }
        }
        // Two level rays alpha apart: 1 - |cos alpha| (2 sin²(alpha/2) up to a right angle);
        // 60 degrees is the threshold.
        for alpha in [0.3f64, 1.0, std::f64::consts::FRAC_PI_3, 2.0] {
            let (u, v) = (Vector3::new(1.0, 0.0, 0.0), Vector3::new(alpha.cos(), alpha.sin(), 0.0));
            assert!((pair_observability(&u, &v) - (1.0 - alpha.cos().abs())).abs() < 1e-12);
        }
        let sixty = Vector3::new(0.5, 0.75f64.sqrt(), 0.0);
        assert!((pair_observability(&Vector3::x(), &sixty) - MIN_PAIR_OBSERVABILITY).abs() < 1e-12);
        let level = Vector3::new(1.0, 0.0, 0.0);
        assert!(pair_observability(&level, &(level * 3.0)) < 1e-12, "one line through the point");
        let above = Vector3::new(0.0, 0.0, 2.0);
        assert!((pair_observability(&above, &above) - 2.0).abs() < 1e-12, "straight above pins both axes");
    }

    /// `n` cameras on a ring of `radius_m` at 2.8 m, looking at the middle, 72 degrees wide.
    fn ring_of(n: usize, radius_m: f64) -> CameraArray {
        CameraArray::new((0..n).map(|i| {
            let a = std::f64::consts::FRAC_PI_4 + std::f64::consts::TAU * i as f64 / n as f64;
            let eye = Point3::new(radius_m * a.cos(), radius_m * a.sin(), 2.8);
            let pose = look_at(&eye, &Point3::new(0.0, 0.0, 0.2), &Vector3::z()).unwrap();
            let camera = Camera::new(
                Intrinsics { fu: 220.0, fv: 220.0, cu: 159.5, cv: 119.5 },
                Distortion::none(),
                Resolution { width: 320, height: 240 },
                pose,
            )
            .unwrap();
            (format!("cam{i}"), camera)
        }))
        .unwrap()
    }

    #[test]
    fn the_grid_leaves_out_floor_that_cameras_see_from_one_side_only() {
        // Sixteen cameras on a ring of 2.9 m see the floor far beyond the ring, three or more
        // of them at once, all from the far side: not in the grid. Inside the ring every
        // point the four-camera ring's grid held is still in.
        let params = HullParams::default();
        let (four, sixteen) = (ring_of(4, 2.9), ring_of(16, 2.9));
        let small = GridSpec::covering(&four, &params).unwrap();
        let large = GridSpec::covering(&sixteen, &params).unwrap();
        let extent = |s: &GridSpec| {
            let d = s.dims();
            (s.origin_m.xy(), s.origin_m.xy() + Vector3::new(d[0] as f64, d[1] as f64, 0.0).xy() * s.cell_m)
        };
        let ((lo4, hi4), (lo16, hi16)) = (extent(&small), extent(&large));
        assert!(lo16.x <= lo4.x + 1e-9 && lo16.y <= lo4.y + 1e-9 && hi16.x >= hi4.x - 1e-9 && hi16.y >= hi4.y - 1e-9);
        let centres: Vec<Point3<f64>> = sixteen.cameras().iter().map(Camera::centre_in_world).collect();
        let mut views = Vec::new();
        let far = Point2::new(0.0, 6.5);
        let seen_by = sixteen
            .cameras()
            .iter()
            .filter(|c| c.project(&Point3::new(far.x, far.y, 0.0)).is_some_and(|px| c.contains(&px)))
            .count();
        assert!(seen_by >= 3, "{seen_by} cameras see the far floor");
        assert_eq!(floor_coverage(&sixteen, &centres, far, 3, &mut views), FloorCoverage::Seen);
        assert!(hi16.y < far.y, "the grid reaches {hi16} m");
        // The carved columns leave out what of the grid's box no pair pins down.
        let columns = carved_columns(&sixteen, &large, &params);
        let carved = columns.iter().filter(|c| **c).count();
        assert!(carved < columns.len() && carved > columns.len() / 4, "{carved} of {} columns", columns.len());
    }

    #[test]
    fn coverage_grid_spans_the_commonly_seen_floor() {
        let cameras = ring(4);
        let spec = GridSpec::covering(&cameras, &HullParams::default()).unwrap();
        assert!(spec.origin_m.x < -1.0 && spec.origin_m.y < -1.0);
        let dims = spec.dims();
        assert!(spec.origin_m.x + dims[0] as f64 * spec.cell_m > 1.0);
        assert!((dims[2] as f64 * spec.cell_m - 1.0).abs() < 0.08 + 1e-9);
    }
}
