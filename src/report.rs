//! Static HTML reports: one self-contained page per run, images beside it as PNG/JPEG files.
//!
//! Hand-rolled instead of a template engine: pages are a few headings, tables and images, and
//! escaping is the only subtle part.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::Result;

/// Escape text for HTML element content and attribute values.
pub fn escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            _ => out.push(c),
        }
    }
    out
}

/// A table row from any displayable cells.
pub fn row<T: ToString>(cells: impl IntoIterator<Item = T>) -> Vec<String> {
    cells.into_iter().map(|c| c.to_string()).collect()
}

/// An HTML page under construction.
pub struct Page {
    body: String,
    title: String,
}

impl Page {
    pub fn new(title: &str) -> Self {
        let mut p = Self {
            body: String::new(),
            title: title.to_string(),
        };
        p.h1(title);
        p
    }

    pub fn h1(&mut self, text: &str) -> &mut Self {
        let _ = writeln!(self.body, "<h1>{}</h1>", escape(text));
        self
    }

    pub fn h2(&mut self, text: &str) -> &mut Self {
        let _ = writeln!(self.body, "<h2>{}</h2>", escape(text));
        self
    }

    pub fn h3(&mut self, text: &str) -> &mut Self {
        let _ = writeln!(self.body, "<h3>{}</h3>", escape(text));
        self
    }

    pub fn p(&mut self, text: &str) -> &mut Self {
        let _ = writeln!(self.body, "<p>{}</p>", escape(text));
        self
    }

    /// A note styled as a warning (e.g. "synthetic data").
    pub fn note(&mut self, text: &str) -> &mut Self {
        let _ = writeln!(self.body, "<p class=\"note\">{}</p>", escape(text));
        self
    }

    pub fn pre(&mut self, text: &str) -> &mut Self {
        let _ = writeln!(self.body, "<pre>{}</pre>", escape(text));
        self
    }

    /// A table; the first row is the header.
    pub fn table<S: AsRef<str>>(&mut self, rows: &[Vec<S>]) -> &mut Self {
        self.body.push_str("<table>\n");
        for (i, row) in rows.iter().enumerate() {
            let tag = if i == 0 { "th" } else { "td" };
            self.body.push_str("<tr>");
            for cell in row {
                let _ = write!(self.body, "<{tag}>{}</{tag}>", escape(cell.as_ref()));
            }
            self.body.push_str("</tr>\n");
        }
        self.body.push_str("</table>\n");
        self
    }

    /// An image by path relative to the page, with a caption.
    pub fn img(&mut self, src: &str, caption: &str) -> &mut Self {
        let _ = writeln!(
            self.body,
            "<figure><a href=\"{0}\"><img src=\"{0}\" alt=\"{1}\"></a><figcaption>{1}</figcaption></figure>",
            escape(src),
            escape(caption)
        );
        self
    }

    pub fn link(&mut self, href: &str, text: &str) -> &mut Self {
        let _ = writeln!(
            self.body,
            "<p><a href=\"{}\">{}</a></p>",
            escape(href),
            escape(text)
        );
        self
    }

    pub fn render(&self) -> String {
        format!(
            "<!doctype html>\n<html><head><meta charset=\"utf-8\"><title>{}</title><style>{}</style></head><body>\n{}</body></html>\n",
            escape(&self.title),
            STYLE,
            self.body
        )
    }

    pub fn write(&self, path: &Path) -> Result<()> {
        crate::util::atomic_write(path, self.render().as_bytes())
    }
}

const STYLE: &str = "body{font-family:system-ui,sans-serif;margin:2em;max-width:1400px;color:#222}\
table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}\
th{background:#eee}figure{display:inline-block;margin:0.5em}img{max-width:100%;border:1px solid #999}\
figcaption{font-size:90%;color:#555}.note{background:#fff3cd;padding:0.5em;border-left:4px solid #e0a800}\
pre{background:#f6f6f6;padding:0.5em;overflow-x:auto}";

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn escapes_and_renders() {
        assert_eq!(
            escape("<a href=\"x\">&'"),
            "&lt;a href=&quot;x&quot;&gt;&amp;&#39;"
        );
        let mut p = Page::new("T<1>");
        p.table(&[vec!["a", "b"], vec!["1", "<2>"]])
            .img("x.png", "cap");
        let html = p.render();
        assert!(html.contains("<title>T&lt;1&gt;</title>"));
        assert!(html.contains("<td>&lt;2&gt;</td>"));
        assert!(html.contains("<img src=\"x.png\""));
    }
}
