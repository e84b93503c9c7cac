//! JSON written by others, read the way exchange formats are usually read: fields the type
//! does not know are ignored and named, one warning per field name, or refused in strict mode.
//! (A tool that adds a `frame_index` to every frame should not make ispace refuse the file.)
//!
//! The unknown fields are found by a round trip: the keys of the text that the value, written
//! back, does not have. Unlike serde's `deny_unknown_fields` (or a deserializer wrapper),
//! this sees through flattened, internally tagged and untagged types, whose contents serde
//! buffers before it knows their fields. A key whose value is `null` or `[]` counts as known:
//! that is how an absent optional field or an empty list is written back (as nothing).

use serde::Serialize;
use serde::de::DeserializeOwned;
use serde_json::Value;
use std::collections::BTreeMap;
use thiserror::Error;

/// Why a JSON text was not read.
#[derive(Debug, Error)]
pub enum LenientError {
    /// Not JSON of the expected shape.
    #[error("{0}")]
    Json(#[from] serde_json::Error),
    /// Strict mode and fields the format does not have.
    #[error("unknown field{} {} (strict mode refuses fields the format does not have)", if .0.len() == 1 { "" } else { "s" }, .0.join(", "))]
    Unknown(Vec<String>),
}

/// The fields a text had that its type ignored, by name: where each first appeared (a JSON
/// path such as `frames.3.frame_index`) and how often.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct IgnoredFields {
    by_name: BTreeMap<String, (String, usize)>,
}

impl IgnoredFields {
    /// No field was ignored.
    pub fn is_empty(&self) -> bool {
        self.by_name.is_empty()
    }

    /// The ignored field names, sorted.
    pub fn names(&self) -> Vec<String> {
        self.by_name.keys().cloned().collect()
    }

    /// One warning per field name: `unknown field `frame_index` ignored (at frames.0.frame_index
    /// and 11 more places)`.
    pub fn warnings(&self) -> Vec<String> {
        self.by_name
            .iter()
            .map(|(name, (first, count))| match count {
                1 => format!("unknown field `{name}` ignored (at {first})"),
                n => format!("unknown field `{name}` ignored (at {first} and {} more places)", n - 1),
            })
            .collect()
    }

    fn record(&mut self, path: String, name: &str) {
        self.by_name.entry(name.to_owned()).or_insert_with(|| (path, 0)).1 += 1;
    }
}

/// Reads `text` as a `T`, ignoring the fields `T` does not have; in `strict` mode they are an
/// error naming each (by its first path).
pub fn from_json<T: DeserializeOwned + Serialize>(
    text: &[u8],
    strict: bool,
) -> Result<(T, IgnoredFields), LenientError> {
    let input: Value = serde_json::from_slice(text)?;
    let value = T::deserialize(&input)?;
    let mut ignored = IgnoredFields::default();
    unknown_keys(&input, &serde_json::to_value(&value)?, "", &mut ignored);
    if strict && !ignored.is_empty() {
        return Err(LenientError::Unknown(ignored.by_name.values().map(|(first, _)| first.clone()).collect()));
    }
    Ok((value, ignored))
}

/// Records the keys of `input` (at `path`) that `known` lacks, recursing where both have a key
/// or an index.
fn unknown_keys(input: &Value, known: &Value, path: &str, ignored: &mut IgnoredFields) {
    let join = |key: &str| if path.is_empty() { key.to_owned() } else { format!("{path}.{key}") };
    match (input, known) {
        (Value::Object(input), Value::Object(known)) => {
            for (key, value) in input {
                match known.get(key) {
                    Some(inner) => unknown_keys(value, inner, &join(key), ignored),
                    None if value.is_null() || value.as_array().is_some_and(Vec::is_empty) => {}
                    None => ignored.record(join(key), key),
                }
            }
        }
        (Value::Array(input), Value::Array(known)) => {
            for (k, (value, inner)) in input.iter().zip(known).enumerate() {
                unknown_keys(value, inner, &join(&k.to_string()), ignored);
            }
        }
        _ => {}
    }
}

