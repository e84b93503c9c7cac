//! Trajectories as the evaluation tools read them (design README): TUM (`t tx ty tz qx qy
//! qz qw`, `t` in seconds, one file per robot, as `evo` and the TUM RGB-D benchmark tools
//! take it) and CSV (one row per robot and frame-set, with a header), and both read back.

use crate::json::{PoseJson, RobotJson, TrajectoryJson};
use std::collections::BTreeSet;

/// The CSV header, one row per robot and frame-set.
pub const TRAJECTORY_CSV_HEADER: &str = "timestamp_ns,robot,p_x,p_y,p_z,q_x,q_y,q_z,q_w,yaw,v_x,v_y,v_z,w_x,w_y,w_z,\
sigma_x,sigma_y,sigma_z,yaw_sigma,heading_resolved,frame_id";

/// Why a trajectory file does not read.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrajectoryFileError {
    /// A line that is not what the format says.
    #[error("line {line}: {reason}")]
    Line {
        /// 1-based.
        line: usize,
        /// What is wrong.
        reason: String,
    },
    /// A CSV without the header this module writes.
    #[error("not an ispace trajectory CSV: the header is not {TRAJECTORY_CSV_HEADER:?}")]
    Header,
}

/// The robot ids in a trajectory, ascending.
pub fn robot_ids(trajectory: &TrajectoryJson) -> Vec<u32> {
    let ids: BTreeSet<u32> = trajectory.frames.iter().flat_map(|f| f.robots.iter().map(|r| r.id)).collect();
    ids.into_iter().collect()
}

/// Robot `id`'s poses in TUM format: `timestamp tx ty tz qx qy qz qw` per frame-set it is in,
/// the time in seconds with nanosecond digits, a comment line first.
pub fn tum(trajectory: &TrajectoryJson, id: u32) -> String {
    let mut out = format!("# ispace robot {id}: timestamp[s] tx ty tz[m] qx qy qz qw (frame world)\n");
    for frame in &trajectory.frames {
        for r in frame.robots.iter().filter(|r| r.id == id) {
            let [x, y, z] = r.position;
            let [qx, qy, qz, qw] = r.pose.orientation;
            out.push_str(&format!(
                "{}.{:09} {x} {y} {z} {qx} {qy} {qz} {qw}\n",
                frame.timestamp_ns / 1_000_000_000,
                frame.timestamp_ns % 1_000_000_000
            ));
        }
    }
    out
}

/// A TUM file's poses: `(timestamp_ns, [tx, ty, tz, qx, qy, qz, qw])`; `#` lines and blank
/// lines skipped, fields separated by spaces, tabs or commas.
pub fn parse_tum(text: &str) -> Result<Vec<(u64, [f64; 7])>, TrajectoryFileError> {
    let mut out = Vec::new();
    for (k, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let bad = |reason: String| TrajectoryFileError::Line { line: k + 1, reason };
        let fields: Vec<&str> = line.split(|c: char| c.is_whitespace() || c == ',').filter(|f| !f.is_empty()).collect();
        if fields.len() != 8 {
            return Err(bad(format!("{} fields, not 8 (timestamp tx ty tz qx qy qz qw)", fields.len())));
        }
        let timestamp_ns = seconds_to_ns(fields[0]).ok_or_else(|| bad(format!("timestamp {:?}", fields[0])))?;
        let mut pose = [0.0; 7];
        for (value, field) in pose.iter_mut().zip(&fields[1..]) {
            *value = field.parse::<f64>().ok().filter(|v| v.is_finite()).ok_or_else(|| bad(format!("{field:?}")))?;
        }
        out.push((timestamp_ns, pose));
    }
    Ok(out)
}

/// Seconds with up to nine decimals as nanoseconds, exactly (no float rounding).
fn seconds_to_ns(text: &str) -> Option<u64> {
    let (whole, fraction) = text.split_once('.').unwrap_or((text, ""));
    if fraction.len() > 9 || !whole.bytes().all(|b| b.is_ascii_digit()) || !fraction.bytes().all(|b| b.is_ascii_digit())
    {
        return None;
    }
    let whole: u64 = if whole.is_empty() { 0 } else { whole.parse().ok()? };
    let fraction: u64 = if fraction.is_empty() { 0 } else { format!("{fraction:0<9}").parse().ok()? };
    whole.checked_mul(1_000_000_000)?.checked_add(fraction)
}

/// The trajectory as CSV: [`TRAJECTORY_CSV_HEADER`], then one row per robot and frame-set.
pub fn trajectory_csv(trajectory: &TrajectoryJson) -> String {
    let mut out = format!("{TRAJECTORY_CSV_HEADER}\n");
    for frame in &trajectory.frames {
        for r in &frame.robots {
            let c = &r.pose.position_covariance;
            let values: Vec<String> = r
                .position
                .iter()
                .chain(&r.pose.orientation)
                .chain([&r.pose.yaw])
                .chain(&r.velocity)
                .chain(&r.angular_velocity)
                .chain(&[c[0].sqrt(), c[4].sqrt(), c[8].sqrt(), r.pose.yaw_sigma])
                .map(f64::to_string)
                .collect();
            out.push_str(&format!(
                "{},{},{},{},{}\n",
                frame.timestamp_ns,
                r.id,
                values.join(","),
                r.pose.heading_resolved,
                r.pose.frame_id
            ));
        }
    }
    out
}

