//! Figures measured by the tests and the bench, merged into `<repo>/target/reports/can-bridge.json`.

use std::path::PathBuf;

/// `<repo root>/target/reports/can-bridge.json`, independent of CARGO_TARGET_DIR.
pub fn report_path() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../target/reports/can-bridge.json"))
}

/// Sets `section` of the report to `value`, keeping the other sections.
pub fn update(section: &str, value: serde_json::Value) -> std::io::Result<PathBuf> {
    let path = report_path();
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)?;
    }
    let mut report = std::fs::read_to_string(&path)
        .ok()
        .and_then(|text| serde_json::from_str::<serde_json::Value>(&text).ok())
        .filter(|value| value.is_object())
        .unwrap_or_else(|| serde_json::json!({}));
    report[section] = value;
    let text = serde_json::to_string_pretty(&report).map_err(std::io::Error::other)?;
    std::fs::write(&path, text + "\n")?;
    Ok(path)
}
