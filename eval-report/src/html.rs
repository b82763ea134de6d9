//! A markdown report as one self-contained HTML page (`trainer html`).
//!
//! The pipeline writes its report as markdown (`report.md`, readable on its own
//! and on any forge); this renders the same text as HTML — CommonMark with
//! tables, through `pulldown-cmark` — and inlines every image it links as a
//! `data:` URI, so the page opens anywhere with no network and no files beside
//! it. An image the page cannot inline (missing, not PNG/SVG/GIF, or a remote
//! URL) is an error naming it, not a broken picture.

use std::path::Path;

use anyhow::{bail, Context, Result};
use base64::Engine as _;
use pulldown_cmark::{CowStr, Event, Options, Parser, Tag};

/// The page's style: readable widths, tables with rules, figures scaled to fit.
const STYLE: &str = "body{font-family:system-ui,-apple-system,'Segoe UI',sans-serif;max-width:1100px;\
margin:2em auto;padding:0 1em;line-height:1.45;color:#222;background:#fff}\
img{max-width:100%;height:auto}table{border-collapse:collapse;margin:1em 0}\
th,td{border:1px solid #ccc;padding:.25em .6em;text-align:left;vertical-align:middle}\
th{background:#f3f3f3}pre{background:#f6f6f6;padding:.8em;overflow-x:auto}\
code{font-size:90%}h1,h2,h3{line-height:1.2}";

/// The media type of an image file, by its extension.
fn media_type(path: &Path) -> Option<&'static str> {
    match path.extension()?.to_str()?.to_ascii_lowercase().as_str() {
        "png" => Some("image/png"),
        "svg" => Some("image/svg+xml"),
        "gif" => Some("image/gif"),
        _ => None,
    }
}

/// `markdown` as a whole HTML page titled `title`, each linked image (a path
/// relative to `base`) read and inlined.
pub fn render(markdown: &str, base: &Path, title: &str) -> Result<String> {
    let mut events = Vec::new();
    for event in Parser::new_ext(markdown, Options::ENABLE_TABLES) {
        let event = match event {
            Event::Start(Tag::Image { link_type, dest_url, title, id }) => {
                let uri = inline_image(&dest_url, base)?;
                Event::Start(Tag::Image { link_type, dest_url: CowStr::from(uri), title, id })
            }
            e => e,
        };
        events.push(event);
    }
    let mut body = String::new();
    pulldown_cmark::html::push_html(&mut body, events.into_iter());
    Ok(format!(
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n\
         <meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n\
         <link rel=\"icon\" href=\"data:,\">\n<title>{}</title>\n<style>{STYLE}</style>\n</head>\n<body>\n{body}</body>\n</html>\n",
        escape(title)
    ))
}

/// Render the markdown file `report` ([`render`]; images relative to its
/// folder) into `out`, written whole or not at all. The title defaults to the
/// report's first `# ` heading.
pub fn write_page(report: &Path, out: &Path, title: Option<&str>) -> Result<()> {
    let text = std::fs::read_to_string(report).with_context(|| format!("reading {}", report.display()))?;
    let title = match title {
        Some(t) => t.to_string(),
        None => text.lines().find_map(|l| l.strip_prefix("# ")).unwrap_or("bricklay report").trim().to_string(),
    };
    let base = report.parent().unwrap_or(Path::new(""));
    let page = render(&text, base, &title).with_context(|| report.display().to_string())?;
    Ok(bricklay_schema::files::write_atomic(out, page.as_bytes())?)
}

/// The `data:` URI of the image at `url` (relative to `base`).
fn inline_image(url: &str, base: &Path) -> Result<String> {
    if url.starts_with("data:") {
        return Ok(url.to_string());
    }
    if url.contains("://") {
        bail!("image {url}: a remote image; the page must open without a network (link a local file)");
    }
    let path = base.join(url);
    let Some(media) = media_type(&path) else {
        bail!("image {}: not a PNG, SVG or GIF file (by its extension)", path.display());
    };
    let bytes = std::fs::read(&path).with_context(|| format!("image {}: reading it to inline it", path.display()))?;
    Ok(format!("data:{media};base64,{}", base64::engine::general_purpose::STANDARD.encode(bytes)))
}

fn escape(text: &str) -> String {
    text.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tables_headings_and_images_become_one_page_with_the_images_inlined() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir(dir.path().join("fig")).unwrap();
        std::fs::write(dir.path().join("fig/a.png"), b"\x89PNG not really").unwrap();
        std::fs::write(dir.path().join("b.svg"), b"<svg/>").unwrap();
        let md = "# Report & more\n\n| policy | strict |\n|---|---|\n| maml | 93.0 % |\n\n![loss](fig/a.png)\n\n\
                  ![frames](b.svg)\n";
        let html = render(md, dir.path(), "a <title>").unwrap();
        assert!(html.starts_with("<!DOCTYPE html>"), "{html}");
        assert!(html.contains("<title>a &lt;title&gt;</title>"));
        assert!(html.contains("<h1>Report &amp; more</h1>"));
        assert!(html.contains("<td>maml</td>") && html.contains("<th>strict</th>"), "{html}");
        let png = base64::engine::general_purpose::STANDARD.encode(b"\x89PNG not really");
        assert!(html.contains(&format!("src=\"data:image/png;base64,{png}\"")), "{html}");
        assert!(html.contains("src=\"data:image/svg+xml;base64,PHN2Zy8+\""), "{html}");
        assert!(!html.contains("fig/a.png") && !html.contains("b.svg"), "no file reference is left: {html}");
    }

    #[test]
    fn a_missing_remote_or_unknown_image_is_an_error_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("x.bmp"), b"BM").unwrap();
        for (md, says) in [
            ("![a](missing.png)", "missing.png"),
            ("![a](https://example.org/a.png)", "remote image"),
            ("![a](x.bmp)", "not a PNG, SVG or GIF"),
        ] {
            let e = format!("{:#}", render(md, dir.path(), "t").unwrap_err());
            assert!(e.contains(says), "{md}: {e}");
        }
    }
}
