//! Self-contained HTML pages (the 3D replay, the evaluation summary, training progress): a page's
//! body and script from `pages/`, the shared plotting script and the page's data as JSON, in one
//! file that needs no network to view.

use std::path::Path;

use serde::Serialize;

pub mod replay;

const SHELL: &str = include_str!("../../pages/shell.html");
const PLOT_JS: &str = include_str!("../../pages/plot.js");

/// The pages the commands write.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Page {
    /// `replay --html`, and `eval --html`'s replays.
    Replay,
    /// `eval --html`.
    Eval,
    /// `train --html`, rewritten while the run goes.
    Training,
}

impl Page {
    fn parts(self) -> (&'static str, &'static str) {
        match self {
            Page::Replay => (include_str!("../../pages/replay.html"), include_str!("../../pages/replay.js")),
            Page::Eval => (include_str!("../../pages/eval.html"), include_str!("../../pages/eval.js")),
            Page::Training => (include_str!("../../pages/training.html"), include_str!("../../pages/training.js")),
        }
    }
}

/// The page as one HTML document; with `reload_s` the browser reloads it that often (a page
/// that is rewritten while a run goes).
pub fn render(page: Page, title: &str, data: &impl Serialize, reload_s: Option<u32>) -> String {
    let (body, script) = page.parts();
    // JSON in a <script> element ends at the first "</": escaping the slash keeps it valid JSON.
    let json = serde_json::to_string(data).expect("page data is plain numbers and strings").replace("</", "<\\/");
    let head = reload_s.map_or_else(String::new, |s| format!("<meta http-equiv=\"refresh\" content=\"{s}\">\n"));
    // Placeholders are replaced in document order, so text inserted earlier is never rescanned.
    let mut out = String::with_capacity(SHELL.len() + body.len() + script.len() + PLOT_JS.len() + json.len());
    let mut rest = SHELL;
    while let Some(start) = rest.find("{{") {
        let end = start + rest[start..].find("}}").expect("shell.html placeholders are closed") + 2;
        out.push_str(&rest[..start]);
        match &rest[start + 2..end - 2] {
            "HEAD" => out.push_str(&head),
            "TITLE" => out.push_str(&escape_html(title)),
            "BODY" => out.push_str(body),
            "DATA" => out.push_str(&json),
            "PLOT_JS" => out.push_str(PLOT_JS),
            "PAGE_JS" => out.push_str(script),
            other => panic!("shell.html has an unknown placeholder {other}"),
        }
        rest = &rest[end..];
    }
    out.push_str(rest);
    out
}

/// Writes `html` to `path` through a temporary file, so a reader never sees half a page.
pub fn write(path: &Path, html: &str) -> std::io::Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    let mut staging = path.as_os_str().to_owned();
    staging.push(".partial");
    std::fs::write(&staging, html)?;
    std::fs::rename(&staging, path)
}

fn escape_html(text: &str) -> String {
    text.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn data_cannot_end_its_script_element() {
        let html = render(Page::Eval, "a <b> & c", &serde_json::json!({ "note": "</script><script>alert(1)" }), None);
        assert!(html.contains("<title>a &lt;b&gt; &amp; c</title>"));
        assert!(!html.contains("</script><script>alert"));
        let start = html.find("id=\"page-data\">").unwrap() + "id=\"page-data\">".len();
        let end = start + html[start..].find("</script>").unwrap();
        let back: serde_json::Value = serde_json::from_str(&html[start..end]).unwrap();
        assert_eq!(back["note"], "</script><script>alert(1)");
        assert!(!html.contains("{{"), "every placeholder is filled");
    }

    #[test]
    fn a_live_page_reloads_itself() {
        assert!(render(Page::Training, "t", &0, Some(15)).contains("<meta http-equiv=\"refresh\" content=\"15\">"));
        assert!(!render(Page::Training, "t", &0, None).contains("http-equiv"));
    }
}
