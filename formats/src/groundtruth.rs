//! `groundtruth/data.csv`: the true state of every robot per frame.

use crate::SequenceError;
pub use ispace_core::GroundTruthRow;
use std::io::Write as _;
use std::path::Path;

/// The header line, exactly as the design README fixes it.
pub const GROUND_TRUTH_HEADER: &str = "#timestamp [ns],robot,p_x [m],p_y [m],p_z [m],yaw [rad],\
v_x [m s^-1],v_y [m s^-1],v_z [m s^-1],w_x [rad s^-1],w_y [rad s^-1],w_z [rad s^-1]";

/// Reads a ground-truth file; rows must have 12 finite fields.
pub fn read_ground_truth(path: &Path) -> Result<Vec<GroundTruthRow>, SequenceError> {
    let text = std::fs::read_to_string(path).map_err(SequenceError::io(path))?;
    parse_ground_truth(&text, path)
}

/// Parses the text of a ground-truth file; `path` only names the file in errors.
pub fn parse_ground_truth(text: &str, path: &Path) -> Result<Vec<GroundTruthRow>, SequenceError> {
    let mut rows = Vec::new();
    for (row, record) in csv_records(text) {
        let bad = |problem: String| SequenceError::BadRow { path: path.to_owned(), row, problem };
        if record.len() != 12 {
            return Err(bad(format!("expected 12 fields, found {}", record.len())));
        }
        let timestamp_ns = record[0].parse::<u64>().map_err(|e| bad(format!("timestamp {:?}: {e}", &record[0])))?;
        let robot = record[1].parse::<u32>().map_err(|e| bad(format!("robot id {:?}: {e}", &record[1])))?;
        let mut values = [0.0f64; 10];
        for (i, value) in values.iter_mut().enumerate() {
            let field = &record[i + 2];
            *value = field.parse::<f64>().map_err(|e| bad(format!("field {} {field:?}: {e}", i + 3)))?;
            if !value.is_finite() {
                return Err(bad(format!("field {} is not finite ({field})", i + 3)));
            }
        }
        rows.push(GroundTruthRow {
            timestamp_ns,
            robot,
            position_m: [values[0], values[1], values[2]],
            yaw_rad: values[3],
            velocity_m_s: [values[4], values[5], values[6]],
            angular_velocity_rad_s: [values[7], values[8], values[9]],
        });
    }
    Ok(rows)
}

/// Writes a ground-truth file; numbers in shortest round-trip form, so reading it back gives
/// the same values bit for bit.
pub fn write_ground_truth(path: &Path, rows: &[GroundTruthRow]) -> Result<(), SequenceError> {
    let mut file = std::fs::File::create(path).map_err(SequenceError::io(path))?;
    file.write_all(format_ground_truth(rows).as_bytes()).map_err(SequenceError::io(path))
}

/// The text of a ground-truth file.
pub fn format_ground_truth(rows: &[GroundTruthRow]) -> String {
    let mut text = String::with_capacity(64 + rows.len() * 160);
    text.push_str(GROUND_TRUTH_HEADER);
    text.push('\n');
    for r in rows {
        let values = r.position_m.iter().chain([&r.yaw_rad]).chain(&r.velocity_m_s).chain(&r.angular_velocity_rad_s);
        text.push_str(&format!("{},{}", r.timestamp_ns, r.robot));
        for v in values {
            text.push_str(&format!(",{v:?}"));
        }
        text.push('\n');
    }
    text
}

/// The records of an ASL CSV file with their 1-based line numbers: `#` lines and blank
/// lines are skipped, fields are split on commas and trimmed (ASL files quote nothing).
pub(crate) fn csv_records(text: &str) -> impl Iterator<Item = (u64, Vec<&str>)> {
    text.lines().enumerate().filter_map(|(i, line)| {
        let line = line.trim();
        (!line.is_empty() && !line.starts_with('#')).then(|| (i as u64 + 1, line.split(',').map(str::trim).collect()))
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn finite() -> impl Strategy<Value = f64> {
        prop_oneof![any::<f64>().prop_filter("finite", |v| v.is_finite()), -10.0f64..10.0]
    }

    proptest! {
        #[test]
        fn rows_round_trip_bit_for_bit(rows in proptest::collection::vec(
            (any::<u64>(), any::<u32>(), proptest::array::uniform10(finite())), 0..20)
        ) {
            let rows: Vec<GroundTruthRow> = rows.into_iter().map(|(t, r, v)| GroundTruthRow {
                timestamp_ns: t, robot: r,
                position_m: [v[0], v[1], v[2]], yaw_rad: v[3],
                velocity_m_s: [v[4], v[5], v[6]], angular_velocity_rad_s: [v[7], v[8], v[9]],
            }).collect();
            let back = parse_ground_truth(&format_ground_truth(&rows), Path::new("gt.csv")).unwrap();
            prop_assert_eq!(back, rows);
        }

        #[test]
        fn arbitrary_text_is_an_error_not_a_panic(text in "[0-9a-z,.#\\-\n eE]{0,300}") {
            let _ = parse_ground_truth(&text, Path::new("gt.csv"));
        }
    }
}
