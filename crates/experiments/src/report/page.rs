//! `report/index.html`: Table 1 with the failure taxonomy, Fig. 4, the DP curve, the cost table and
//! the gallery of replays, in one page that opens offline (figures inline as SVG, replays
//! linked as files beside it).

use crate::replay::GalleryEntry;

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// Inline Markdown: `code` and **bold**, escaped.
fn inline(s: &str) -> String {
    let mut out = String::new();
    for (i, part) in esc(s).split('`').enumerate() {
        if i % 2 == 1 {
            out.push_str(&format!("<code>{part}</code>"));
        } else {
            let mut bold = false;
            for (j, b) in part.split("**").enumerate() {
                if j > 0 {
                    out.push_str(if bold { "</b>" } else { "<b>" });
                    bold = !bold;
                }
                out.push_str(b);
            }
            if bold {
                out.push_str("</b>");
            }
        }
    }
    out
}

/// The Markdown this project's report writes (headings, pipe tables, bullet lists,
/// paragraphs) as HTML.
pub(crate) fn markdown_html(md: &str) -> String {
    let mut out = String::new();
    let mut lines = md.lines().peekable();
    while let Some(line) = lines.next() {
        let t = line.trim();
        if t.is_empty() {
            continue;
        }
        if let Some(h) = t.strip_prefix('#') {
            let level = 2 + h.chars().take_while(|c| *c == '#').count().min(3);
            let text = h.trim_start_matches('#').trim();
            out.push_str(&format!("<h{level}>{}</h{level}>\n", inline(text)));
        } else if t.starts_with('|') {
            let mut rows = vec![t.to_string()];
            while let Some(n) = lines.peek() {
                if n.trim().starts_with('|') {
                    rows.push(lines.next().unwrap_or_default().trim().to_string());
                } else {
                    break;
                }
            }
            out.push_str("<table>\n");
            for (i, r) in rows.iter().enumerate() {
                let cells: Vec<&str> = r.trim_matches('|').split('|').map(str::trim).collect();
                if cells
                    .iter()
                    .all(|c| !c.is_empty() && c.chars().all(|x| "-: ".contains(x)))
                {
                    continue;
                }
                let tag = if i == 0 { "th" } else { "td" };
                out.push_str("<tr>");
                for c in cells {
                    out.push_str(&format!("<{tag}>{}</{tag}>", inline(c)));
                }
                out.push_str("</tr>\n");
            }
            out.push_str("</table>\n");
        } else if let Some(item) = t.strip_prefix("- ") {
            out.push_str(&format!("<ul><li>{}</li></ul>\n", inline(item)));
        } else {
            out.push_str(&format!("<p>{}</p>\n", inline(t)));
        }
    }
    out
}

/// What the page shows.
pub(crate) struct PageParts<'a> {
    /// Table 1 with its failure taxonomy (`table1.md`).
    pub table_md: &'a str,
    pub cost_md: Option<&'a str>,
    /// (title, SVG text) of each figure.
    pub figures: Vec<(&'static str, String)>,
    /// The gallery, or why there is none.
    pub gallery: std::result::Result<Vec<GalleryEntry>, String>,
    /// (title, path relative to the page) of the run's benchmark tables and figures
    /// (`resdock bench` into the same run directory); empty when there are none.
    pub bench: Vec<(String, String)>,
}

/// The page's HTML.
pub(crate) fn index_html(p: &PageParts<'_>) -> String {
    let mut body = String::new();
    body.push_str(&markdown_html(p.table_md));
    for (title, svg) in &p.figures {
        // The SVG's own XML prolog is not valid inside HTML.
        let svg = svg.find("<svg").map_or(svg.as_str(), |i| &svg[i..]);
        body.push_str(&format!(
            "<h2>{}</h2>\n<div class=\"fig\">{svg}</div>\n",
            esc(title)
        ));
    }
    // The cost table is wall-clock time: the one part of the page that differs between two
    // runs of the same seed (tests compare the page without it).
    if let Some(c) = p.cost_md {
        body.push_str(&format!(
            "<section id=\"cost\">\n{}</section>\n",
            markdown_html(c)
        ));
    }
    if !p.bench.is_empty() {
        body.push_str("<h2>The benchmark</h2>\n<ul>\n");
        for (title, href) in &p.bench {
            body.push_str(&format!(
                "<li><a href=\"{}\">{}</a></li>\n",
                esc(href),
                esc(title)
            ));
        }
        body.push_str("</ul>\n");
    }
    body.push_str("<h2>Gallery: watch the episodes</h2>\n");
    match &p.gallery {
        Err(why) => body.push_str(&format!("<p>No replays: {}</p>\n", esc(why))),
        Ok(entries) => {
            body.push_str(
                "<p>For every method, the first successful episode and the first failure of each \
failure class of the Table 1 evaluation (each page opens offline). A learned policy's episode is \
the one its Table 1 evaluation recorded as it ran it, so it ends as the row says; the \
demonstrator's (and a run's evaluated before recordings were kept) is re-simulated on one env, \
where a DP-based policy draws its DDIM noise for one env instead of the evaluation's batch and \
can end differently; both outcomes are shown.</p>\n<table>\n\
<tr><th>Method</th><th>Seed</th><th>Table 1 evaluation</th><th>Replay</th><th>Source</th></tr>\n",
            );
            for e in entries {
                let replay = match &e.replayed {
                    Ok(what) => format!("<a href=\"{}\">{}</a>", esc(&e.file), esc(what)),
                    Err(why) => format!("no replay: {}", esc(why)),
                };
                let source = if e.recorded {
                    "the evaluation's episode"
                } else {
                    "re-simulated"
                };
                body.push_str(&format!(
                    "<tr><td>{}</td><td>{}</td><td>{}</td><td>{replay}</td><td>{source}</td></tr>\n",
                    e.policy.name(),
                    e.seed,
                    esc(&e.evaluated)
                ));
            }
            body.push_str("</table>\n");
        }
    }
    format!(
        "<!doctype html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<title>resdock report</title>\n<style>\n\
body {{ font: 14px/1.45 system-ui, sans-serif; margin: 1.5em auto; max-width: 1100px; padding: 0 1em; color: #222; }}\n\
table {{ border-collapse: collapse; margin: 0.5em 0 1.2em; }}\n\
th, td {{ border: 1px solid #ccc; padding: 3px 7px; text-align: left; }}\n\
th {{ background: #f0f0f0; }}\n\
.fig svg {{ max-width: 100%; height: auto; }}\n\
code {{ background: #f4f4f4; padding: 0 3px; }}\n\
</style>\n</head>\n<body>\n<h1>resdock report</h1>\n{body}</body>\n</html>\n"
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Law: a pipe table becomes an HTML table without its separator row; text is escaped.
    #[test]
    fn markdown_tables_and_escaping() {
        let h = markdown_html("# T <1>\n\n| a | b |\n|---|:-:|\n| `x` | **y** |\n");
        assert!(h.contains("<h2>T &lt;1&gt;</h2>"));
        assert!(h.contains("<tr><th>a</th><th>b</th></tr>"));
        assert!(h.contains("<tr><td><code>x</code></td><td><b>y</b></td></tr>"));
        assert!(!h.contains("---"));
    }
}
