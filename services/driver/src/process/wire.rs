//! Conversion of records to wire samples: [`RawImu`] with its status flags, and
//! [`TruthSample`].

use ins_messages::{Header, IMU_GAP_BEFORE, IMU_INVALID, IMU_SATURATED, RawImu, TruthSample};
use ins_navmath::rotation::Euler;

use crate::record::{ImuRecord, status};
use crate::truth::TruthRecord;

/// The wire status flags of a record's [`status`] bits.
pub fn wire_status(record_status: u64) -> u32 {
    let mut flags = 0;
    if record_status & status::SATURATED != 0 {
        flags |= IMU_SATURATED;
    }
    if record_status & status::INVALID != 0 {
        flags |= IMU_INVALID;
    }
    if record_status & status::GAP_BEFORE != 0 {
        flags |= IMU_GAP_BEFORE;
    }
    flags
}

/// The wire sample of a record; `origin_mono_ns` is the publish time.
pub fn raw_imu(record: &ImuRecord, origin_mono_ns: u64) -> RawImu {
    RawImu {
        header: Header {
            imu_seq: record.seq,
            sensor_time_ns: record.t_ns,
            origin_mono_ns,
            ..Header::default()
        },
        dtheta: record.dtheta,
        dv: record.dv,
        dt: record.dt,
        status: wire_status(record.status),
        reserved: 0,
    }
}

/// The wire truth of a simulated sample, with the header of its IMU sample.
pub fn truth_sample(truth: &TruthRecord, header: Header) -> TruthSample {
    let euler = Euler::new(truth.roll, truth.pitch, truth.heading);
    let q = euler.to_quat();
    TruthSample {
        header,
        lat: truth.latitude,
        lon: truth.longitude,
        height: truth.height,
        vel_enu: truth.velocity,
        q_bn: [q.w, q.i, q.j, q.k],
        euler: [truth.roll, truth.pitch, truth.heading],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn status_bits_map_to_wire_flags() {
        assert_eq!(wire_status(0), 0);
        assert_eq!(wire_status(status::SATURATED), IMU_SATURATED);
        assert_eq!(wire_status(status::INVALID), IMU_INVALID);
        assert_eq!(wire_status(status::GAP_BEFORE), IMU_GAP_BEFORE);
        assert_eq!(
            wire_status(status::SATURATED | status::GAP_BEFORE),
            IMU_SATURATED | IMU_GAP_BEFORE
        );
    }

    #[test]
    fn raw_sample_carries_sequence_time_and_increments() {
        let r = ImuRecord {
            seq: 7,
            t_ns: 1_230_000_000,
            dt: 0.01,
            dtheta: [1e-6, 2e-6, 3e-6],
            dv: [0.01, 0.02, 0.098],
            status: status::GAP_BEFORE,
        };
        let raw = raw_imu(&r, 42);
        assert_eq!(raw.header.imu_seq, 7);
        assert_eq!(raw.header.sensor_time_ns, 1_230_000_000);
        assert_eq!(raw.header.origin_mono_ns, 42);
        assert_eq!((raw.dtheta, raw.dv, raw.dt), (r.dtheta, r.dv, r.dt));
        assert_eq!(raw.status, IMU_GAP_BEFORE);
    }

    #[test]
    fn truth_quaternion_rotates_body_forward_to_the_heading() {
        // Level, heading 90° (east): the body forward axis y points east.
        let t = TruthRecord {
            heading: 90f64.to_radians(),
            ..TruthRecord::default()
        };
        let s = truth_sample(&t, Header::default());
        let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            s.q_bn[0], s.q_bn[1], s.q_bn[2], s.q_bn[3],
        ));
        let fwd = q * nalgebra::Vector3::new(0.0, 1.0, 0.0);
        assert!(
            (fwd - nalgebra::Vector3::new(1.0, 0.0, 0.0)).norm() < 1e-12,
            "{fwd}"
        );
    }
}
