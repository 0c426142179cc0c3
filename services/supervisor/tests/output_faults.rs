//! Output faults (issue 19): a write error on `solution.csv`, `summary.json` or the recording
//! (a file-size limit set on the running supervisor with `prlimit --fsize`, which fails a write
//! beyond it with EFBIG like a full disk) stops the run with exit status 5, an error naming the
//! file and the OS error, the stages stopped and nothing left in shared memory; `ins run
//! --resume DIR` then finishes the run, byte for byte the uninterrupted one. An output folder
//! that cannot be created or written, or that another live run holds, is refused before
//! anything starts.

#[path = "common/captured.rs"]
mod captured;
mod common;

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use captured::{Captured, wait_for_file, wait_for_size};
use common::*;
use ins_system_tests::{DomainGuard, unique_domain};

/// Exit status of a run stopped by an output it could not write.
const EXIT_OUTPUT: i32 = 5;

/// Navigating from a known attitude at 100 Hz for 150 s of sample time, at `speed` times real
/// time (`None`: as fast as possible; the solution is the same at any speed).
fn nav_args(out: &Path, speed: Option<&str>, extra: &[&str]) -> Vec<String> {
    let mut a: Vec<String> = [
        "run",
        "--out",
        &out.display().to_string(),
        "--initial-attitude",
        "1.5,-2,37",
        "--set",
        "source.duration_s=150",
        "--set",
        "source.rate_hz=100",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    if let Some(s) = speed {
        a.extend(["--set".into(), format!("source.speed={s}")]);
    }
    a.extend(extra.iter().map(|s| s.to_string()));
    a
}

fn spawn(domain: &ins_runtime::Domain, args: &[String]) -> Captured {
    let a: Vec<&str> = args.iter().map(String::as_str).collect();
    Captured::spawn("ins", ins(domain, &a))
}

/// The uninterrupted run's solution.csv, at full speed in a domain of its own.
fn reference(extra: &[&str]) -> Vec<u8> {
    let domain = unique_domain("faultref");
    let _g = DomainGuard(domain.clone());
    let out = tempfile::tempdir().unwrap();
    let args = nav_args(out.path(), None, extra);
    let a: Vec<&str> = args.iter().map(String::as_str).collect();
    run_ok(&domain, &a);
    assert_clean(&domain);
    std::fs::read(out.path().join("solution.csv")).unwrap()
}

fn size(p: &Path) -> u64 {
    std::fs::metadata(p).map_or(0, |m| m.len())
}

/// Limits the running process `pid` to files of `bytes` (soft and hard): a write beyond fails
/// with EFBIG (the supervisor ignores SIGXFSZ).
fn limit_file_size(pid: u32, bytes: u64) {
    let o = Command::new("prlimit")
        .args(["--pid", &pid.to_string(), &format!("--fsize={bytes}")])
        .output()
        .expect("prlimit (util-linux) is installed");
    assert!(
        o.status.success(),
        "prlimit: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// Once the run at 10× real time navigates and has persisted a cut, limits the supervisor's
/// files to a little more than the largest of `files` and the state (which must still fit).
fn limit_once_running(domain: &ins_runtime::Domain, p: &Captured, out: &Path, files: &[&Path]) {
    wait_for_navigation(domain, 5.0, Duration::from_secs(60));
    let state = out.join("state/resume.state");
    wait_for_file(&state, Duration::from_secs(30));
    let largest = files.iter().map(|f| size(f)).chain([size(&state)]).max();
    limit_file_size(p.pid(), largest.unwrap_or(0) + 4096);
}

/// `ins run --resume DIR` without the limit: exit 0, and the solution of the uninterrupted run.
fn resume_finishes(domain: &ins_runtime::Domain, out: &Path, reference: &[u8]) -> String {
    let mut cmd = Command::new(INS);
    cmd.args(["run", "--resume", &out.display().to_string()]);
    let mut r = Captured::spawn("ins --resume", cmd);
    let (status, stderr) = r.wait(LONG);
    assert!(status.success(), "resume failed ({status}): {stderr}");
    let solution = std::fs::read(out.join("solution.csv")).unwrap();
    assert!(
        solution == reference,
        "the resumed solution.csv differs from the uninterrupted run's (kept in {})",
        out.display()
    );
    assert_eq!(read_summary(out)["samples"]["lost"], 0);
    assert_clean(domain);
    stderr
}

#[test]
fn a_full_solution_csv_stops_the_run_cleanly_and_resume_finishes_it() {
    let reference = reference(&[]);
    let domain = unique_domain("fullcsv");
    let _g = DomainGuard(domain.clone());
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let solution = out.join("solution.csv");
    let mut p = spawn(&domain, &nav_args(&out, Some("10"), &[]));
    limit_once_running(&domain, &p, &out, &[&solution]);
    let (status, stderr) = p.wait(Duration::from_secs(120));
    assert_eq!(status.code(), Some(EXIT_OUTPUT), "{stderr}");
    for part in [
        &solution.display().to_string(),
        "File too large (os error 27)",
        "--resume",
    ] {
        assert!(stderr.contains(part), "{part:?} not in: {stderr}");
    }
    assert_clean(&domain);
    // The summary (small enough) says why the run stopped.
    let summary = read_summary(&out);
    assert!(
        summary["output_error"]
            .as_str()
            .is_some_and(|e| e.contains("solution.csv")),
        "{summary}"
    );
    resume_finishes(&domain, &out, &reference);
}

#[test]
fn a_recording_that_cannot_be_written_stops_the_run_and_resume_finishes_it_unrecorded() {
    let reference = reference(&[]);
    let domain = unique_domain("fullmcap");
    let _g = DomainGuard(domain.clone());
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let rec = dir.path().join("run.mcap");
    let rec_s = rec.display().to_string();
    let mut p = spawn(&domain, &nav_args(&out, Some("10"), &["--record", &rec_s]));
    // Once it has flushed samples (a chunk, about once a second); it grows fastest, so it
    // reaches the limit first.
    wait_for_size(&rec, 16 * 1024, Duration::from_secs(60));
    limit_once_running(&domain, &p, &out, &[&rec, &out.join("solution.csv")]);
    let (status, stderr) = p.wait(Duration::from_secs(120));
    assert_eq!(status.code(), Some(EXIT_OUTPUT), "{stderr}");
    for part in [rec_s.as_str(), "File too large (os error 27)", "--resume"] {
        assert!(stderr.contains(part), "{part:?} not in: {stderr}");
    }
    assert_clean(&domain);
    // What was flushed before the failure is readable, in order from the first sample.
    let bytes = std::fs::read(&rec).unwrap();
    let imu: Vec<u64> = mcap::MessageStream::new(&bytes)
        .unwrap()
        .map_while(Result::ok)
        .filter(|m| m.channel.topic == "ins/v1/imu/raw")
        .map(|m| {
            let raw: ins_messages::RawImu = ins_messages::layout::from_bytes(&m.data).unwrap();
            raw.header.imu_seq
        })
        .collect();
    assert!(imu.len() >= 100, "only {} IMU samples readable", imu.len());
    assert!(imu.iter().enumerate().all(|(k, s)| *s == k as u64));
    let said = resume_finishes(&domain, &out, &reference);
    assert!(said.contains("a resumed run is not recorded"), "{said}");
}

#[test]
fn a_summary_that_cannot_be_written_fails_the_run_by_name_and_resume_writes_it() {
    let extra = ["--set", "source.duration_s=20"];
    let reference = reference(&extra);
    let domain = unique_domain("badsum");
    let _g = DomainGuard(domain.clone());
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    // A folder where the file should go: creating it fails (EISDIR).
    std::fs::create_dir_all(out.join("summary.json")).unwrap();
    let mut p = spawn(&domain, &nav_args(&out, None, &extra));
    let (status, stderr) = p.wait(LONG);
    assert_eq!(status.code(), Some(EXIT_OUTPUT), "{stderr}");
    let summary = out.join("summary.json");
    for part in [
        summary.display().to_string().as_str(),
        "Is a directory (os error 21)",
        "--resume",
    ] {
        assert!(stderr.contains(part), "{part:?} not in: {stderr}");
    }
    assert_clean(&domain);
    std::fs::remove_dir(&summary).unwrap();
    resume_finishes(&domain, &out, &reference);
    assert_eq!(read_summary(&out)["samples"]["read"], 2000);
}

#[test]
fn a_second_run_on_the_same_folder_is_refused_while_the_first_lives() {
    let domain = unique_domain("lockfirst");
    let _g = DomainGuard(domain.clone());
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let out_s = out.display().to_string();
    let mut first = paced_run(&domain, &out, 8, &[]);
    wait_for_navigation(&domain, 1.0, Duration::from_secs(60));
    // So that a resume finds a cut and gets as far as the folder.
    wait_for_file(&out.join("state/resume.state"), Duration::from_secs(30));
    let second_domain = unique_domain("locksecond");
    let _g2 = DomainGuard(second_domain.clone());
    let refused = |cmd: Command| {
        let mut p = Captured::spawn("second ins", cmd);
        let (status, stderr) = p.wait(Duration::from_secs(60));
        assert_eq!(status.code(), Some(1), "{stderr}");
        for part in [
            out_s.as_str(),
            "in use by another run",
            &format!("pid {}", first.pid()),
        ] {
            assert!(stderr.contains(part), "{part:?} not in: {stderr}");
        }
    };
    refused(ins(
        &second_domain,
        &["run", "--out", &out_s, "--set", "source.duration_s=5"],
    ));
    // Refused before anything started.
    assert_clean(&second_domain);
    // Nor may a resume take the folder of a live run.
    let mut resume = Command::new(INS);
    resume.args(["run", "--resume", &out_s]);
    refused(resume);
    // The first run was not disturbed.
    let (status, lines) = first.wait_exit(LONG);
    assert!(
        status.success(),
        "the first run failed ({status}): {lines:?}"
    );
    let summary = read_summary(&out);
    assert_eq!(summary["samples"]["read"], 800);
    assert_eq!(summary["samples"]["lost"], 0);
    assert_eq!(read_csv(&out.join("solution.csv")).len(), 81);
    assert_clean(&domain);
    // Once it has ended, the folder is free again.
    run_ok(
        &second_domain,
        &[
            "run",
            "--out",
            &out_s,
            "--initial-attitude",
            "1.5,-2,37",
            "--set",
            "source.duration_s=2",
        ],
    );
    assert_clean(&second_domain);
}

/// Makes a folder read-only for this process for the life of the value: mode 0555, and for
/// root (who writes through modes) the immutable attribute.
struct ReadOnly(std::path::PathBuf, bool);

impl ReadOnly {
    fn new(dir: &Path) -> ReadOnly {
        use std::os::unix::fs::PermissionsExt;
        std::fs::create_dir_all(dir).unwrap();
        std::fs::set_permissions(dir, std::fs::Permissions::from_mode(0o555)).unwrap();
        // SAFETY: geteuid(2) has no preconditions.
        let root = unsafe { libc::geteuid() } == 0;
        let immutable = root
            && Command::new("chattr")
                .arg("+i")
                .arg(dir)
                .status()
                .is_ok_and(|s| s.success());
        assert!(
            !root || immutable,
            "running as root, and chattr +i failed on {}: cannot make a folder read-only",
            dir.display()
        );
        ReadOnly(dir.to_path_buf(), immutable)
    }
}

impl Drop for ReadOnly {
    fn drop(&mut self) {
        use std::os::unix::fs::PermissionsExt;
        if self.1 {
            let _ = Command::new("chattr").arg("-i").arg(&self.0).status();
        }
        let _ = std::fs::set_permissions(&self.0, std::fs::Permissions::from_mode(0o755));
    }
}

#[test]
fn an_output_folder_that_cannot_be_created_or_written_is_refused_before_anything_starts() {
    let domain = unique_domain("badout");
    let _g = DomainGuard(domain.clone());
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("a-file");
    std::fs::write(&file, "not a folder").unwrap();
    let under_file = file.join("out");
    let read_only = dir.path().join("read-only");
    let _ro = ReadOnly::new(&read_only);
    let missing_rec = dir.path().join("no/such/folder/run.mcap");
    let cases = [
        (
            vec!["--out".to_string(), under_file.display().to_string()],
            under_file.display().to_string(),
            "cannot create it",
        ),
        (
            vec!["--out".to_string(), read_only.display().to_string()],
            read_only.display().to_string(),
            "not writable",
        ),
        (
            vec!["--record".to_string(), missing_rec.display().to_string()],
            missing_rec.display().to_string(),
            "cannot create it",
        ),
    ];
    for (extra, named, what) in cases {
        let mut args = vec![
            "run".to_string(),
            "--set".into(),
            "source.duration_s=5".into(),
        ];
        args.extend(extra);
        let mut p = spawn(&domain, &args);
        let (status, stderr) = p.wait(Duration::from_secs(60));
        assert_eq!(status.code(), Some(1), "{args:?}: {stderr}");
        assert!(
            stderr.contains(&named) && stderr.contains(what),
            "{args:?}: {stderr}"
        );
        assert_clean(&domain);
    }
}
