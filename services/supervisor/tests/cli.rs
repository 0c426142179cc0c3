//! The `ins calibrate` command line.

use std::process::Command;

fn ins() -> Command {
    Command::new(env!("CARGO_BIN_EXE_ins"))
}

#[test]
fn help_shows_an_example_plan() {
    let out = ins().args(["calibrate", "--help"]).output().unwrap();
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("ins calibrate plan.toml --out calibration.toml"),
        "{text}"
    );
    assert!(text.contains("[[position]]"), "{text}");
}

#[test]
fn a_bad_plan_fails_with_a_message_naming_file_and_key() {
    let dir = std::env::temp_dir().join(format!("ins-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let plan = dir.join("plan.toml");
    std::fs::write(&plan, "latitude_deg = 123\n").unwrap();
    let out = ins()
        .arg("calibrate")
        .arg(&plan)
        .arg("--out")
        .arg(dir.join("cal.toml"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("plan.toml") && err.contains("latitude_deg"),
        "{err}"
    );
    assert!(!dir.join("cal.toml").exists());
    std::fs::remove_dir_all(&dir).ok();
}
