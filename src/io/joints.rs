//! Recorded joint angles of a lab's acquisition (`robct scan --import --joints`): one
//! reading of the Panda's 7 angles (rad) per frame, as CSV/whitespace rows or as JSON.

use crate::error::{Error, Result};
use serde::Deserialize;
use std::path::Path;

/// The first character of a JSON file of readings: a list or an object.
const JSON_OPENERS: [char; 2] = ['[', '{'];

/// The JSON forms: `[[q1..q7], ...]` or `{"joints_rad": [[...], ...]}`.
#[derive(Deserialize)]
#[serde(untagged)]
enum JointsJson {
    List(Vec<Vec<f64>>),
    Object { joints_rad: Vec<Vec<f64>> },
}

/// Reads the joint readings file at `path` ([`parse_joints`]).
pub fn read_joints(path: &Path) -> Result<Vec<[f64; 7]>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    parse_joints(&text, path)
}

/// Parses recorded joint angles: CSV/whitespace rows of 7 numbers (rad) with an optional
/// header row and `#` comments, or JSON (`[[...], ...]` or `{"joints_rad": [[...], ...]}`).
/// Errors name `path` and the line or reading.
pub fn parse_joints(text: &str, path: &Path) -> Result<Vec<[f64; 7]>> {
    let rows = if text.trim_start().starts_with(JSON_OPENERS) {
        json_rows(text, path)?
    } else {
        text_rows(text, path)?
    };
    if rows.is_empty() {
        return Err(Error::file(path, "no joint readings"));
    }
    rows.iter()
        .enumerate()
        .map(|(i, r)| seven_angles(r, i, path))
        .collect()
}

fn json_rows(text: &str, path: &Path) -> Result<Vec<Vec<f64>>> {
    match serde_json::from_str(text) {
        Ok(JointsJson::List(rows) | JointsJson::Object { joints_rad: rows }) => Ok(rows),
        Err(e) => Err(Error::file(
            path,
            format!("not a JSON list of joint readings: {e}"),
        )),
    }
}

/// The numeric rows of a CSV/whitespace file; a leading row that is not numbers is the
/// header, a later one is an error naming its line.
fn text_rows(text: &str, path: &Path) -> Result<Vec<Vec<f64>>> {
    let mut rows = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let parsed = line
            .split(|c: char| c == ',' || c == ';' || c.is_whitespace())
            .filter(|f| !f.is_empty())
            .map(str::parse::<f64>)
            .collect::<std::result::Result<Vec<f64>, _>>();
        match parsed {
            Ok(values) => rows.push(values),
            Err(_) if rows.is_empty() => continue,
            Err(e) => {
                return Err(Error::file(
                    path,
                    format!("line {}: not a number ({e})", n + 1),
                ))
            }
        }
    }
    Ok(rows)
}

/// Reading `index` as 7 finite angles.
fn seven_angles(row: &[f64], index: usize, path: &Path) -> Result<[f64; 7]> {
    let q: [f64; 7] = row.try_into().map_err(|_| {
        Error::file(
            path,
            format!(
                "reading {}: {} angles, expected 7 (rad)",
                index + 1,
                row.len()
            ),
        )
    })?;
    if !q.iter().all(|x| x.is_finite()) {
        return Err(Error::file(
            path,
            format!("reading {}: not finite", index + 1),
        ));
    }
    Ok(q)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn joint_readings_parse_from_csv_with_header_and_json() {
        let csv = "q1,q2,q3,q4,q5,q6,q7\n0,0.1,0.2,-1.5,0,1.6,0.7\n# comment\n1 2 3 4 5 6 7\n";
        let rows = parse_joints(csv, Path::new("j.csv")).unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[1], [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0]);
        let json = r#"{"joints_rad": [[0,0,0,-1,0,1,0]]}"#;
        assert_eq!(parse_joints(json, Path::new("j.json")).unwrap().len(), 1);
        let bad = parse_joints("1,2,3\n", Path::new("j.csv"))
            .unwrap_err()
            .to_string();
        assert!(bad.contains("j.csv") && bad.contains("expected 7"), "{bad}");
    }

    #[test]
    fn errors_name_the_line_the_reading_and_the_file() {
        let text = "q1,q2,q3,q4,q5,q6,q7\n0,0,0,0,0,0,0\n0,0,x,0,0,0,0\n";
        let e = parse_joints(text, Path::new("lab.csv"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("lab.csv") && e.contains("line 3"), "{e}");
        let e = parse_joints("0,0,0,0,0,0,inf\n", Path::new("j.csv"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("j.csv") && e.contains("reading 1: not finite"),
            "{e}"
        );
        let e = parse_joints("# only a comment\n", Path::new("empty.csv"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("empty.csv") && e.contains("no joint readings"),
            "{e}"
        );
        let e = parse_joints("{\"joints\": []}", Path::new("o.json"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("o.json") && e.contains("not a JSON list"), "{e}");
    }
}
