//! `ins report DIR`: the plots of a run as one self-contained page, `DIR/report.html`, with
//! the plots inline as SVG (nothing is loaded from the network), and the same plots as PNG
//! files beside it (`alignment.png`, `navigation.png`, `track.png`, `health.png`).
//!
//! It reads what `ins run --out DIR` writes: `solution.csv` (required), and `alignment.csv`,
//! `truth.csv` (simulated runs), `health.csv` and `summary.json` when they are there. Text in
//! the plots is laid out with a font compiled into the binary (DejaVu Sans), so the report is
//! made the same on a vehicle computer without system fonts.

pub mod data;
pub mod figures;
pub mod render;

use std::path::{Path, PathBuf};

pub use data::RunData;

/// Why a report could not be made.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// A file the report needs is not there.
    #[error("{0}: not found (is this the --out folder of a run?)")]
    Missing(PathBuf),
    /// A file could not be read.
    #[error("{path}: {reason}")]
    Read {
        /// The file.
        path: PathBuf,
        /// What failed.
        reason: String,
    },
    /// A file has a bad line.
    #[error("{path}:{line}: {reason}")]
    Bad {
        /// The file.
        path: PathBuf,
        /// The line (1: the header).
        line: usize,
        /// The problem.
        reason: String,
    },
    /// A plot could not be drawn or written.
    #[error("plot {0}")]
    Plot(String),
    /// The page could not be written.
    #[error("{path}: {source}")]
    Write {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
}

/// What a report wrote.
#[derive(Debug, Clone)]
pub struct Written {
    /// `report.html`.
    pub html: PathBuf,
    /// The PNG files, one per plot.
    pub pngs: Vec<PathBuf>,
}

/// Writes `dir/report.html` and the PNG files from the run in `dir`.
pub fn write_report(dir: &Path) -> Result<Written, ReportError> {
    let run = RunData::read(dir)?;
    let figures = figures::all(&run);
    let mut sections = String::new();
    let mut pngs = Vec::new();
    for f in &figures {
        let svg = render::svg(f).map_err(ReportError::Plot)?;
        let png = dir.join(format!("{}.png", f.name));
        render::png(f, &png).map_err(ReportError::Plot)?;
        sections.push_str(&format!(
            "<section id=\"{name}\">\n<h2>{title}</h2>\n<p>{note} <a href=\"{name}.png\">PNG</a></p>\n{svg}\n</section>\n",
            name = f.name,
            title = escape(&f.title),
            note = escape(&f.note),
            svg = strip_xml_declaration(&svg),
        ));
        pngs.push(png);
    }
    let html = page(dir, &run, &sections);
    let path = dir.join("report.html");
    std::fs::write(&path, html).map_err(|source| ReportError::Write {
        path: path.clone(),
        source,
    })?;
    Ok(Written { html: path, pngs })
}

fn strip_xml_declaration(svg: &str) -> &str {
    match svg.find("<svg") {
        Some(i) => &svg[i..],
        None => svg,
    }
}

/// Text for HTML.
pub fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

fn page(dir: &Path, run: &RunData, sections: &str) -> String {
    let summary = run
        .summary
        .as_ref()
        .map(|s| serde_json::to_string_pretty(s).unwrap_or_default())
        .unwrap_or_else(|| "(no summary.json)".into());
    let s = &run.solution;
    let span = match (s.t.first(), s.t.last()) {
        (Some(a), Some(b)) => format!("{:.1} s of sample time, {} rows", b - a, s.t.len()),
        _ => "no rows".into(),
    };
    format!(
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n\
         <title>ins report: {dir}</title>\n<style>\n\
         body {{ font-family: sans-serif; margin: 2em auto; max-width: 1040px; color: #222; }}\n\
         svg {{ max-width: 100%; height: auto; border: 1px solid #ddd; }}\n\
         pre {{ background: #f6f6f6; padding: 1em; overflow-x: auto; font-size: 12px; }}\n\
         </style>\n</head>\n<body>\n<h1>ins report</h1>\n<p>{dir}: {span}.</p>\n\
         <nav><a href=\"#alignment\">alignment</a> · <a href=\"#navigation\">position and \
         velocity</a> · <a href=\"#track\">track</a> · <a href=\"#health\">health</a> · \
         <a href=\"#summary\">summary</a></nav>\n{sections}\
         <section id=\"summary\">\n<h2>Summary</h2>\n<details><summary>summary.json</summary>\n\
         <pre>{summary}</pre>\n</details>\n</section>\n</body>\n</html>\n",
        dir = escape(&dir.display().to_string()),
        summary = escape(&summary),
    )
}
