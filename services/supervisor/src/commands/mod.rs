//! One module per subcommand; each keeps its logic in the libraries and modules it calls.

pub mod aiding_args;
pub mod bench;
pub mod calibrate;
pub mod doctor;
pub mod procs;
pub mod replay;
pub mod report;
pub mod run;
pub mod soak;

/// Runs `ins clean`.
pub fn clean(dry_run: bool) {
    let found = ins_runtime::cleanup::find_domains();
    let live: Vec<String> = found
        .iter()
        .filter(|f| f.alive > 0)
        .map(|f| format!("{} ({} live node(s))", f.domain, f.alive))
        .collect();
    let removed =
        ins_runtime::cleanup::sweep_dead_domains(std::time::Duration::from_millis(500), dry_run);
    let verb = if dry_run { "would remove" } else { "removed" };
    for (domain, files) in &removed {
        println!("{verb} domain {domain}: {files} file(s)");
    }
    if removed.is_empty() {
        println!("nothing to remove");
    }
    if !live.is_empty() {
        println!("left alone (live): {}", live.join(", "));
    }
}
