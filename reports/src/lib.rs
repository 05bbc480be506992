//! The figures the tests and benches measure, as JSON files in `<repo>/target/reports/`: every
//! README figure traces to one of them. A report is written whole, or as a JSON object of
//! sections where writing one section keeps the others; a file there that is not such an object
//! is an error, never replaced.
//!
//! ```
//! let path = reports::update("doc-example", "speed", serde_json::json!({ "steps_per_s": 3600 })).unwrap();
//! let back: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
//! assert_eq!(back["speed"]["steps_per_s"], 3600);
//! # std::fs::remove_file(path).unwrap();
//! ```

use std::path::{Path, PathBuf};
use std::sync::Mutex;

use serde_json::Value;

#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error("report {path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("report {path} is not a JSON object of sections ({reason}); move it away to start a new one")]
    NotReport { path: String, reason: String },
}

/// `<repo>/target/reports`, wherever cargo puts its build (CARGO_TARGET_DIR).
pub fn dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/reports")
}

/// The file of report `name` (`sim` is `target/reports/sim.json`).
pub fn path(name: &str) -> PathBuf {
    dir().join(format!("{name}.json"))
}

/// Tests of one binary run in parallel and merge into the same files.
static WRITING: Mutex<()> = Mutex::new(());

/// Replaces report `name` with `value`.
pub fn write(name: &str, value: &Value) -> Result<PathBuf, ReportError> {
    let _guard = WRITING.lock().unwrap_or_else(|e| e.into_inner());
    store(&path(name), value)
}

/// Sets `section` of report `name` to `value`, keeping its other sections.
pub fn update(name: &str, section: &str, value: Value) -> Result<PathBuf, ReportError> {
    let _guard = WRITING.lock().unwrap_or_else(|e| e.into_inner());
    let path = path(name);
    let not_report = |reason: String| ReportError::NotReport { path: path.display().to_string(), reason };
    let mut report = match std::fs::read_to_string(&path) {
        Ok(text) => serde_json::from_str::<Value>(&text).map_err(|e| not_report(e.to_string()))?,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Value::Object(Default::default()),
        Err(source) => return Err(ReportError::Io { path: path.display().to_string(), source }),
    };
    let sections = report.as_object_mut().ok_or_else(|| not_report("not an object".into()))?;
    sections.insert(section.to_string(), value);
    store(&path, &report)
}

fn store(path: &Path, value: &Value) -> Result<PathBuf, ReportError> {
    let io = |source| ReportError::Io { path: path.display().to_string(), source };
    std::fs::create_dir_all(dir()).map_err(io)?;
    let text = serde_json::to_string_pretty(value).expect("a JSON value always serialises");
    std::fs::write(path, text + "\n").map_err(io)?;
    Ok(path.to_path_buf())
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn sections_are_kept_and_a_bad_file_is_refused_untouched() {
        let name = "unit-test-report";
        let _ = std::fs::remove_file(path(name));
        update(name, "a", json!(1)).unwrap();
        update(name, "b", json!({"x": 2})).unwrap();
        let back: Value = serde_json::from_str(&std::fs::read_to_string(path(name)).unwrap()).unwrap();
        assert_eq!(back, json!({"a": 1, "b": {"x": 2}}));
        std::fs::write(path(name), "[1, 2]").unwrap();
        let error = update(name, "c", json!(3)).unwrap_err().to_string();
        assert!(error.contains("unit-test-report.json") && error.contains("not an object"), "{error}");
        assert_eq!(std::fs::read_to_string(path(name)).unwrap(), "[1, 2]", "nothing lost");
        write(name, &json!({"whole": true})).unwrap();
        assert!(std::fs::read_to_string(path(name)).unwrap().contains("whole"));
        std::fs::remove_file(path(name)).unwrap();
    }
}