/// A CSV of [`trajectory_csv`] read back. (The position covariance comes back diagonal, as
/// the tracker's is.)
pub fn parse_trajectory_csv(text: &str) -> Result<TrajectoryJson, TrajectoryFileError> {
    let mut lines = text.lines().enumerate();
    if lines.next().map(|(_, l)| l.trim()) != Some(TRAJECTORY_CSV_HEADER) {
        return Err(TrajectoryFileError::Header);
    }
    let mut trajectory = TrajectoryJson::default();
    for (k, line) in lines {
        if line.trim().is_empty() {
            continue;
        }
        let bad = |reason: String| TrajectoryFileError::Line { line: k + 1, reason };
        let fields: Vec<&str> = line.trim().split(',').collect();
        if fields.len() != 22 {
            return Err(bad(format!("{} fields, not 22", fields.len())));
        }
        let timestamp_ns: u64 = fields[0].parse().map_err(|_| bad(format!("timestamp_ns {:?}", fields[0])))?;
        let id: u32 = fields[1].parse().map_err(|_| bad(format!("robot {:?}", fields[1])))?;
        let mut v = [0.0; 18];
        for (value, field) in v.iter_mut().zip(&fields[2..20]) {
            *value = field.parse().map_err(|_| bad(format!("{field:?}")))?;
        }
        let heading_resolved: bool =
            fields[20].parse().map_err(|_| bad(format!("heading_resolved {:?}", fields[20])))?;
        let (sx, sy, sz) = (v[14], v[15], v[16]);
        let robot = RobotJson {
            id,
            position: [v[0], v[1], v[2]],
            velocity: [v[8], v[9], v[10]],
            angular_velocity: [v[11], v[12], v[13]],
            pose: PoseJson {
                frame_id: fields[21].to_owned(),
                yaw: v[7],
                orientation: [v[3], v[4], v[5], v[6]],
                position_covariance: [sx * sx, 0.0, 0.0, 0.0, sy * sy, 0.0, 0.0, 0.0, sz * sz],
                yaw_sigma: v[17],
                heading_resolved,
            },
        };
        match trajectory.frames.last_mut() {
            Some(frame) if frame.timestamp_ns == timestamp_ns => frame.robots.push(robot),
            _ => trajectory.frames.push(crate::json::TrajectoryFrameJson {
                timestamp_ns,
                robots: vec![robot],
                others: Vec::new(),
            }),
        }
    }
    Ok(trajectory)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::json::TrajectoryFrameJson;
    use proptest::prelude::*;

    fn robot(id: u32, x: f64, yaw: f64) -> RobotJson {
        RobotJson {
            id,
            position: [x, -0.25, 0.15],
            velocity: [0.3, 0.0, 0.0],
            angular_velocity: [0.0, 0.0, 0.5],
            pose: PoseJson::planar(yaw, 0.03, [0.004, 0.005, 0.006], id == 1),
        }
    }

    fn trajectory() -> TrajectoryJson {
        TrajectoryJson {
            frames: vec![
                TrajectoryFrameJson { timestamp_ns: 1_066_666_667, robots: vec![robot(1, 0.1, 0.2)], others: vec![] },
                TrajectoryFrameJson {
                    timestamp_ns: 1_133_333_333,
                    robots: vec![robot(1, 0.12, 0.25), robot(2, -1.0, 3.5)],
                    others: vec![],
                },
            ],
        }
    }

    #[test]
    fn tum_files_have_one_robot_each_and_read_back_exactly() {
        let t = trajectory();
        assert_eq!(robot_ids(&t), vec![1, 2]);
        let one = tum(&t, 1);
        assert!(one.lines().nth(1).unwrap().starts_with("1.066666667 0.1 -0.25 0.15 0 0 "), "{one}");
        let poses = parse_tum(&one).unwrap();
        assert_eq!(poses.len(), 2);
        assert_eq!(poses[1].0, 1_133_333_333);
        let r = &t.frames[1].robots[0];
        let [qx, qy, qz, qw] = r.pose.orientation;
        assert_eq!(poses[1].1, [r.position[0], r.position[1], r.position[2], qx, qy, qz, qw]);
        assert_eq!(parse_tum(&tum(&t, 2)).unwrap().len(), 1);
        assert!(parse_tum("1.0 2 3").unwrap_err().to_string().contains("line 1: 3 fields"));
        assert!(parse_tum("x 0 0 0 0 0 0 1").is_err());
        assert!(parse_tum("1.0 NaN 0 0 0 0 0 1").is_err());
        assert!(parse_tum("1.0000000001 0 0 0 0 0 0 1").is_err(), "more than nanosecond digits");
    }

    #[test]
    fn csv_round_trips_the_trajectory() {
        let t = trajectory();
        let text = trajectory_csv(&t);
        assert_eq!(text.lines().count(), 4);
        assert_eq!(parse_trajectory_csv(&text).unwrap(), t);
        assert_eq!(parse_trajectory_csv("a,b\n").unwrap_err(), TrajectoryFileError::Header);
        let cut = format!("{TRAJECTORY_CSV_HEADER}\n1,2,3\n");
        assert!(parse_trajectory_csv(&cut).unwrap_err().to_string().contains("line 2"));
    }

    proptest! {
        /// Any nanosecond timestamp survives TUM's seconds.
        #[test]
        fn tum_timestamps_are_exact(ns in 0u64..u64::MAX / 2, x in -100.0f64..100.0) {
            let t = TrajectoryJson {
                frames: vec![TrajectoryFrameJson { timestamp_ns: ns, robots: vec![robot(7, x, 1.0)], others: vec![] }],
            };
            let poses = parse_tum(&tum(&t, 7)).unwrap();
            prop_assert_eq!(poses[0].0, ns);
            prop_assert_eq!(poses[0].1[0], x);
        }

        /// Arbitrary text is an error or poses, never a panic.
        #[test]
        fn arbitrary_text_never_panics(text in "\\PC{0,200}") {
            let _ = parse_tum(&text);
            let _ = parse_trajectory_csv(&text);
        }
    }
}
