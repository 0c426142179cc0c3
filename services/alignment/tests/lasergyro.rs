//! The real laser-gyro recording of a rocking parked vehicle (PSINS sample data).

mod common;

use common::{print_phase_ends, read_lasergyro};
use ins_alignment::{Site, naive_average_attitude, run_default_alignment};
use ins_navmath::rotation::wrap_pi;

#[test]
fn averaging_the_first_minute_is_several_degrees_off() {
    let data = read_lasergyro();
    // 100 Hz: the first minute is 6000 samples.
    let minute = &data[..6000];
    assert!((minute[5999].t() - minute[0].t() - 59.99).abs() < 0.02);
    let naive = naive_average_attitude(minute.iter()).unwrap();
    let err = wrap_pi(naive.heading - 90.6_f64.to_radians()).to_degrees();
    // One minute of Earth rate at this latitude is U cos φ · 60 s ≈ 0.0036° of horizontal
    // rotation: a rocking that does not cancel to a few thousandths of a degree over the
    // minute turns the averaged horizontal rate, hence the heading, by degrees. The
    // reference is 90.6° ± 0.3°; "several degrees" is taken as more than ten times that.
    println!(
        "first-minute naive heading {:.3}° (error {err:.3}°)",
        naive.heading.to_degrees()
    );
    assert!(err.abs() > 3.0, "naive first minute gives {err}° error");
}

#[test]
fn default_alignment_finds_the_reference_heading_and_averaging_does_not() {
    let data = read_lasergyro();
    // Site from the README (the header's heading is not used).
    let site = Site::from_degrees(34.246048, 108.909664, 380.0);
    let out = run_default_alignment(data.iter().copied(), site).expect("samples");
    assert!(
        out.motion_at.is_none(),
        "rocking reported as motion: {:?}",
        out.last.motion
    );
    let h = out.last.euler.heading.to_degrees();
    print_phase_ends(&out);
    for minutes in [3usize, 5, 10, 20] {
        let n = minutes * 6000;
        let o = run_default_alignment(data[..n].iter().copied(), site).unwrap();
        println!(
            "{minutes} min: heading {:.3}° 1σ {:.3}°",
            o.last.euler.heading.to_degrees(),
            o.last.sigma[2].to_degrees()
        );
    }
    assert!((h - 90.6).abs() <= 0.3, "heading {h}°");
    assert!(
        out.last.sigma[2].to_degrees() < 0.3,
        "1σ {}",
        out.last.sigma[2].to_degrees()
    );
    // The naive analytic alignment from the mean of all data is several degrees off.
    let naive = naive_average_attitude(data.iter()).unwrap();
    let naive_err = wrap_pi(naive.heading - 90.6_f64.to_radians()).to_degrees();
    println!("naive heading {:.3}°", naive.heading.to_degrees());
    assert!(
        naive_err.abs() > 1.0,
        "naive averaging gives {}°",
        naive.heading.to_degrees()
    );
}
