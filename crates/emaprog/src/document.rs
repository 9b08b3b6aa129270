//! A report as structured blocks, rendered once to Markdown and once to a self-contained HTML
//! page (figures inlined as SVG), so the two can never disagree.

use std::fmt::Write;

/// One piece of a report.
#[derive(Debug, Clone)]
pub enum Block {
    /// A heading, level 1..=3.
    Heading(u8, String),
    /// A paragraph of plain text (Markdown inline syntax allowed: `code`, **bold**).
    Paragraph(String),
    /// A table with a header row.
    Table {
        /// Column titles.
        header: Vec<String>,
        /// Cells, row by row.
        rows: Vec<Vec<String>>,
    },
    /// A figure: the SVG document and the file it was also saved as (relative to the report).
    Figure {
        /// Relative path of the saved SVG file.
        path: String,
        /// The SVG document.
        svg: String,
        /// Caption.
        caption: String,
    },
    /// A preformatted block (configuration, commands).
    Code(String),
}

/// A report under construction.
#[derive(Debug, Clone, Default)]
pub struct Document {
    /// The blocks in order.
    pub blocks: Vec<Block>,
}

impl Document {
    /// Appends a heading.
    pub fn heading(&mut self, level: u8, text: impl Into<String>) {
        self.blocks
            .push(Block::Heading(level.clamp(1, 3), text.into()));
    }

    /// Appends a paragraph.
    pub fn paragraph(&mut self, text: impl Into<String>) {
        self.blocks.push(Block::Paragraph(text.into()));
    }

    /// Appends a table.
    pub fn table(&mut self, header: Vec<String>, rows: Vec<Vec<String>>) {
        self.blocks.push(Block::Table { header, rows });
    }

    /// Appends a figure.
    pub fn figure(&mut self, path: impl Into<String>, svg: String, caption: impl Into<String>) {
        self.blocks.push(Block::Figure {
            path: path.into(),
            svg,
            caption: caption.into(),
        });
    }

    /// Appends a preformatted block.
    pub fn code(&mut self, text: impl Into<String>) {
        self.blocks.push(Block::Code(text.into()));
    }

    /// GitHub-flavoured Markdown; figures become image links to their SVG files.
    pub fn to_markdown(&self) -> String {
        let mut out = String::new();
        for block in &self.blocks {
            match block {
                Block::Heading(level, text) => {
                    let _ = writeln!(out, "{} {text}\n", "#".repeat(*level as usize));
                }
                Block::Paragraph(text) => {
                    let _ = writeln!(out, "{text}\n");
                }
                Block::Table { header, rows } => {
                    let cell = |c: &String| c.replace('|', "\\|");
                    let _ = writeln!(
                        out,
                        "| {} |",
                        header.iter().map(cell).collect::<Vec<_>>().join(" | ")
                    );
                    let _ = writeln!(out, "|{}", "---|".repeat(header.len()));
                    for row in rows {
                        let _ = writeln!(
                            out,
                            "| {} |",
                            row.iter().map(cell).collect::<Vec<_>>().join(" | ")
                        );
                    }
                    out.push('\n');
                }
                Block::Figure { path, caption, .. } => {
                    let _ = writeln!(out, "![{caption}]({path})\n\n*{caption}*\n");
                }
                Block::Code(text) => {
                    let _ = writeln!(out, "```\n{}\n```\n", text.trim_end());
                }
            }
        }
        out
    }

    /// One HTML file that needs nothing else: styles inline, figures embedded as SVG.
    pub fn to_html(&self, title: &str) -> String {
        let mut out = String::new();
        let _ = write!(
            out,
            "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{}</title>\n<style>\
             body{{font-family:system-ui,sans-serif;max-width:1080px;margin:2em auto;padding:0 1em;color:#222}}\
             table{{border-collapse:collapse;margin:1em 0;font-size:14px}}\
             th,td{{border:1px solid #ccc;padding:3px 8px;text-align:right}}th{{background:#f3f3f3}}\
             td:first-child,th:first-child{{text-align:left}}\
             figure{{margin:1.5em 0}}figure svg{{max-width:100%;height:auto}}figcaption{{color:#555;font-style:italic}}\
             pre{{background:#f6f6f6;padding:1em;overflow-x:auto}}code{{background:#f3f3f3;padding:0 3px}}\
             </style></head><body>\n",
            escape(title)
        );
        for block in &self.blocks {
            match block {
                Block::Heading(level, text) => {
                    let _ = writeln!(out, "<h{level}>{}</h{level}>", inline(text));
                }
                Block::Paragraph(text) => {
                    let _ = writeln!(out, "<p>{}</p>", inline(text));
                }
                Block::Table { header, rows } => {
                    out.push_str("<table><thead><tr>");
                    for h in header {
                        let _ = write!(out, "<th>{}</th>", inline(h));
                    }
                    out.push_str("</tr></thead><tbody>\n");
                    for row in rows {
                        out.push_str("<tr>");
                        for c in row {
                            let _ = write!(out, "<td>{}</td>", inline(c));
                        }
                        out.push_str("</tr>\n");
                    }
                    out.push_str("</tbody></table>\n");
                }
                Block::Figure { svg, caption, .. } => {
                    let body = svg.find("<svg").map_or(svg.as_str(), |start| &svg[start..]);
                    let _ = writeln!(
                        out,
                        "<figure>{body}<figcaption>{}</figcaption></figure>",
                        inline(caption)
                    );
                }
                Block::Code(text) => {
                    let _ = writeln!(out, "<pre>{}</pre>", escape(text));
                }
            }
        }
        out.push_str("</body></html>\n");
        out
    }
}

/// Escapes text for HTML.
pub fn escape(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// Escapes and renders the two inline Markdown forms the reports use: `code` and **bold**.
fn inline(text: &str) -> String {
    let escaped = escape(text);
    let mut out = String::new();
    for (i, part) in escaped.split('`').enumerate() {
        if i % 2 == 1 {
            let _ = write!(out, "<code>{part}</code>");
        } else {
            for (j, piece) in part.split("**").enumerate() {
                if j % 2 == 1 {
                    let _ = write!(out, "<b>{piece}</b>");
                } else {
                    out.push_str(piece);
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Document {
        let mut d = Document::default();
        d.heading(1, "Results");
        d.paragraph("The **worst** k is `k2`.");
        d.table(
            vec!["k".into(), "max".into()],
            vec![vec!["k1".into(), "0.01".into()]],
        );
        d.figure(
            "figures/a.svg",
            "<?xml version=\"1.0\"?><svg width=\"1\"></svg>".into(),
            "A <figure>",
        );
        d.code("seed = 1");
        d
    }

    #[test]
    fn markdown_has_tables_and_links() {
        let md = sample().to_markdown();
        assert!(md.starts_with("# Results\n"));
        assert!(md.contains("| k | max |\n|---|---|\n| k1 | 0.01 |"));
        assert!(md.contains("](figures/a.svg)"));
        assert!(md.contains("```\nseed = 1\n```"));
    }

    #[test]
    fn html_is_self_contained_and_escaped() {
        let html = sample().to_html("R & D");
        assert!(html.contains("<title>R &amp; D</title>"));
        assert!(html.contains("<svg width=\"1\"></svg>"));
        assert!(!html.contains("<?xml"));
        assert!(html.contains("A &lt;figure&gt;"));
        assert!(html.contains("<b>worst</b>") && html.contains("<code>k2</code>"));
        assert!(!html.contains("src=\"http"), "no external resources");
    }
}