/// One warning per `sensor.yaml` key the format does not have, naming the cameras whose file
/// has it (`keys`: key name to camera ids); in strict mode, a refusal naming them all.
pub fn sensor_key_warnings(keys: &BTreeMap<String, Vec<String>>, strict: bool) -> Result<Vec<String>, LenientError> {
    if strict && !keys.is_empty() {
        return Err(LenientError::Unknown(
            keys.iter().map(|(key, cameras)| format!("{key} (sensor.yaml of {})", cameras.join(", "))).collect(),
        ));
    }
    Ok(keys
        .iter()
        .map(|(key, cameras)| format!("unknown key `{key}` ignored (sensor.yaml of {})", cameras.join(", ")))
        .collect())
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use serde::Deserialize;

    #[derive(Debug, Deserialize, Serialize, PartialEq)]
    struct Frame {
        timestamp_ns: i64,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        image: Option<String>,
    }

    #[derive(Debug, Deserialize, Serialize, PartialEq)]
    struct Input {
        frames: Vec<Frame>,
    }

    #[test]
    fn unknown_fields_are_named_once_per_name_and_refused_when_strict() {
        let text = br#"{"frames": [{"timestamp_ns": 1, "frame_index": 0}, {"timestamp_ns": 2, "frame_index": 1,
            "image": "a.png"}], "comment": {"deep": [1, 2]}}"#;
        let (input, ignored) = from_json::<Input>(text, false).unwrap();
        assert_eq!(input.frames.len(), 2);
        assert_eq!(input.frames[1].image.as_deref(), Some("a.png"));
        assert_eq!(ignored.names(), ["comment", "frame_index"]);
        assert_eq!(
            ignored.warnings(),
            [
                "unknown field `comment` ignored (at comment)",
                "unknown field `frame_index` ignored (at frames.0.frame_index and 1 more places)"
            ]
        );
        let Err(LenientError::Unknown(fields)) = from_json::<Input>(text, true) else { panic!("strict accepted it") };
        assert_eq!(fields, ["comment", "frames.0.frame_index"]);
        // A known-only text is the same either way (an optional field written as null
        // included); malformed JSON and trailing bytes fail.
        let clean = br#"{"frames": [{"timestamp_ns": 5, "image": null}]}"#;
        let (a, none) = from_json::<Input>(clean, true).unwrap();
        assert!(none.is_empty());
        assert_eq!(a, from_json::<Input>(clean, false).unwrap().0);
        assert!(matches!(
            from_json::<Input>(br#"{"frames": [{"timestamp_ns": "x"}]}"#, false),
            Err(LenientError::Json(_))
        ));
        assert!(matches!(from_json::<Input>(br#"{"frames": []} {}"#, false), Err(LenientError::Json(_))));
    }

    /// Through a flattened setup, an internally tagged camera and nested rows: every unknown
    /// key is found, known ones are not.
    #[test]
    fn unknown_fields_are_found_through_flattened_and_tagged_types() {
        let text = br#"{"robot": {"dh": [{"alpha": 0, "a": 1, "d": 0, "bogus": 1}], "markers": []},
            "camera": {"camera_model": "simplified", "f": 1000, "L": 1, "resolution": [100, 100], "zz": 1},
            "top": 3, "frames": [{"timestamp_ns": 1, "frame_index": 0, "markers": {"B": [1, 2]}}]}"#;
        let (input, ignored) = from_json::<pose::manipulator::format::ManipulatorJson>(text, false).unwrap();
        assert_eq!(input.frames.len(), 1);
        assert_eq!(ignored.names(), ["bogus", "frame_index", "top", "zz"]);
        let clean = br#"{"robot": {"dh": [{"alpha": 0, "a": 1, "d": 0}], "markers": []},
            "camera": {"camera_model": "simplified", "f": 1000, "L": 1, "resolution": [100, 100]},
            "frames": [{"timestamp_ns": 1, "markers": {"B": [1, 2]}}]}"#;
        assert!(from_json::<pose::manipulator::format::ManipulatorJson>(clean, true).unwrap().1.is_empty());
    }
}
