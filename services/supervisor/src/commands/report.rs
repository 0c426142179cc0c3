//! `ins report DIR` (and `ins run --report`).

use std::path::Path;

/// Writes `DIR/report.html` and the PNG plots.
pub fn report(dir: &Path) -> Result<(), crate::Failure> {
    let written = ins_report::write_report(dir).map_err(|e| e.to_string())?;
    eprintln!(
        "ins: wrote {} and {} plot(s) as PNG",
        written.html.display(),
        written.pngs.len()
    );
    Ok(())
}
